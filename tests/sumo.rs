//! Simulated traffic end to end: SUMO (installed by scripts/test) generates 30 s of US-101-like
//! traffic, converted to NGSIM CSV, and `prepare` turns it into training arrays.

mod common;

use std::process::Command;

/// Runs sumo/generate.py for 30 s after a 60 s warm-up with `args`, into a new directory.
fn generate(args: &[&str]) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/sumo/generate.py");
    common::run_ok(
        Command::new("python3")
            .arg(script)
            .args(["--minutes", "0.5", "--warmup", "60"])
            .args(args)
            .arg("--out")
            .arg(dir.path()),
        "generate.py",
    );
    dir
}

#[test]
fn sumo_traffic_goes_through_prepare() {
    let dir = generate(&["--seed", "3"]);
    let csv = dir.path().join("sumo_us101_s3.csv");
    let road: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("sumo_us101_s3.road.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(
        road["lane_markings_ft"].as_array().unwrap().len(),
        7,
        "five lanes plus the auxiliary lane"
    );
    assert_eq!(road["teleports"], 0);
    let tracks = scenecast::data::ngsim::read(&csv).unwrap();
    assert!(tracks.len() > 50, "{} vehicles", tracks.len());
    // Positions are inside the road and 0.1 s apart, as NGSIM's.
    for t in &tracks {
        assert!(t.rows.windows(2).all(|w| w[1].frame == w[0].frame + 1));
        assert!(
            t.rows
                .iter()
                .all(|r| r.x > 0.0 && r.x < 22.0 && (1..=6).contains(&r.lane))
        );
    }
    let prep = dir.path().join("prep");
    let opts = scenecast::data::prepare::PrepareOptions::default();
    let s = scenecast::data::prepare::prepare(&[csv], None, &prep, &opts).unwrap();
    assert!(
        s.sources[0].lane_changes > 0,
        "no lane changes in 30 s of sublane traffic"
    );
    let rows: usize = s.simp_rows.values().flat_map(|m| m.values()).sum();
    assert!(rows > 1000, "{rows} SIMP rows");
    assert!(prep.join("cvae/yield/train/cond.npy").exists());
}

#[test]
fn freeway_scenario_has_its_lanes_widths_and_free_flow_speeds() {
    // The parametrised scenario: three lanes of 3.4 m at a 30 m/s limit, light demand.
    let dir = generate(&[
        "--scenario",
        "freeway",
        "--lanes",
        "3",
        "--lane-width",
        "3.4",
        "--speed-limit",
        "30",
        "--demand",
        "2400",
        "--seed",
        "4",
    ]);
    let csv = dir.path().join("sumo_freeway_s4.csv");
    let road = scenecast::data::road::read(&scenecast::data::road::beside(&csv)).unwrap();
    let m = road.markings();
    assert_eq!(m.len(), 4, "three lanes: {m:?}");
    for w in m.windows(2) {
        assert!((w[1] - w[0] - 3.4).abs() < 0.01, "lane width {:?}", m);
    }
    let tracks = scenecast::data::ngsim::read(&csv).unwrap();
    assert!(tracks.len() > 20, "{} vehicles", tracks.len());
    let mut speeds: Vec<f64> = tracks
        .iter()
        .flat_map(|t| t.rows.iter().map(|r| r.speed))
        .collect();
    speeds.sort_by(f64::total_cmp);
    let median = speeds[speeds.len() / 2];
    // Free flow: the median car runs near the limit, far above the US-101 scenario's 14 m/s.
    assert!(median > 24.0 && median < 36.0, "median speed {median}");
    let trucks = tracks.iter().filter(|t| t.rows[0].class == 3);
    assert!(trucks.flat_map(|t| &t.rows).all(|r| r.speed <= 25.5));
}

#[test]
fn freeway_ramps_add_an_auxiliary_lane_that_traffic_enters_and_leaves() {
    // Five lanes plus the auxiliary lane from the on-ramp to the off-ramp: six in the section.
    let dir = generate(&[
        "--scenario",
        "freeway",
        "--lanes",
        "5",
        "--lane-width",
        "3.6",
        "--speed-limit",
        "31",
        "--demand",
        "6000",
        "--ramps",
        "--seed",
        "5",
    ]);
    let csv = dir.path().join("sumo_freeway_s5.csv");
    let road = scenecast::data::road::read(&scenecast::data::road::beside(&csv)).unwrap();
    assert_eq!(road.markings().len(), 7, "{:?}", road.markings());
    let tracks = scenecast::data::ngsim::read(&csv).unwrap();
    // Lane 6 (the rightmost, NGSIM numbering) holds merging and exiting vehicles, and some of
    // them are seen in another lane as well: they merge in or move over to exit.
    let in_aux = |t: &scenecast::data::ngsim::Track| t.rows.iter().any(|r| r.lane == 6);
    let aux: Vec<_> = tracks.iter().filter(|t| in_aux(t)).collect();
    assert!(
        aux.len() >= 10,
        "{} vehicles in the auxiliary lane",
        aux.len()
    );
    let changed = aux
        .iter()
        .filter(|t| t.rows.iter().any(|r| r.lane == 5))
        .count();
    assert!(changed >= 3, "{changed} vehicles between lanes 5 and 6");
}

#[test]
fn lateral_wander_moves_keepers_inside_their_lane_only() {
    let plain = generate(&["--seed", "3"]);
    let wandered = generate(&["--seed", "3", "--wander"]);
    // generate.py --wander is sumo/wander.py applied to SUMO's file: the same bytes.
    let copy = tempfile::tempdir().unwrap();
    for f in ["sumo_us101_s3.csv", "sumo_us101_s3.road.json"] {
        std::fs::copy(plain.path().join(f), copy.path().join(f)).unwrap();
    }
    common::run_ok(
        Command::new("python3")
            .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/sumo/wander.py"))
            .arg(copy.path().join("sumo_us101_s3.csv"))
            .args(["--seed", "3"]),
        "wander.py",
    );
    let read = |d: &std::path::Path| std::fs::read(d.join("sumo_us101_s3.csv")).unwrap();
    assert_eq!(read(copy.path()), read(wandered.path()));

    let plain_csv = plain.path().join("sumo_us101_s3.csv");
    let road = scenecast::data::road::read(&scenecast::data::road::beside(&plain_csv)).unwrap();
    let a = scenecast::data::ngsim::read(&plain_csv).unwrap();
    let b = scenecast::data::ngsim::read(&wandered.path().join("sumo_us101_s3.csv")).unwrap();
    assert_eq!(a.len(), b.len());
    let (mut moved, mut rows, mut still_plain, mut still_wandered) = (0, 0, 0, 0);
    for (ta, tb) in a.iter().zip(&b) {
        assert_eq!(ta.rows.len(), tb.rows.len());
        for (ra, rb) in ta.rows.iter().zip(&tb.rows) {
            assert_eq!(
                (ra.frame, ra.y),
                (rb.frame, rb.y),
                "only lateral positions change"
            );
            // Never across a mark: every row stays in the lane SUMO put it in.
            assert_eq!(
                road.lane_of(ra.x),
                road.lane_of(rb.x),
                "vehicle {}",
                ra.vehicle
            );
            assert!((ra.x - rb.x).abs() < 1.5, "{} m of wander", ra.x - rb.x);
            moved += ((ra.x - rb.x).abs() > 0.02) as usize;
            rows += 1;
        }
        // Drivers that SUMO holds still sideways (lateral step under 1 mm/0.1 s) now move.
        for (wa, wb) in ta.rows.windows(2).zip(tb.rows.windows(2)) {
            still_plain += ((wa[1].x - wa[0].x).abs() < 1e-3) as usize;
            still_wandered += ((wb[1].x - wb[0].x).abs() < 1e-3) as usize;
        }
    }
    assert!(moved * 2 > rows, "{moved} of {rows} rows moved");
    assert!(
        still_wandered * 4 < still_plain,
        "rows without lateral motion: {still_plain} plain, {still_wandered} wandered"
    );
}
