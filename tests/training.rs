//! The training pipeline end to end on a tiny fixture: Rust `prepare` writes arrays, PyTorch
//! trains a few steps and exports ONNX, and tract loads the result, reproduces the golden pairs
//! and serves a prediction.

mod common;
#[path = "models.rs"]
#[allow(dead_code)]
mod models_check;

use common::{fleet, write_fixture};
use std::process::Command;

#[test]
fn prepare_train_export_and_serve() {
    let dir = tempfile::tempdir().unwrap();
    let tracks = fleet(40, 12.0, |i| 15.0 + (i % 5) as f64, 0..120);
    let csv = write_fixture(dir.path(), "fx", &tracks);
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
    assert_eq!(models_check::check_golden(&out), 8);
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
