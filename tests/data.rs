//! The data path on fixtures made here: a synthetic NGSIM file with known lane changes goes
//! through `prepare`; the events, labels, arrays and split are checked.

mod common;

use common::{fixture_track as vehicle, write_fixture};
use scenecast::data::events::Inputs;
use scenecast::data::ngsim::Track;
use scenecast::data::prepare::{PrepareOptions, prepare};
use std::path::Path;

fn read_npy_shape(path: &Path) -> Vec<usize> {
    let b = std::fs::read(path).unwrap();
    assert_eq!(&b[..6], b"\x93NUMPY");
    let len = u16::from_le_bytes([b[8], b[9]]) as usize;
    assert_eq!((10 + len) % 64, 0, "header not aligned");
    let h = std::str::from_utf8(&b[10..10 + len]).unwrap();
    let s = &h[h.find("'shape': (").unwrap() + 10..];
    let s = &s[..s.find(')').unwrap()];
    let shape: Vec<usize> = s
        .split(',')
        .filter(|x| !x.trim().is_empty())
        .map(|x| x.trim().parse().unwrap())
        .collect();
    let n: usize = shape.iter().product();
    let elem = if h.contains("<i8") { 8 } else { 4 };
    assert_eq!(b.len(), 10 + len + n * elem);
    shape
}

fn read_f32(path: &Path) -> Vec<f32> {
    let b = std::fs::read(path).unwrap();
    let len = u16::from_le_bytes([b[8], b[9]]) as usize;
    b[10 + len..]
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

fn read_i64(path: &Path) -> Vec<i64> {
    let b = std::fs::read(path).unwrap();
    let len = u16::from_le_bytes([b[8], b[9]]) as usize;
    b[10 + len..]
        .chunks_exact(8)
        .map(|c| i64::from_le_bytes(c.try_into().unwrap()))
        .collect()
}

fn lc_end_plus_margin(s: &scenecast::data::prepare::Summary) -> i64 {
    s.events
        .iter()
        .find(|e| e.kind != "keep")
        .map(|e| e.end + 10)
        .unwrap()
}

#[test]
fn lane_change_is_found_labelled_and_written() {
    let dir = tempfile::tempdir().unwrap();
    // P (1) in lane 2 at 20 m/s crosses into lane 1 at t = 6 s; car2 (2) in lane 1 is slower and
    // starts 5 m behind, so P passes it: area 2. Vehicle 3 keeps lane 3.
    let tracks = vec![
        vehicle(1, 2, 100.0, 20.0, 0..120, Some((1, 6.0))),
        vehicle(2, 1, 95.0, 17.0, 0..120, None),
        vehicle(3, 3, 80.0, 18.0, 0..120, None),
    ];
    let csv = write_fixture(dir.path(), "fixture", &tracks);
    let out = dir.path().join("prep");
    // SIMP rows from the smoothed tracks here, so that every frame is labelled; the causal
    // default is checked below.
    let opts = PrepareOptions {
        test_fraction: 0.0,
        inputs: Inputs::Smoothed,
        ..Default::default()
    };
    let s = prepare(std::slice::from_ref(&csv), None, &out, &opts).unwrap();
    assert_eq!(s.sources[0].lane_changes, 1);
    let lc: Vec<_> = s
        .events
        .iter()
        .filter(|e| e.kind == "lane_change_left")
        .collect();
    assert_eq!(lc.len(), 1);
    assert_eq!(lc[0].vehicle, 1);
    // The centre crosses the marking at 6.0 s: frame 60 is the first frame in lane 1.
    assert!(
        (lc[0].end - 60).abs() <= 1,
        "crossing at frame {}",
        lc[0].end
    );
    assert_eq!(lc[0].rows, 60);
    assert_eq!(s.simp_rows["train"]["2"], 60);
    assert_eq!(s.simp_rows["train"]["1"], 0);
    // One keep window per vehicle; P's comes after its lane change, 1 s clear of it.
    assert_eq!(s.event_counts["train"]["keep"], 3);
    let p_keep = s
        .events
        .iter()
        .find(|e| e.kind == "keep" && e.vehicle == 1)
        .unwrap();
    assert!(p_keep.start > lc_end_plus_margin(&s));

    let simp = out.join("simp/train");
    let n = read_npy_shape(&simp.join("features.npy"))[0];
    assert_eq!(
        read_npy_shape(&simp.join("features.npy")),
        vec![n, scenecast::features::N_SIMP_FEATURES]
    );
    assert_eq!(read_npy_shape(&simp.join("mask.npy")), vec![n, 5]);
    assert_eq!(read_npy_shape(&simp.join("area.npy")), vec![n]);
    let area = read_i64(&simp.join("area.npy"));
    let y = read_f32(&simp.join("y.npy"));
    let lc_rows: Vec<usize> = (0..n).filter(|&i| area[i] == 1).collect();
    // y_t counts down 6.0 .. 0.1 s; y_s is P's lead over car2 at the crossing: 5 m + 3 m/s * 6 s.
    let yt: Vec<f32> = lc_rows.iter().map(|&i| y[2 * i + 1]).collect();
    assert!(
        (yt[0] - 6.0).abs() < 0.11 && (yt[59] - 0.1).abs() < 0.11,
        "{yt:?}"
    );
    let ys = y[2 * lc_rows[0]];
    assert!((ys - 23.0).abs() < 1.0, "y_s {ys}");
    // CVAE: 60 pass transitions (and as many without time) on the lateral state, and on the
    // paper's state for the ablation.
    assert_eq!(s.cvae_rows["train"]["pass"], 60);
    assert_eq!(s.cvae_rows["train"]["pass_notime"], 60);
    assert_eq!(
        read_npy_shape(&out.join("cvae/pass/train/cond.npy")),
        vec![60, 16]
    );
    assert_eq!(
        read_npy_shape(&out.join("cvae/pass_notime/train/cond.npy")),
        vec![60, 15]
    );
    assert_eq!(
        read_npy_shape(&out.join("cvae_paper/pass/train/cond.npy")),
        vec![60, 11]
    );
    // The lateral layout's actions change P's lateral speed, mirrored into the move: up to
    // the crossing P speeds up towards the mark (to pi / 8 * 3.6 = 1.41 m/s at the crossing).
    let act = read_f32(&out.join("cvae/pass/train/action.npy"));
    let dvx: f32 = act.chunks(4).map(|a| a[0]).sum();
    assert!((dvx - 1.41).abs() < 0.2, "sum of dvx {dvx}");
    // The paper's actions are displacements: P moves left by half a lane (1.8 m) up to the
    // crossing. car2's speed is constant in both.
    let paper = read_f32(&out.join("cvae_paper/pass/train/action.npy"));
    let dx: f32 = paper.chunks(4).map(|a| a[0]).sum();
    assert!((dx + 1.8).abs() < 0.2, "sum of dx {dx}");
    assert!(
        act.chunks(4)
            .chain(paper.chunks(4))
            .all(|a| a[3].abs() < 0.05)
    );

    // With the default causal inputs, SIMP rows lose only frames where the tracker's lane is
    // not the smoothed one (around the crossing); the CVAE rows are the same.
    let causal = prepare(
        &[csv],
        None,
        &dir.path().join("causal"),
        &PrepareOptions {
            test_fraction: 0.0,
            ..Default::default()
        },
    )
    .unwrap();
    let rows = causal.simp_rows["train"]["2"];
    assert!((55..=60).contains(&rows), "{rows} causal rows");
    assert_eq!(causal.cvae_rows, s.cvae_rows);
}

#[test]
fn split_keeps_every_vehicle_on_one_side() {
    let dir = tempfile::tempdir().unwrap();
    // 60 vehicles, half of them changing lanes twice (right then left), in two files.
    let mut inputs = vec![];
    for file in 0..2 {
        let tracks: Vec<Track> = (0..60)
            .map(|i| {
                let lane = 1 + (i % 3) as u32;
                let y0 = 20.0 + 9.0 * (i / 3) as f64;
                if i % 2 == 0 && lane < 3 {
                    vehicle(i, lane, y0, 18.0, 0..100, Some((lane + 1, 5.0)))
                } else {
                    vehicle(i, lane, y0, 18.0, 0..100, None)
                }
            })
            .collect();
        inputs.push(write_fixture(dir.path(), &format!("f{file}"), &tracks));
    }
    let out = dir.path().join("prep");
    let opts = PrepareOptions {
        test_fraction: 0.5,
        ..Default::default()
    };
    let s = prepare(&inputs, None, &out, &opts).unwrap();
    let mut side = std::collections::HashMap::new();
    for e in &s.events {
        let prev = side.insert((e.source.clone(), e.vehicle), e.split);
        assert!(
            prev.is_none() || prev == Some(e.split),
            "vehicle {} of {} on both sides",
            e.vehicle,
            e.source
        );
    }
    let test = side.values().filter(|&&s| s == "test").count();
    assert!(
        test > 20 && test < 100,
        "test vehicles {test} of {}",
        side.len()
    );
    // Rows follow their event's side.
    let ev_test = read_i64(&out.join("simp/test/event.npy"));
    assert!(
        ev_test
            .iter()
            .all(|&i| s.events[i as usize].split == "test")
    );
    let ev_train = read_i64(&out.join("simp/train/event.npy"));
    assert!(
        ev_train
            .iter()
            .all(|&i| s.events[i as usize].split == "train")
    );
    // With global ids the same vehicle id lands on one side in every file.
    let g = prepare(
        &inputs,
        None,
        &dir.path().join("g"),
        &PrepareOptions {
            ids_global: true,
            ..opts
        },
    )
    .unwrap();
    let mut by_id = std::collections::HashMap::new();
    for e in &g.events {
        assert_eq!(*by_id.entry(e.vehicle).or_insert(e.split), e.split);
    }
}
