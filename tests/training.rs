//! The training pipeline end to end on a tiny fixture: Rust `prepare` writes arrays, PyTorch
//! trains a few steps and exports ONNX, and tract loads the result, reproduces the golden pairs
//! and serves a prediction.

mod common;
#[path = "models.rs"]
#[allow(dead_code)]
mod models_check;

use scenecast::data::ngsim::{self, FT, Record, Track};
use std::process::Command;

fn track(id: u64, lane: u32, y0: f64, v: f64, change: Option<(u32, f64)>) -> Track {
    let rows = (0..120)
        .map(|f| {
            let t = f as f64 * 0.1;
            let c = |l: u32| (l as f64 - 0.5) * 3.6;
            let x = match change {
                Some((to, tc)) => {
                    let u = ((t - tc + 2.0) / 4.0).clamp(0.0, 1.0);
                    c(lane) + (c(to) - c(lane)) * 0.5 * (1.0 - (std::f64::consts::PI * u).cos())
                }
                None => c(lane),
            };
            Record {
                vehicle: id,
                frame: f,
                x,
                y: y0 + v * t,
                length: 4.6,
                width: 1.9,
                class: 2,
                speed: v,
                acceleration: 0.0,
                lane: lane as i64,
            }
        })
        .collect();
    Track { vehicle: id, rows }
}

#[test]
fn prepare_train_export_and_serve() {
    let dir = tempfile::tempdir().unwrap();
    let tracks: Vec<Track> = (0..40)
        .map(|i| {
            let lane = 1 + (i % 3) as u32;
            let change = match i % 4 {
                0 if lane < 3 => Some((lane + 1, 6.0)),
                1 if lane > 1 => Some((lane - 1, 7.0)),
                _ => None,
            };
            track(
                i,
                lane,
                10.0 + 12.0 * (i / 3) as f64,
                15.0 + (i % 5) as f64,
                change,
            )
        })
        .collect();
    let csv = dir.path().join("fx.csv");
    std::fs::write(&csv, ngsim::write_csv(&tracks)).unwrap();
    let marks: Vec<f64> = (0..=3).map(|k| k as f64 * 3.6 / FT).collect();
    std::fs::write(
        dir.path().join("fx.road.json"),
        serde_json::json!({"lane_markings_ft": marks}).to_string(),
    )
    .unwrap();
    let prep = dir.path().join("prep");
    scenecast::data::prepare::prepare(&[csv], None, &prep, &Default::default()).unwrap();
    let out = dir.path().join("models");
    let status = Command::new("python3")
        .args([
            "-m",
            "scenecast_train.train",
            "--max-steps",
            "3",
            "--max-epochs",
            "1",
            "--data",
        ])
        .arg(&prep)
        .arg("--out")
        .arg(&out)
        .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/training"))
        .output()
        .expect("python3");
    assert!(
        status.status.success(),
        "training failed:\n{}\n{}",
        String::from_utf8_lossy(&status.stdout),
        String::from_utf8_lossy(&status.stderr)
    );
    assert_eq!(models_check::check_golden(&out), 5);
    let set = std::sync::Arc::new(scenecast::models::ModelSet::load(&out).unwrap());
    assert!(set.manifest.trained);
    let p = scenecast::predictor::Predictor::new(set, 2).unwrap();
    let req = scenecast::api::PredictRequest::from_json(
        &serde_json::to_vec(
            &serde_json::json!({"scene": common::scene(), "samples": 16, "seed": 1}),
        )
        .unwrap(),
    )
    .unwrap()
    .validate(&Default::default())
    .unwrap();
    let r = p.predict(&req).unwrap();
    assert_eq!(r.predictions.len(), 8);
}
