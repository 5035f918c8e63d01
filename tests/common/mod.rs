//! Shared helpers of the integration tests: untrained models made once per test binary, a
//! real server on a loopback port, and scenes.
#![allow(dead_code)]

use scenecast::server::{ServeArgs, run};
use scenecast::tract::modelgen::{GenSpec, write_models};
use serde_json::{Value, json};
use std::path::PathBuf;
use std::sync::OnceLock;
use std::time::Duration;

/// A directory of untrained models of the right shapes, written once.
pub fn models_dir() -> PathBuf {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        let d = tempfile::tempdir().expect("tempdir");
        write_models(d.path(), &GenSpec::default()).expect("write models");
        d
    })
    .path()
    .to_path_buf()
}

/// Copies a model directory's files and its `golden/` pairs (not the per-fold decoder sets)
/// into `to`, which is created; tests then edit or train from the copy.
pub fn copy_models(from: &std::path::Path, to: &std::path::Path) {
    for sub in ["", "golden"] {
        if !from.join(sub).is_dir() {
            continue;
        }
        std::fs::create_dir_all(to.join(sub)).expect("model copy dir");
        for e in std::fs::read_dir(from.join(sub)).expect("model dir") {
            let e = e.expect("model dir entry");
            if e.file_type().expect("file type").is_file() {
                std::fs::copy(e.path(), to.join(sub).join(e.file_name())).expect("copy model file");
            }
        }
    }
}

/// Runs `cmd` (`what` names it in the message); panics with its output unless it succeeds.
pub fn run_ok(cmd: &mut std::process::Command, what: &str) -> std::process::Output {
    let out = cmd.output().unwrap_or_else(|e| panic!("{what}: {e}"));
    assert!(
        out.status.success(),
        "{what} failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// A response body that must be JSON.
fn json_body(bytes: &[u8]) -> Value {
    serde_json::from_slice(bytes)
        .unwrap_or_else(|e| panic!("non-JSON body ({e}): {:?}", String::from_utf8_lossy(bytes)))
}

/// The default arguments on the test models with 2 workers, then `tweak`.
pub fn test_args(tweak: impl FnOnce(&mut ServeArgs)) -> ServeArgs {
    let mut args = ServeArgs::defaults();
    args.models = models_dir();
    args.workers = 2;
    // Debug builds on a shared 2-core machine: the deadline is tested where it is set.
    args.deadline_ms = 30_000;
    tweak(&mut args);
    args
}

/// A server started with `run()` on 127.0.0.1:0.
pub struct TestServer {
    pub base: String,
    pub client: reqwest::Client,
    shutdown: Option<tokio::sync::oneshot::Sender<()>>,
    handle: Option<tokio::task::JoinHandle<anyhow::Result<()>>>,
}

impl TestServer {
    /// Starts a server with the test models and `tweak` applied to the default arguments;
    /// waits until it is ready when `wait_ready`.
    pub async fn start_with(tweak: impl FnOnce(&mut ServeArgs), wait_ready: bool) -> TestServer {
        let args = test_args(tweak);
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
            .await
            .expect("bind");
        let base = format!("http://{}", listener.local_addr().expect("addr"));
        let (tx, rx) = tokio::sync::oneshot::channel::<()>();
        let handle = tokio::spawn(run(args, listener, async move {
            let _ = rx.await;
        }));
        let client = reqwest::Client::builder()
            .timeout(Duration::from_secs(120))
            .build()
            .expect("client");
        let s = TestServer {
            base,
            client,
            shutdown: Some(tx),
            handle: Some(handle),
        };
        if wait_ready {
            s.wait_ready().await;
        }
        s
    }

    /// Starts a ready server with the default arguments.
    pub async fn start() -> TestServer {
        Self::start_with(|_| {}, true).await
    }

    /// Polls `/readyz` until 200 (30 s at most).
    pub async fn wait_ready(&self) {
        for _ in 0..600 {
            let r = self
                .client
                .get(format!("{}/readyz", self.base))
                .send()
                .await;
            if r.is_ok_and(|r| r.status() == 200) {
                return;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        panic!("server never became ready");
    }

    /// Posts raw bytes to /predict; returns status, headers and parsed JSON body.
    pub async fn post_raw(
        &self,
        body: impl Into<reqwest::Body>,
    ) -> (u16, reqwest::header::HeaderMap, Value) {
        let r = self
            .client
            .post(format!("{}/predict", self.base))
            .header("content-type", "application/json")
            .body(body)
            .send()
            .await
            .expect("send");
        let status = r.status().as_u16();
        let headers = r.headers().clone();
        let bytes = r.bytes().await.expect("body");
        (status, headers, json_body(&bytes))
    }

    /// Posts raw bytes to /predict in the background (JSON content type); the task resolves
    /// to the status. Tests use it to hold a slot, a budget or a drain open.
    pub fn post_in_background(
        &self,
        body: Vec<u8>,
    ) -> tokio::task::JoinHandle<reqwest::Result<u16>> {
        let request = self
            .client
            .post(format!("{}/predict", self.base))
            .header("content-type", "application/json")
            .body(body);
        tokio::spawn(async move { request.send().await.map(|r| r.status().as_u16()) })
    }

    /// Posts a JSON value to /predict.
    pub async fn post(&self, body: &Value) -> (u16, Value) {
        let (s, _, v) = self
            .post_raw(serde_json::to_vec(body).expect("encode"))
            .await;
        (s, v)
    }

    /// GET a path; returns status and body text.
    pub async fn get(&self, path: &str) -> (u16, String) {
        let r = self
            .client
            .get(format!("{}{path}", self.base))
            .send()
            .await
            .expect("send");
        (r.status().as_u16(), r.text().await.expect("text"))
    }

    /// Triggers graceful shutdown and waits for `run` to return.
    pub async fn stop(mut self) -> anyhow::Result<()> {
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
        match self.handle.take() {
            Some(h) => h.await.expect("join"),
            None => Ok(()),
        }
    }
}

/// The service without a socket: `server::app` on models loaded from `ServeArgs::models`,
/// each request sent with `tower::ServiceExt::oneshot`. Same calls as [`TestServer`] for the
/// tests that are about requests and responses rather than connections or the lifecycle.
pub struct InProcess {
    app: axum::Router,
    /// The predictor the router serves.
    pub predictor: std::sync::Arc<scenecast::predictor::Predictor>,
}

impl InProcess {
    /// The router with the test models and `tweak` applied to the default arguments (models
    /// loaded before it answers, so it is ready at once).
    pub fn start_with(tweak: impl FnOnce(&mut ServeArgs)) -> InProcess {
        let args = test_args(tweak);
        let models = scenecast::tract::load_models(&args.models).expect("models load");
        let predictor = std::sync::Arc::new(
            scenecast::predictor::Predictor::new(std::sync::Arc::new(models), args.worker_count())
                .expect("predictor"),
        );
        InProcess {
            app: scenecast::server::app(&args, predictor.clone()),
            predictor,
        }
    }

    /// The router with the default arguments.
    pub fn start() -> InProcess {
        Self::start_with(|_| {})
    }

    /// Sends one request; returns status, headers and the whole body.
    pub async fn send(
        &self,
        req: axum::http::Request<axum::body::Body>,
    ) -> (u16, axum::http::HeaderMap, axum::body::Bytes) {
        use http_body_util::BodyExt;
        use tower::ServiceExt;
        let r = self.app.clone().oneshot(req).await.expect("infallible");
        let (status, headers) = (r.status().as_u16(), r.headers().clone());
        let bytes = r.into_body().collect().await.expect("body").to_bytes();
        (status, headers, bytes)
    }

    /// Posts raw bytes to /predict; returns status, headers and parsed JSON body.
    pub async fn post_raw(
        &self,
        body: impl Into<axum::body::Body>,
    ) -> (u16, axum::http::HeaderMap, Value) {
        let req = axum::http::Request::post("/predict")
            .header("content-type", "application/json")
            .body(body.into())
            .expect("request");
        let (status, headers, bytes) = self.send(req).await;
        (status, headers, json_body(&bytes))
    }

    /// Posts a JSON value to /predict.
    pub async fn post(&self, body: &Value) -> (u16, Value) {
        let (s, _, v) = self
            .post_raw(serde_json::to_vec(body).expect("encode"))
            .await;
        (s, v)
    }

    /// GET a path; returns status and body text.
    pub async fn get(&self, path: &str) -> (u16, String) {
        let req = axum::http::Request::get(path)
            .body(axum::body::Body::empty())
            .expect("request");
        let (status, _, bytes) = self.send(req).await;
        (status, String::from_utf8_lossy(&bytes).into_owned())
    }

    /// Nothing to stop (the same call as [`TestServer::stop`]).
    pub async fn stop(self) -> anyhow::Result<()> {
        Ok(())
    }
}

/// Reads what the server sends on a raw connection until it closes it or `within` passes;
/// returns the text and whether the server closed.
pub async fn read_until_close(c: &mut tokio::net::TcpStream, within: Duration) -> (String, bool) {
    use tokio::io::AsyncReadExt;
    let mut out = Vec::new();
    let mut buf = [0u8; 4096];
    let end = std::time::Instant::now() + within;
    loop {
        let left = end.saturating_duration_since(std::time::Instant::now());
        match tokio::time::timeout(left, c.read(&mut buf)).await {
            Ok(Ok(0)) | Ok(Err(_)) => return (String::from_utf8_lossy(&out).into(), true),
            Ok(Ok(n)) => out.extend_from_slice(&buf[..n]),
            Err(_) => return (String::from_utf8_lossy(&out).into(), false),
        }
    }
}

/// A four-lane scene: target 1 in lane 2 with neighbours on both sides (the paper's figure).
pub fn scene() -> Value {
    json!({
        "road": {"lane_markings": [0.0, 3.6, 7.2, 10.8, 14.4]},
        "vehicles": [
            {"id": 1, "x": 5.4, "y": 100.0, "speed": 20.0, "acceleration": 0.3, "lateral_velocity": -0.2},
            {"id": 2, "x": 1.8, "y": 92.0, "speed": 22.0},
            {"id": 3, "x": 1.8, "y": 125.0, "speed": 21.0},
            {"id": 4, "x": 1.7, "y": 60.0, "speed": 23.0},
            {"id": 5, "x": 5.5, "y": 130.0, "speed": 18.5},
            {"id": 6, "x": 9.0, "y": 108.0, "speed": 17.0, "length": 12.0, "width": 2.5},
            {"id": 7, "x": 9.1, "y": 80.0, "speed": 18.0},
            {"id": 8, "x": 12.6, "y": 95.0, "speed": 16.0}
        ]
    })
}

/// A scene of `n` vehicles spread over five lanes.
pub fn big_scene(n: usize) -> Value {
    let vehicles: Vec<Value> = (0..n)
        .map(|i| {
            let lane = i % 5;
            json!({"id": 100 + i, "x": 1.8 + 3.6 * lane as f64, "y": 20.0 + 11.0 * (i / 5) as f64 + 3.0 * lane as f64,
                   "speed": 15.0 + (i % 7) as f64})
        })
        .collect();
    json!({"road": {"lane_markings": [0.0, 3.6, 7.2, 10.8, 14.4, 18.0]}, "vehicles": vehicles})
}

/// A request that keeps the workers busy for a while: every one of `n` vehicles of
/// `big_scene(n)` a target with `samples` samples, no trajectories returned.
pub fn long_request(n: usize, samples: usize) -> Vec<u8> {
    let targets: Vec<u64> = (100..100 + n as u64).collect();
    serde_json::to_vec(&json!({"scene": big_scene(n), "targets": targets, "samples": samples, "seed": 5, "output": {"samples_per_area": 0}}))
        .expect("encode")
}

/// Removes the fields that legitimately differ between two runs of the same request.
pub fn strip_timing(mut v: Value) -> Value {
    if let Some(o) = v.as_object_mut() {
        o.remove("compute_ms");
    }
    v
}

/// Lane width of the synthetic NGSIM fixtures (m).
pub const FIXTURE_LANE: f64 = 3.6;

/// A synthetic NGSIM track: constant speed in `lane`, optionally changing to `to` with a
/// cosine lateral profile of 4 s centred on `t_cross` seconds (the centre crosses the marking
/// at `t_cross`).
pub fn fixture_track(
    id: u64,
    lane: u32,
    y0: f64,
    v: f64,
    frames: std::ops::Range<i64>,
    change: Option<(u32, f64)>,
) -> scenecast::data::ngsim::Track {
    let centre = |l: u32| (l as f64 - 0.5) * FIXTURE_LANE;
    let rows = frames
        .map(|f| {
            let t = f as f64 * 0.1;
            let x = match change {
                Some((to, t_cross)) => {
                    let u = ((t - (t_cross - 2.0)) / 4.0).clamp(0.0, 1.0);
                    centre(lane)
                        + (centre(to) - centre(lane))
                            * 0.5
                            * (1.0 - (std::f64::consts::PI * u).cos())
                }
                None => centre(lane),
            };
            scenecast::data::ngsim::Record {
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
    scenecast::data::ngsim::Track { vehicle: id, rows }
}

/// `n` vehicles over three lanes, `gap` metres apart per lane, speed `speed(i)`; every fourth
/// vehicle changes one lane right (crossing at 6 s) and the next one lane left (at 7 s), where
/// the road allows.
pub fn fleet(
    n: u64,
    gap: f64,
    speed: impl Fn(u64) -> f64,
    frames: std::ops::Range<i64>,
) -> Vec<scenecast::data::ngsim::Track> {
    (0..n)
        .map(|i| {
            let lane = 1 + (i % 3) as u32;
            let change = match i % 4 {
                0 if lane < 3 => Some((lane + 1, 6.0)),
                1 if lane > 1 => Some((lane - 1, 7.0)),
                _ => None,
            };
            fixture_track(
                i,
                lane,
                10.0 + gap * (i / 3) as f64,
                speed(i),
                frames.clone(),
                change,
            )
        })
        .collect()
}

/// Writes `<name>.csv` (NGSIM CSV) and `<name>.road.json` (three lanes) into `dir`.
pub fn write_fixture(
    dir: &std::path::Path,
    name: &str,
    tracks: &[scenecast::data::ngsim::Track],
) -> PathBuf {
    let csv = dir.join(format!("{name}.csv"));
    std::fs::write(&csv, scenecast::data::ngsim::write_csv(tracks)).expect("write csv");
    let markings: Vec<f64> = (0..=3)
        .map(|k| k as f64 * FIXTURE_LANE / scenecast::data::ngsim::FT)
        .collect();
    std::fs::write(
        dir.join(format!("{name}.road.json")),
        json!({"lane_markings_ft": markings}).to_string(),
    )
    .expect("write road");
    csv
}
