//! The workspace's layering, checked: scenecast-core depends on no runtime (cargo's own
//! dependency tree), and no crate has an import cycle between its modules.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Every package scenecast-core pulls in for a normal build, as cargo resolves it.
fn core_dependency_tree() -> Vec<String> {
    let out = Command::new(env!("CARGO"))
        .args([
            "tree",
            "--offline",
            "--locked",
            "-p",
            "scenecast-core",
            "-e",
            "normal",
            "--prefix",
            "none",
        ])
        .current_dir(root())
        .output()
        .expect("cargo tree runs");
    assert!(
        out.status.success(),
        "cargo tree: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| l.split_whitespace().next().map(str::to_string))
        .collect()
}

#[test]
fn core_builds_without_a_runtime_an_http_stack_or_plotting() {
    let tree = core_dependency_tree();
    assert!(tree.iter().any(|p| p == "scenecast-core"), "{tree:?}");
    assert!(
        tree.iter().any(|p| p == "rand"),
        "the tree is read: {tree:?}"
    );
    let forbidden = [
        "tract", "tokio", "axum", "hyper", "plotters", "tower", "metrics",
    ];
    let found: Vec<_> = tree
        .iter()
        .filter(|p| forbidden.iter().any(|f| p.starts_with(f)))
        .collect();
    assert!(found.is_empty(), "scenecast-core depends on {found:?}");
}

/// Module -> the modules of the same crate it names as `crate::m` (outside its tests).
fn module_graph(src: &Path) -> BTreeMap<String, BTreeSet<String>> {
    let mut files = BTreeMap::new();
    for e in std::fs::read_dir(src).expect("src dir") {
        let path = e.expect("entry").path();
        let name = path.file_stem().and_then(|s| s.to_str()).unwrap_or("");
        if path.extension().is_some_and(|x| x == "rs") && name != "lib" && name != "main" {
            let text = std::fs::read_to_string(&path).expect("source");
            let code = text.split("#[cfg(test)]").next().unwrap_or("").to_string();
            files.insert(name.to_string(), code);
        }
    }
    let mut graph = BTreeMap::new();
    for (m, code) in &files {
        let mut deps = BTreeSet::new();
        for line in code.lines() {
            let line = line.split("//").next().unwrap_or("");
            for part in line.split("crate::").skip(1) {
                // `crate::m::...` or `crate::{a, b::c}`
                let names: Vec<&str> = if let Some(group) = part.strip_prefix('{') {
                    let group = group.split('}').next().unwrap_or("");
                    group
                        .split(',')
                        .filter_map(|s| s.trim().split("::").next())
                        .collect()
                } else {
                    part.split(|c: char| !(c.is_alphanumeric() || c == '_'))
                        .next()
                        .into_iter()
                        .collect()
                };
                for n in names {
                    if n != m && files.contains_key(n) {
                        deps.insert(n.to_string());
                    }
                }
            }
        }
        graph.insert(m.clone(), deps);
    }
    graph
}

/// A cycle of the graph, if it has one (depth-first search).
fn find_cycle(graph: &BTreeMap<String, BTreeSet<String>>) -> Option<Vec<String>> {
    fn visit(
        m: &str,
        graph: &BTreeMap<String, BTreeSet<String>>,
        path: &mut Vec<String>,
        done: &mut BTreeSet<String>,
    ) -> Option<Vec<String>> {
        if let Some(i) = path.iter().position(|p| p == m) {
            return Some(path[i..].to_vec());
        }
        if done.contains(m) {
            return None;
        }
        path.push(m.to_string());
        for d in &graph[m] {
            if let Some(c) = visit(d, graph, path, done) {
                return Some(c);
            }
        }
        path.pop();
        done.insert(m.to_string());
        None
    }
    let mut done = BTreeSet::new();
    graph
        .keys()
        .find_map(|m| visit(m, graph, &mut Vec::new(), &mut done))
}

#[test]
fn the_cycle_finder_finds_a_cycle() {
    let g: BTreeMap<String, BTreeSet<String>> = [("a", "b"), ("b", "c"), ("c", "a"), ("d", "a")]
        .into_iter()
        .map(|(k, v)| (k.to_string(), BTreeSet::from([v.to_string()])))
        .collect();
    assert_eq!(find_cycle(&g).map(|c| c.len()), Some(3));
}

#[test]
fn no_crate_has_an_import_cycle_between_its_modules() {
    for krate in ["core", "tract", "data", "eval", "server"] {
        let graph = module_graph(&root().join("crates").join(krate).join("src"));
        assert!(graph.len() >= 2 || krate == "tract" || krate == "server");
        if krate == "core" {
            assert!(
                graph["models"].contains("cvae"),
                "the graph is read: {graph:?}"
            );
        }
        assert_eq!(find_cycle(&graph), None, "scenecast-{krate}: {graph:?}");
    }
}
