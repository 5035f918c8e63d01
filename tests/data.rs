//! The data path on fixtures made here: a synthetic NGSIM file with known lane changes goes
//! through `prepare`; the events, labels, arrays and split are checked.

mod common;

use common::{fixture_track as vehicle, write_fixture};
use scenecast::data::events::{EventKind, Inputs};
use scenecast::data::ngsim::Track;
use scenecast::data::prepare::{PrepareOptions, Split, prepare};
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
        .find(|e| e.kind != EventKind::Keep)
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
        .filter(|e| e.kind == EventKind::LaneChangeLeft)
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
        .find(|e| e.kind == EventKind::Keep && e.vehicle == 1)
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
    let test = side.values().filter(|&&s| s == Split::Test).count();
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
            .all(|&i| s.events[i as usize].split == Split::Test)
    );
    let ev_train = read_i64(&out.join("simp/train/event.npy"));
    assert!(
        ev_train
            .iter()
            .all(|&i| s.events[i as usize].split == Split::Train)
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

/// A highD recording written here in highD's own format (25 Hz, image axes, both driving
/// directions): `scenecast highd` maps it back to our frame within interpolation error, lanes
/// from the median side, and `prepare` finds its two lane changes.
#[test]
fn highd_reader_round_trips_a_generated_recording() {
    let dir = tempfile::tempdir().unwrap();
    let (upper, lower) = ([4.0, 7.75, 11.5, 15.25], [20.0, 23.75, 27.5, 31.25]);
    let centre = |lane: f64| (lane - 0.5) * 3.75;
    // (id, direction, start front m, speed m/s, from lane, to lane): our frame, driver's view.
    let vehicles = [
        (1u64, 2u8, 60.0, 30.0, 1.0, 1.0),
        (2, 2, 20.0, 28.0, 2.0, 1.0),
        (3, 2, 80.0, 25.0, 3.0, 3.0),
        (4, 1, 50.0, 25.0, 2.0, 2.0),
        (5, 1, 10.0, 27.0, 3.0, 2.0),
    ];
    let (length, width) = (4.5, 1.8);
    // Lateral position at t: a cosine move over 4 s centred on 6 s.
    let lateral = |from: f64, to: f64, t: f64| {
        let u = ((t - 4.0) / 4.0).clamp(0.0, 1.0);
        centre(from) + (centre(to) - centre(from)) * 0.5 * (1.0 - (std::f64::consts::PI * u).cos())
    };
    let lateral_speed = |from: f64, to: f64, t: f64| {
        let u = (t - 4.0) / 4.0;
        if (0.0..=1.0).contains(&u) {
            (centre(to) - centre(from))
                * 0.5
                * std::f64::consts::PI
                * (std::f64::consts::PI * u).sin()
                / 4.0
        } else {
            0.0
        }
    };
    let x_image_end = 400.0;
    let mut tracks = String::from(
        "frame,id,x,y,width,height,xVelocity,yVelocity,xAcceleration,yAcceleration,frontSightDistance,backSightDistance,dhw,thw,ttc,precedingXVelocity,precedingId,followingId,leftPrecedingId,leftAlongsideId,leftFollowingId,rightPrecedingId,rightAlongsideId,rightFollowingId,laneId\n",
    );
    let mut meta = String::from(
        "id,width,height,initialFrame,finalFrame,numFrames,class,drivingDirection,traveledDistance,minXVelocity,maxXVelocity,meanXVelocity,minDHW,minTHW,minTTC,numLaneChanges\n",
    );
    for &(id, d, y0, v, from, to) in &vehicles {
        meta += &format!(
            "{id},{length},{width},1,300,300,{},{d},{},{v},{v},{v},-1,-1,-1,{}\n",
            if id == 3 { "Truck" } else { "Car" },
            v * 12.0,
            (from != to) as u8
        );
        for f in 1..=300 {
            let t = (f - 1) as f64 / 25.0;
            let (front, lat, vlat) = (y0 + v * t, lateral(from, to, t), lateral_speed(from, to, t));
            // Image axes: y grows downwards; direction 2 drives towards +x below the median,
            // direction 1 towards -x above it (its left, the median side, is +y).
            let (x, y, vx, vy) = match d {
                2 => (front - length, lower[0] + lat - width / 2.0, v, vlat),
                _ => (x_image_end - front, upper[3] - lat - width / 2.0, -v, -vlat),
            };
            tracks += &format!(
                "{f},{id},{x:.3},{y:.3},{length},{width},{vx:.3},{vy:.3},0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,{}\n",
                if d == 2 { 5 } else { 2 }
            );
        }
    }
    let rec = format!(
        "id,frameRate,locationId,speedLimit,month,weekDay,startTime,duration,totalDrivenDistance,totalDrivenTime,numVehicles,numCars,numTrucks,upperLaneMarkings,lowerLaneMarkings\n\
         7,25,2,-1,09.2017,Tue,08:38,12.0,1000,60,5,4,1,{},{}\n",
        upper.map(|m| m.to_string()).join(";"),
        lower.map(|m| m.to_string()).join(";")
    );
    let raw = dir.path().join("raw");
    std::fs::create_dir(&raw).unwrap();
    std::fs::write(raw.join("07_tracks.csv"), tracks).unwrap();
    std::fs::write(raw.join("07_tracksMeta.csv"), meta).unwrap();
    std::fs::write(raw.join("07_recordingMeta.csv"), rec).unwrap();

    let out = dir.path().join("ngsim");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_scenecast"))
        .arg("highd")
        .arg(raw.join("07"))
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let files = [out.join("07_dir1.csv"), out.join("07_dir2.csv")];
    for f in &files {
        let road = scenecast::data::road::read(&scenecast::data::road::beside(f)).unwrap();
        for (m, want) in road.markings().iter().zip([0.0, 3.75, 7.5, 11.25]) {
            assert!(
                (m - want).abs() < 1e-9,
                "{}: {:?}",
                f.display(),
                road.markings()
            );
        }
    }
    for (file, d) in files.iter().zip([1u8, 2]) {
        let read = scenecast::data::ngsim::read(file).unwrap();
        let mine: Vec<_> = vehicles.iter().filter(|v| v.1 == d).collect();
        assert_eq!(read.len(), mine.len(), "{}", file.display());
        for (t, &&(id, _, y0, v, from, to)) in read.iter().zip(&mine) {
            assert_eq!(t.vehicle, id);
            // 12 s at 10 Hz: frames 0..=119.
            assert_eq!((t.rows[0].frame, t.rows.len()), (0, 120));
            // Direction 1's longitudinal origin is the recording's far end: positions agree up
            // to one constant, which the first row fixes.
            let offset = t.rows[0].y - y0;
            assert!(
                d == 1 || offset.abs() < 0.01,
                "direction 2 keeps its origin"
            );
            for r in &t.rows {
                let time = r.frame as f64 * 0.1;
                assert!(
                    (r.y - offset - (y0 + v * time)).abs() < 0.01,
                    "{id} y at {time}"
                );
                assert!(
                    (r.x - lateral(from, to, time)).abs() < 0.01,
                    "{id} x at {time}: {}",
                    r.x
                );
                assert!((r.speed - v).abs() < 0.01);
                assert_eq!(r.class, if id == 3 { 3 } else { 2 });
                assert!((r.length - length).abs() < 0.01 && (r.width - width).abs() < 0.01);
            }
            let lanes = (t.rows[0].lane, t.rows[t.rows.len() - 1].lane);
            assert_eq!(lanes, (from as i64, to as i64), "vehicle {id}");
        }
    }
    let s = prepare(
        &files,
        None,
        &dir.path().join("prep"),
        &PrepareOptions::default(),
    )
    .unwrap();
    let lc: usize = s.sources.iter().map(|x| x.lane_changes).sum();
    assert_eq!(lc, 2);
}
