//! The `predict` command prints what the server returns for the same request and seed.

mod common;

use common::{TestServer, models_dir, scene, strip_timing};
use serde_json::{Value, json};

/// Runs `scenecast predict FILE` on the test models.
fn run_predict(path: &std::path::Path) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_scenecast"))
        .arg("predict")
        .arg(path)
        .arg("--models")
        .arg(models_dir())
        .output()
        .unwrap()
}

#[tokio::test]
async fn cli_predict_matches_the_server() {
    let req = json!({"scene": scene(), "targets": [1, 6], "samples": 40, "seed": 99});
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("request.json");
    std::fs::write(&path, serde_json::to_vec(&req).unwrap()).unwrap();
    let out = run_predict(&path);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let cli: Value = serde_json::from_slice(&out.stdout).unwrap();
    let s = TestServer::start().await;
    let (status, server) = s.post(&req).await;
    assert_eq!(status, 200);
    assert_eq!(strip_timing(cli), strip_timing(server));
    s.stop().await.unwrap();
}

#[test]
fn cli_refuses_a_bad_scene_with_the_field_named() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.json");
    std::fs::write(&path, r#"{"scene": {"road": {"lane_markings": [0, 3.5]}, "vehicles": [{"id": 1, "x": 9.0, "y": 0, "speed": 10}]}}"#).unwrap();
    let out = run_predict(&path);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("scene.vehicles[0].x"), "{err}");
}
