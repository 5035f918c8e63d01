//! Shared helpers of the integration tests: untrained models made once per test binary, a
//! real server on a loopback port, and scenes.
#![allow(dead_code)]

use scenecast::modelgen::{GenSpec, write_models};
use scenecast::server::{ServeArgs, run};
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
        let mut args = ServeArgs::defaults();
        args.models = models_dir();
        args.workers = 2;
        tweak(&mut args);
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
        let v = serde_json::from_slice(&bytes).unwrap_or_else(|e| {
            panic!("non-JSON body ({e}): {:?}", String::from_utf8_lossy(&bytes))
        });
        (status, headers, v)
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

/// Removes the fields that legitimately differ between two runs of the same request.
pub fn strip_timing(mut v: Value) -> Value {
    if let Some(o) = v.as_object_mut() {
        o.remove("compute_ms");
    }
    v
}
