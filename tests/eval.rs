//! `scenecast eval` end to end on a generated fixture: prepare, then the CLI writes the report;
//! the report's numbers are checked where the fixture fixes the answer.

mod common;

use common::{fleet, write_fixture};
use serde_json::Value;
use std::path::Path;
use std::process::Command;

fn fixture(dir: &Path) -> std::path::PathBuf {
    // Constant-speed traffic on three lanes; the lane changes cross at 6 or 7 s, so every
    // horizon up to 4 s has cases.
    write_fixture(
        dir,
        "fx",
        &fleet(36, 14.0, |i| 14.0 + (i % 4) as f64, 0..110),
    )
}

fn eval(prep: &Path, out: &Path) -> Value {
    eval_with(prep, out, &common::models_dir()).expect("eval")
}

/// Runs `scenecast eval` (every event, 16 samples, 2 event figures) with the models in `models`.
fn run_eval(prep: &Path, out: &Path, models: &Path) -> std::process::Output {
    run_eval_with_args(prep, out, models, &[])
}

/// `run_eval` with more arguments.
fn run_eval_with_args(
    prep: &Path,
    out: &Path,
    models: &Path,
    extra: &[&str],
) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_scenecast"))
        .args([
            "eval",
            "--split",
            "all",
            "--samples",
            "16",
            "--plot-events",
            "2",
        ])
        .arg("--data")
        .arg(prep)
        .arg("--models")
        .arg(models)
        .arg("--out")
        .arg(out)
        .args(extra)
        .output()
        .expect("run scenecast eval")
}

/// `scenecast eval` with the models in `models`: the report, or the error it printed.
fn eval_with(prep: &Path, out: &Path, models: &Path) -> Result<Value, String> {
    let o = run_eval(prep, out, models);
    if !o.status.success() {
        return Err(String::from_utf8_lossy(&o.stderr).into_owned());
    }
    let text = std::fs::read_to_string(out.join("report.json")).expect("report.json");
    Ok(serde_json::from_str(&text).expect("report.json parses"))
}

fn rmse(cell: &Value, q: &str) -> Option<f64> {
    let e = &cell[q];
    let n = e["n"].as_f64()?;
    (n > 0.0).then(|| (e["sum"].as_f64().unwrap_or(f64::NAN) / n).sqrt())
}

#[test]
fn eval_writes_table_one_baselines_and_figures() {
    let dir = tempfile::tempdir().unwrap();
    let csv = fixture(dir.path());
    let prep = dir.path().join("prep");
    let summary = scenecast::data::prepare::prepare(
        std::slice::from_ref(&csv),
        None,
        &prep,
        &Default::default(),
    )
    .unwrap();
    let out = dir.path().join("report");
    let r = eval(&prep, &out);

    // The evaluation labels exactly the frames `prepare` labelled (one labelling code).
    let prepared_rows: usize = summary.simp_rows.values().flat_map(|m| m.values()).sum();
    assert_eq!(r["simp"]["rows"].as_u64(), Some(prepared_rows as u64));
    let acc = r["simp"]["accuracy"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&acc));

    // A planner's balance is the traffic's: every row of the fixture, every lane change.
    let rows = std::fs::read_to_string(&csv).unwrap().lines().count() - 1;
    let changes: u64 = summary
        .event_counts
        .values()
        .flat_map(|m| m.iter())
        .filter(|(kind, _)| kind.as_str() != "keep")
        .map(|(_, n)| *n as u64)
        .sum();
    let b = &r["planner_balance"];
    assert_eq!(b["vehicle_frames"].as_u64(), Some(rows as u64));
    assert_eq!(b["lane_changes"].as_u64(), Some(changes));
    let share = b["keep_share"].as_f64().unwrap();
    assert!((share - (1.0 - changes as f64 * 60.0 / rows as f64)).abs() < 1e-12);

    // Keep has its single 4 s column; every lane-change row that has cases is filled at every
    // horizon, with finite errors and a sample count of 16 per case.
    let keep = &r["models"]["keep"];
    assert!(keep[0]["cases"].as_u64().unwrap() > 0);
    assert!(keep.as_array().unwrap()[1..].iter().all(Value::is_null));
    let mut lane_change_cases = 0;
    for row in ["yield", "pass", "pass_notime"] {
        let cells = r["models"][row].as_array().unwrap();
        if cells[0].is_null() {
            continue;
        }
        for c in cells {
            let cases = c["cases"].as_u64().expect("every horizon filled");
            lane_change_cases += cases;
            assert_eq!(c["samples"].as_u64(), Some(16 * cases));
            for q in ["lateral_pred", "speed_pred"] {
                assert!(rmse(c, q).unwrap().is_finite(), "{row} {q}");
            }
            assert!(c["redrawn"].as_u64().unwrap() <= c["samples"].as_u64().unwrap());
        }
    }
    assert!(lane_change_cases > 0);

    // The served prediction: K = 10 samples per case over every area.
    let served = &r["served"]["keep"][0];
    let cases = served["cases"].as_u64().unwrap();
    assert!(cases > 0);
    assert_eq!(served["samples"].as_u64(), Some(10 * cases));
    assert!(served["true_area_samples"].as_u64().unwrap() <= 10 * cases);

    // Known answers from the fixture: speeds are constant, so constant velocity is exact up to
    // the smoother; keepers never move laterally, so holding the lateral position is exact.
    let cv = &r["baselines"]["constant_velocity"];
    let lc = &r["baselines"]["lane_change"];
    assert!(rmse(&cv["keep"][0], "speed_pred").unwrap() < 0.05);
    assert!(rmse(&lc["keep"][0], "lateral_pred").unwrap() < 0.05);
    // 4 s before the crossing the fixture has not started moving: constant velocity misses
    // the whole lateral move, the lane-change baseline (which knows when) much less.
    let cv4 = rmse(&cv["lane_changes"][0], "lateral_pred").unwrap();
    let lc4 = rmse(&lc["lane_changes"][0], "lateral_pred").unwrap();
    assert!(cv4 > 0.5 && lc4 < cv4 / 2.0, "cv {cv4} lc {lc4}");

    // The Markdown report carries the paper's numbers beside ours, and the figures exist.
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("## Table I (a)") && md.contains("## Table I (b)"));
    let weighted_keep = format!("| always keep | {share:.3} | {:.3} |", 2.0 * (1.0 - share));
    assert!(md.contains(&weighted_keep), "{weighted_keep}");
    let yield_pred = md
        .lines()
        .find(|l| l.starts_with("| Yield | pred |"))
        .unwrap();
    assert!(yield_pred.contains("(0.51)") && yield_pred.contains("(0.08)"));
    for f in ["error_vs_horizon.svg", "calibration.svg", "scene_1.svg"] {
        let svg = std::fs::read_to_string(out.join(f)).unwrap();
        assert!(
            svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"),
            "{f}"
        );
    }

    // Same seed, same report (but for the wall time).
    let again = eval(&prep, &dir.path().join("again"));
    let strip = |mut v: Value| {
        v["seconds"] = Value::Null;
        v["prepared"] = Value::Null;
        v
    };
    assert_eq!(strip(r), strip(again));
}

/// `calibrate` fits one calibration per fold and one on all, `--write` stores them, and `eval`
/// on the same data then scores every source with the fit that did not see its fold; a source
/// in no fold is refused by both, rather than evaluated on its own fit.
#[test]
fn calibrate_fits_held_out_folds_that_eval_applies() {
    let dir = tempfile::tempdir().unwrap();
    let csvs: Vec<_> = ["fa", "fb", "fc"]
        .iter()
        .enumerate()
        .map(|(k, name)| {
            let base = 12.0 + 2.0 * k as f64;
            write_fixture(
                dir.path(),
                name,
                &fleet(24, 14.0, |i| base + (i % 3) as f64, 0..110),
            )
        })
        .collect();
    let prep = dir.path().join("prep");
    let summary =
        scenecast::data::prepare::prepare(&csvs, None, &prep, &Default::default()).unwrap();
    let models = dir.path().join("models");
    common::copy_models(&common::models_dir(), &models);
    let calibrate = |folds: &str| {
        let f = dir.path().join("folds.json");
        std::fs::write(&f, folds).unwrap();
        Command::new(env!("CARGO_BIN_EXE_scenecast"))
            .arg("calibrate")
            .arg("--data")
            .arg(&prep)
            .arg("--models")
            .arg(&models)
            .arg("--folds")
            .arg(&f)
            .arg("--write")
            .output()
            .expect("run scenecast calibrate")
    };

    let o = calibrate(r#"{"folds": [["fa", "fb"]]}"#);
    assert!(!o.status.success(), "one fold is no k-fold");
    let o = calibrate(r#"{"folds": [["fa"], ["fb"]]}"#);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("in no fold"));

    let o = calibrate(r#"{"folds": [["fa"], ["fb"], ["fc"]]}"#);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let table = String::from_utf8_lossy(&o.stdout);
    assert!(table.contains("| calibrated, held-out folds |"), "{table}");
    let manifest: Value =
        serde_json::from_str(&std::fs::read_to_string(models.join("manifest.json")).unwrap())
            .unwrap();
    let c = &manifest["simp_calibration"];
    assert_eq!(
        c["data_sha256"].as_str(),
        Some(summary.data_sha256.as_str())
    );
    let folds = c["folds"].as_array().unwrap();
    assert_eq!(folds.len(), 3);
    assert_eq!(folds[1]["sources"], serde_json::json!(["fb"]));
    assert_ne!(folds[0]["calibration"], folds[1]["calibration"]);
    assert_ne!(folds[0]["calibration"], c["served"]);

    let r = eval_with(&prep, &dir.path().join("report"), &models).unwrap();
    assert!(
        r["simp_calibration"]
            .as_str()
            .unwrap()
            .starts_with("held out"),
        "{}",
        r["simp_calibration"]
    );
    // The report sets the calibrated SIMP beside the raw one, on the same frames.
    assert_eq!(r["simp_uncalibrated"]["rows"], r["simp"]["rows"]);

    // The spread calibration: fitted by the same folds, on the same data, each fold without its
    // sources; eval applies them held out and sets the samples as drawn beside.
    assert!(table.contains("spread calibration, "), "{table}");
    let sc = &manifest["spread_calibration"];
    assert_eq!(sc["data_sha256"], c["data_sha256"]);
    let sfolds = sc["folds"].as_array().unwrap();
    assert_eq!(sfolds.len(), 3);
    assert_eq!(sfolds[2]["sources"], serde_json::json!(["fc"]));
    for axis in ["lateral", "longitudinal"] {
        assert_eq!(sc["served"][axis].as_array().unwrap().len(), 5);
    }
    let fh = &r["full_horizon"];
    assert!(
        fh["spread_calibration"]
            .as_str()
            .unwrap()
            .starts_with("held out"),
        "{}",
        fh["spread_calibration"]
    );
    let raw = fh["uncalibrated"]
        .as_array()
        .expect("the samples as drawn beside");
    let keys = |g: &Value| -> Vec<(String, u64)> {
        g.as_array()
            .unwrap()
            .iter()
            .map(|g| {
                (
                    g["key"].as_str().unwrap().to_string(),
                    g["cases"].as_u64().unwrap(),
                )
            })
            .collect()
    };
    assert_eq!(keys(&fh["groups"]), keys(&Value::Array(raw.clone())));

    // A spread calibration fitted on other folds of the same data than SIMP's: eval refuses.
    let mut m = manifest.clone();
    m["spread_calibration"]["folds"][0]["sources"] = serde_json::json!(["fa", "fb"]);
    std::fs::write(models.join("manifest.json"), m.to_string()).unwrap();
    let err = eval_with(&prep, &dir.path().join("report3"), &models).unwrap_err();
    assert!(err.contains("different folds"), "{err}");

    // A manifest whose folds leave out a source that the data has: eval refuses.
    let mut m = manifest.clone();
    m.as_object_mut().unwrap().remove("spread_calibration");
    m["simp_calibration"]["folds"].as_array_mut().unwrap().pop();
    std::fs::write(models.join("manifest.json"), m.to_string()).unwrap();
    let err = eval_with(&prep, &dir.path().join("report2"), &models).unwrap_err();
    assert!(err.contains("in none of its folds"), "{err}");
}

/// A source moved after `prepare` is named in the error, with what to do about it.
#[test]
fn eval_names_a_source_that_is_no_longer_where_prepare_read_it() {
    let dir = tempfile::tempdir().unwrap();
    let csv = fixture(dir.path());
    let prep = dir.path().join("prep");
    scenecast::data::prepare::prepare(std::slice::from_ref(&csv), None, &prep, &Default::default())
        .unwrap();
    std::fs::rename(&csv, dir.path().join("moved.csv")).unwrap();
    let err = eval_with(&prep, &dir.path().join("report"), &common::models_dir()).unwrap_err();
    assert!(err.contains(&csv.display().to_string()), "{err}");
    assert!(err.contains("the directory `prepare` ran in"), "{err}");
}

/// Off a terminal (CI, a pipe) the long phases report in a few plain lines, without the bar's
/// carriage returns and escape codes (on a terminal they draw an indicatif bar instead).
#[test]
fn progress_off_a_terminal_is_a_few_plain_lines() {
    let dir = tempfile::tempdir().unwrap();
    let csv = fixture(dir.path());
    let prep = dir.path().join("prep");
    let o = Command::new(env!("CARGO_BIN_EXE_scenecast"))
        .arg("prepare")
        .arg(&csv)
        .arg("--out")
        .arg(&prep)
        .output()
        .expect("run scenecast prepare");
    assert!(o.status.success());
    let o2 = run_eval(&prep, &dir.path().join("report"), &common::models_dir());
    assert!(
        o2.status.success(),
        "{}",
        String::from_utf8_lossy(&o2.stderr)
    );
    let log = String::from_utf8_lossy(&o.stderr) + String::from_utf8_lossy(&o2.stderr);
    assert!(!log.contains('\r') && !log.contains('\x1b'), "{log}");
    for phase in ["prepare", "label", "sample"] {
        let lines: Vec<&str> = log
            .lines()
            .filter(|l| l.starts_with(&format!("{phase}: ")))
            .collect();
        assert!(
            lines.last().is_some_and(|l| l.contains(": done, ")),
            "{phase}: {lines:?}"
        );
        // At most one line per quarter and the end.
        assert!(lines.len() <= 4, "{phase}: {lines:?}");
    }
}

/// The diagnostic `--ttlc-from-truth`: Table I's lane-change samples take T from the truth, so
/// their errors change, while keep (no T) and the served section (drawn from SIMP) stay as they
/// are; the report says which T it used. A T that is not a number is refused.
#[test]
fn ttlc_from_truth_changes_only_the_lane_change_rows_of_table_one() {
    let dir = tempfile::tempdir().unwrap();
    let csv = fixture(dir.path());
    let prep = dir.path().join("prep");
    scenecast::data::prepare::prepare(&[csv], None, &prep, &Default::default()).unwrap();
    let models = common::models_dir();
    let drawn = eval(&prep, &dir.path().join("drawn"));
    let out = dir.path().join("truth");
    let o = run_eval_with_args(&prep, &out, &models, &["--ttlc-from-truth", "-0.5"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let truth: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(drawn["ttlc_from_truth"], Value::Null);
    assert_eq!(truth["ttlc_from_truth"].as_f64(), Some(-0.5));
    assert_eq!(drawn["models"]["keep"], truth["models"]["keep"]);
    assert_eq!(drawn["served"], truth["served"]);
    let lateral = |r: &Value, row: &str| -> Vec<Option<f64>> {
        r["models"][row]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| rmse(c, "lateral_pred"))
            .collect()
    };
    let mut compared = 0;
    for row in ["yield", "pass"] {
        let (a, b) = (lateral(&drawn, row), lateral(&truth, row));
        if a.iter().all(Option::is_none) {
            continue;
        }
        assert_ne!(a, b, "{row}: T from the truth changed nothing");
        compared += 1;
    }
    assert!(compared > 0, "the fixture has lane-change cases");
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("fixed to the true time to the crossing -0.5 s"));

    let bad = run_eval_with_args(
        &prep,
        &dir.path().join("bad"),
        &models,
        &["--ttlc-from-truth", "NaN"],
    );
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--ttlc-from-truth"));
}

/// CRPS, 90 % interval (type-7 quantiles) and mean of samples, computed here from scratch: the
/// pairwise form of E|X - X'| rather than the report's order statistics.
fn sample_scores(xs: &mut [f64], y: f64) -> (f64, bool, f64, f64) {
    xs.sort_by(f64::total_cmp);
    let n = xs.len() as f64;
    let to_truth = xs.iter().map(|x| (x - y).abs()).sum::<f64>() / n;
    let pairs = xs
        .iter()
        .flat_map(|a| xs.iter().map(move |b| (a - b).abs()))
        .sum::<f64>()
        / (n * n);
    let q = |p: f64| {
        let h = (xs.len() - 1) as f64 * p;
        let lo = h.floor() as usize;
        let hi = (lo + 1).min(xs.len() - 1);
        xs[lo] + (h - lo as f64) * (xs[hi] - xs[lo])
    };
    let (lo, hi) = (q(0.05), q(0.95));
    let mean = xs.iter().sum::<f64>() / n;
    (
        to_truth - 0.5 * pairs,
        lo <= y && y <= hi,
        hi - lo,
        (mean - y).abs(),
    )
}

/// The full-horizon section is what the service answers: every case `eval --requests-out`
/// writes, posted to a real server on loopback and scored here, gives the report's numbers.
#[tokio::test]
async fn full_horizon_scores_match_the_served_answers_over_http() {
    let dir = tempfile::tempdir().unwrap();
    let csv = fixture(dir.path());
    let prep = dir.path().join("prep");
    scenecast::data::prepare::prepare(std::slice::from_ref(&csv), None, &prep, &Default::default())
        .unwrap();
    let out = dir.path().join("report");
    let cases = dir.path().join("cases.jsonl");
    let o = run_eval_with_args(
        &prep,
        &out,
        &common::models_dir(),
        &[
            "--full-samples",
            "24",
            "--requests-out",
            cases.to_str().unwrap(),
        ],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    let f = &r["full_horizon"];
    assert_eq!(f["samples"].as_u64(), Some(24));
    let times: Vec<f64> = f["times_s"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t.as_f64().unwrap())
        .collect();
    assert_eq!(times, vec![0.5, 1.0, 2.0, 3.0, 4.0]);

    // group -> per time -> per axis: (n, crps, covered, width, |mean - truth|) sums.
    type Sums = Vec<[(u64, f64, u64, f64, f64); 2]>;
    let mut mine: std::collections::BTreeMap<String, (u64, Sums)> = Default::default();
    let s = common::TestServer::start().await;
    let text = std::fs::read_to_string(&cases).unwrap();
    let mut posted = 0;
    for line in text.lines() {
        let c: Value = serde_json::from_str(line).unwrap();
        let (status, resp) = s.post(&c["body"]).await;
        assert_eq!(status, 200, "{resp}");
        posted += 1;
        let paths: Vec<&Value> = resp["predictions"][0]["areas"]
            .as_array()
            .unwrap()
            .iter()
            .flat_map(|a| a["samples"].as_array().into_iter().flatten())
            .map(|s| &s["pred"])
            .collect();
        assert_eq!(paths.len(), 24);
        for g in [c["group"].as_str().unwrap(), "all"] {
            let e = mine
                .entry(g.to_string())
                .or_insert_with(|| (0, vec![[(0, 0.0, 0, 0.0, 0.0); 2]; 5]));
            e.0 += 1;
            for (ti, t) in times.iter().enumerate() {
                let k = (t * 10.0).round() as usize - 1;
                let Some(truth) = c["truth"][k].as_array() else {
                    continue;
                };
                for (axis, field) in ["x", "y"].iter().enumerate() {
                    let mut xs: Vec<f64> = paths
                        .iter()
                        .map(|p| p[field][k].as_f64().unwrap())
                        .collect();
                    let (crps, cov, width, mae) =
                        sample_scores(&mut xs, truth[axis].as_f64().unwrap());
                    let acc = &mut e.1[ti][axis];
                    acc.0 += 1;
                    acc.1 += crps;
                    acc.2 += cov as u64;
                    acc.3 += width;
                    acc.4 += mae;
                }
            }
        }
    }
    s.stop().await.unwrap();
    assert!(posted > 20, "{posted} cases");
    let groups = f["groups"].as_array().unwrap();
    let order = [
        "lane_change_4s",
        "lane_change_3s",
        "lane_change_2s",
        "lane_change_1_5s",
        "lane_change_1s",
        "lane_change_0_5s",
        "keep",
        "all",
    ];
    assert_eq!(
        groups
            .iter()
            .map(|g| g["key"].as_str().unwrap())
            .collect::<Vec<_>>(),
        order
            .into_iter()
            .filter(|k| mine.contains_key(*k))
            .collect::<Vec<_>>()
    );
    assert!(mine.len() > 3, "{:?}", mine.keys());
    for g in groups {
        let key = g["key"].as_str().unwrap();
        let (cases, sums) = &mine[key];
        assert_eq!(g["cases"].as_u64(), Some(*cases), "{key}");
        for (ti, pair) in g["times"].as_array().unwrap().iter().enumerate() {
            for axis in 0..2 {
                let rep = &pair[axis];
                let (n, crps, cov, width, mae) = sums[ti][axis];
                assert_eq!(rep["n"].as_u64(), Some(n), "{key} {ti} {axis}");
                assert_eq!(rep["covered"].as_u64(), Some(cov), "{key} {ti} {axis}");
                for (name, got, want) in [
                    ("crps", rep["crps_sum"].as_f64().unwrap(), crps),
                    ("width", rep["width_sum"].as_f64().unwrap(), width),
                    ("mean", rep["mean_abs_sum"].as_f64().unwrap(), mae),
                ] {
                    // The JSON carries the f32 positions' shortest decimals: at 100-200 m
                    // they differ from the f32 values the report scored by up to 8e-6 m.
                    assert!(
                        (got - want).abs() <= 2e-5 * n as f64,
                        "{key} t{ti} axis {axis} {name}: report {got}, over HTTP {want}"
                    );
                }
            }
        }
    }

    // Known answers from the fixture: keepers hold their lane at a constant speed, so the
    // in-lane constant velocity forecast is right laterally and longitudinally.
    let keep = groups.iter().find(|g| g["key"] == "keep").unwrap();
    for pair in keep["times"].as_array().unwrap() {
        for axis in 0..2 {
            let a = &pair[axis];
            let mae = a["forecast_abs_sum"][1].as_f64().unwrap() / a["n"].as_f64().unwrap();
            assert!(mae < 0.05, "in-lane CV on keepers: {mae}");
        }
    }
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("## The whole horizon: the served mixture as a distribution"));
    assert!(md.lines().any(|l| l.starts_with("| all | ")), "{md}");
}
