//! The CLI beside `serve`: `predict` prints what the server returns for the same request and
//! seed; `scene` turns a recorded frame into a request body.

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
    // A plain request, and a planner's: a tracked target, ego plans and a what-if.
    let mut tracked = scene();
    tracked["vehicles"][0] = json!({"id": 1, "x": 5.4, "y": 100.0,
        "history": {"t": [-0.3, -0.2, -0.1], "x": [5.46, 5.44, 5.42], "y": [94.0, 96.0, 98.0]}});
    let hold: Vec<f64> = (1..=20).map(|k| 92.0 + 2.2 * k as f64).collect();
    let requests = [
        json!({"scene": scene(), "targets": [1, 6], "samples": 40, "seed": 99}),
        json!({"scene": tracked, "targets": [1, 6], "samples": 40, "seed": 99,
               "ego": {"id": 2, "plans": [{"name": "hold", "x": vec![1.8; 20], "y": hold, "speed": vec![22.0; 20]}]},
               "what_if": [{"target": 1, "areas": [1, 2, 5], "overrides": [{"area": 2, "ttlc": 1.5}]}]}),
    ];
    let s = TestServer::start().await;
    for req in requests {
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
        let (status, server) = s.post(&req).await;
        assert_eq!(status, 200, "{server}");
        assert_eq!(strip_timing(cli), strip_timing(server));
    }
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

#[test]
fn cli_scene_turns_a_recorded_frame_into_a_request_that_predicts() {
    let dir = tempfile::tempdir().unwrap();
    // Three lanes, four vehicles each, 20 m apart; frame 30 is 3 s in.
    let tracks: Vec<_> = (0..12)
        .map(|i| {
            common::fixture_track(
                i,
                1 + (i % 3) as u32,
                20.0 * (i / 3) as f64,
                12.0,
                0..60,
                None,
            )
        })
        .collect();
    let csv = common::write_fixture(dir.path(), "rec", &tracks);
    // `scenecast scene` at frame 30 with three targets, and `extra` arguments.
    let scene_body = |extra: &[&str]| -> (Vec<u8>, Value) {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_scenecast"))
            .args(["scene", "--frame", "30", "--targets", "3", "--samples", "8"])
            .args(extra)
            .arg(&csv)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let body = serde_json::from_slice(&out.stdout).unwrap();
        (out.stdout, body)
    };
    let (stdout, body) = scene_body(&[]);
    assert_eq!(body["scene"]["vehicles"].as_array().unwrap().len(), 12);
    assert_eq!(body["targets"].as_array().unwrap().len(), 3);
    // Positions are the recorded ones at frame 30 (feet in the file, metres here).
    let v0 = body["scene"]["vehicles"]
        .as_array()
        .unwrap()
        .iter()
        .find(|v| v["id"] == 0)
        .unwrap();
    assert!((v0["y"].as_f64().unwrap() - 36.0).abs() < 0.05, "{v0}");
    assert!((v0["speed"].as_f64().unwrap() - 12.0).abs() < 0.05, "{v0}");
    let path = dir.path().join("req.json");
    // The body predicts, with the CLI that reads it.
    let predicted = |body: &[u8]| -> Value {
        std::fs::write(&path, body).unwrap();
        let p = run_predict(&path);
        assert!(p.status.success(), "{}", String::from_utf8_lossy(&p.stderr));
        serde_json::from_slice(&p.stdout).unwrap()
    };
    let r = predicted(&stdout);
    assert_eq!(r["predictions"].as_array().unwrap().len(), 3);
    // With two seconds of recorded positions the server tracks each vehicle itself.
    let (stdout, body) = scene_body(&["--history", "2"]);
    let h = &body["scene"]["vehicles"][0]["history"];
    assert_eq!(h["t"].as_array().unwrap().len(), 20, "{h}");
    assert_eq!(h["t"][0], -2.0);
    let r = predicted(&stdout);
    for t in r["predictions"].as_array().unwrap() {
        let speed = t["state"]["speed"].as_f64().unwrap();
        assert!((speed - 12.0).abs() < 0.5, "tracked speed {speed}");
    }
}
