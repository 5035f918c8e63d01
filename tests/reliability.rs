//! The service against careless and hostile clients (issue 16): each test reproduces one way a
//! client could lock planners out, burn the CPU or get a confident answer to nonsense, on a
//! real server on loopback, and shows it handled. Longer runs: scripts/reliability.

mod common;

use common::{TestServer, big_scene, read_until_close, scene};
use serde_json::{Value, json};
use std::time::{Duration, Instant};
use tokio::io::AsyncWriteExt;
use tokio::net::TcpStream;

fn request(targets: Value, samples: usize, seed: u64) -> Value {
    json!({"scene": scene(), "targets": targets, "samples": samples, "horizon": 4.0, "seed": seed})
}

fn addr(s: &TestServer) -> String {
    s.base.trim_start_matches("http://").to_string()
}

/// A raw connection to the server that has sent `bytes`.
async fn raw(s: &TestServer, bytes: &[u8]) -> TcpStream {
    let mut c = TcpStream::connect(addr(s)).await.unwrap();
    c.write_all(bytes).await.unwrap();
    c
}

fn counter(metrics: &str, name_and_labels: &str) -> f64 {
    metrics
        .lines()
        .find(|l| l.starts_with(name_and_labels))
        .and_then(|l| l.rsplit(' ').next())
        .and_then(|v| v.parse().ok())
        .unwrap_or(0.0)
}

/// Item 1: slow bodies used to hold the concurrency permits; now the body is read first (and
/// timed out with 408), so planners are served meanwhile.
#[tokio::test]
async fn slow_bodies_hold_no_computation_slot() {
    let s = TestServer::start_with(
        |a| {
            a.max_concurrent = 2;
            a.body_timeout_ms = 1500;
        },
        true,
    )
    .await;
    let mut slow = Vec::new();
    for _ in 0..8 {
        let c = raw(&s, b"POST /predict HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: 7000\r\n\r\n{").await;
        slow.push(c);
    }
    tokio::time::sleep(Duration::from_millis(200)).await;
    for seed in 0..3 {
        let (status, v) = s.post(&request(json!([1]), 16, seed)).await;
        assert_eq!(status, 200, "a planner was locked out by slow bodies: {v}");
    }
    // The slow clients get 408 once the body timeout passes.
    let (text, _) = read_until_close(&mut slow[0], Duration::from_secs(10)).await;
    assert!(text.starts_with("HTTP/1.1 408"), "{text}");
    assert!(text.contains("body_timeout"), "{text}");
    s.stop().await.unwrap();
}

/// The costly request of issue 16, item 2.
fn costly(samples: usize) -> Value {
    let mut r = request(json!([1]), samples, 1);
    r["horizon"] = json!(8);
    r["output"] = json!({"samples_per_area": 0});
    r["sampler"] = json!({"max_step_redraws": 100, "max_sample_redraws": 20, "max_ttlc_redraws": 100,
        "final_density_epsilon": 1e308,
        "limits": {"max_accel": 1e-9, "max_decel": 1e-9, "max_lateral_speed": 1e-9}});
    r
}

/// Item 2: the costly request is refused at admission; one under the bound that runs into its
/// deadline stops there, frees its slot at once, and SIGTERM during it exits promptly.
#[tokio::test]
async fn costly_requests_are_refused_or_stopped_at_the_deadline() {
    let s = TestServer::start_with(
        |a| {
            a.max_concurrent = 1;
            a.workers = 2;
            a.deadline_ms = 600;
        },
        true,
    )
    .await;
    for n in [1024, 256] {
        let (status, v) = s.post(&costly(n)).await;
        assert_eq!(status, 422, "{v}");
        assert_eq!(v["error"]["kind"], "limit_exceeded");
        assert_eq!(v["error"]["field"], "samples");
        assert!(v["error"]["message"].as_str().unwrap().contains("redraw"));
    }
    // Under the bound (16 samples) but hopeless: every action infeasible, every sample redrawn.
    let t0 = Instant::now();
    let (status, v) = s.post(&costly(16)).await;
    let took = t0.elapsed();
    assert_eq!(status, 503, "{v}");
    assert_eq!(v["error"]["kind"], "deadline_exceeded");
    // The deadline is 600 ms; the workers stop within a step (debug build, shared host: a
    // generous margin here; scripts/reliability measures it on the release build).
    assert!(took < Duration::from_millis(1600), "took {took:?}");
    // The single slot is free again at once: the computation really stopped.
    let (status, v) = s.post(&request(json!([1]), 8, 2)).await;
    assert_eq!(
        status, 200,
        "the cancelled request still held its slot: {v}"
    );
    let m = s.get("/metrics").await.1;
    assert!(
        counter(
            &m,
            "scenecast_unavailable_total{cause=\"deadline_exceeded\"}"
        ) >= 1.0
    );
    s.stop().await.unwrap();

    // SIGTERM while a hopeless request runs (deadline far away): the server is gone within
    // the grace period.
    let s = TestServer::start_with(
        |a| {
            a.deadline_ms = 60_000;
            a.grace_ms = 800;
        },
        true,
    )
    .await;
    let running = s.post_in_background(serde_json::to_vec(&costly(16)).unwrap());
    tokio::time::sleep(Duration::from_millis(300)).await;
    let t0 = Instant::now();
    s.stop().await.unwrap();
    let took = t0.elapsed();
    assert!(took < Duration::from_millis(2500), "shutdown took {took:?}");
    let _ = running.await;
}

/// A client that goes away stops its computation: the slot is free again within a few steps.
#[tokio::test]
async fn a_client_that_disconnects_cancels_its_work() {
    let s = TestServer::start_with(
        |a| {
            a.max_concurrent = 1;
            a.deadline_ms = 60_000;
        },
        true,
    )
    .await;
    let body = serde_json::to_vec(&costly(64)).unwrap();
    let mut c = TcpStream::connect(addr(&s)).await.unwrap();
    let head = format!(
        "POST /predict HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n",
        body.len()
    );
    c.write_all(head.as_bytes()).await.unwrap();
    c.write_all(&body).await.unwrap();
    tokio::time::sleep(Duration::from_millis(400)).await;
    // Still computing: the only slot is taken.
    let (status, _) = s.post(&request(json!([1]), 8, 1)).await;
    assert_eq!(status, 503);
    drop(c);
    let t0 = Instant::now();
    loop {
        let (status, _) = s.post(&request(json!([1]), 8, 1)).await;
        if status == 200 {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "the abandoned request kept its slot"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    s.stop().await.unwrap();
}

/// Item 3: connections that never finish their headers are closed after the header timeout,
/// and the connection cap holds however many arrive (the rest wait in the accept queue);
/// normal clients get through once the stalled heads time out.
#[tokio::test]
async fn half_open_connections_time_out_and_are_capped() {
    let s = TestServer::start_with(
        |a| {
            a.header_timeout_ms = 1500;
            a.max_connections = 8;
        },
        true,
    )
    .await;
    let mut idle = Vec::new();
    for _ in 0..8 {
        let c = raw(&s, b"POST /predict HTTP/1.1\r\nHost: x\r\n").await;
        idle.push(c);
    }
    tokio::time::sleep(Duration::from_millis(200)).await;
    // The cap: a ninth connection is not served while the eight stalled ones are open.
    let quick = reqwest::Client::builder()
        .timeout(Duration::from_millis(500))
        .build()
        .unwrap();
    let r = quick.get(format!("{}/healthz", s.base)).send().await;
    assert!(r.is_err(), "a connection past the cap was served");
    // Once the stalled heads time out, planners are served again.
    let t0 = Instant::now();
    let (status, _) = s.post(&request(json!([1]), 8, 1)).await;
    assert_eq!(status, 200);
    assert!(t0.elapsed() < Duration::from_secs(10));
    let (_, closed) = read_until_close(&mut idle[0], Duration::from_secs(5)).await;
    assert!(closed, "a connection without headers stayed open");
    let m = s.get("/metrics").await.1;
    assert!(
        counter(
            &m,
            "scenecast_connection_errors_total{kind=\"header_timeout\"}"
        ) >= 1.0
    );
    s.stop().await.unwrap();
}

/// Item 4: a response too large to send is refused before any work, naming what to reduce.
#[tokio::test]
async fn responses_are_bounded() {
    let s = TestServer::start_with(|a| a.max_response_bytes = 1 << 20, true).await;
    let big = request(json!([1]), 512, 1);
    let (status, v) = s.post(&big).await;
    assert_eq!(status, 422, "{v}");
    assert_eq!(v["error"]["field"], "output");
    assert!(
        v["error"]["message"]
            .as_str()
            .unwrap()
            .contains("samples_per_area")
    );
    let mut small = big.clone();
    small["output"] = json!({"samples_per_area": 4});
    assert_eq!(s.post(&small).await.0, 200);
    s.stop().await.unwrap();
}

/// The admission estimate of the response size is an upper bound, and not a wild one.
#[tokio::test]
async fn response_size_estimate_bounds_the_real_size() {
    let s = TestServer::start().await;
    let limits = scenecast::api::RequestLimits::default();
    for output in [
        json!({}),
        json!({"decimals": 2}),
        json!({"samples_per_area": 3, "include_reference": false}),
        json!({"fields": ["x"], "summaries": false}),
        json!({"samples_per_area": 0}),
    ] {
        let mut r = json!({"scene": big_scene(10), "samples": 64, "horizon": 3.0, "seed": 4});
        r["output"] = output.clone();
        let estimate = scenecast::api::PredictRequest::from_json(&serde_json::to_vec(&r).unwrap())
            .unwrap()
            .validate(&limits)
            .unwrap()
            .estimated_response_bytes();
        let (status, _, _) = s.post_raw(serde_json::to_vec(&r).unwrap()).await;
        assert_eq!(status, 200);
        let actual = s
            .client
            .post(format!("{}/predict", s.base))
            .header("content-type", "application/json")
            .body(serde_json::to_vec(&r).unwrap())
            .send()
            .await
            .unwrap()
            .bytes()
            .await
            .unwrap()
            .len() as u64;
        assert!(
            estimate >= actual && estimate < 4 * actual + 20_000,
            "{output}: estimate {estimate} B, actual {actual} B"
        );
    }
    s.stop().await.unwrap();
}

/// Item 5: shutdown is bounded even with an unfinished request head, and connections accepted
/// before the signal are answered (with `Connection: close`), not reset.
#[tokio::test]
async fn shutdown_is_bounded_and_resets_no_accepted_connection() {
    let s = TestServer::start_with(|a| a.grace_ms = 1500, true).await;
    let _head = raw(&s, b"POST /predict HTTP/1.1\r\nHost: x\r\n").await;
    let mut accepted = Vec::new();
    for _ in 0..6 {
        accepted.push(TcpStream::connect(addr(&s)).await.unwrap());
    }
    tokio::time::sleep(Duration::from_millis(100)).await;
    let body = serde_json::to_vec(&request(json!([1]), 8, 3)).unwrap();
    let post = format!(
        "POST /predict HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n",
        body.len()
    );
    let t0 = Instant::now();
    let stopping = tokio::spawn(s.stop());
    // Requests sent on the accepted connections just after the signal are still answered.
    tokio::time::sleep(Duration::from_millis(20)).await;
    for c in &mut accepted {
        c.write_all(post.as_bytes()).await.unwrap();
        c.write_all(&body).await.unwrap();
    }
    for c in &mut accepted {
        let (text, closed) = read_until_close(c, Duration::from_secs(10)).await;
        assert!(text.starts_with("HTTP/1.1 200"), "{text:.200}");
        assert!(text.to_ascii_lowercase().contains("connection: close"));
        assert!(closed);
    }
    stopping.await.unwrap().unwrap();
    assert!(t0.elapsed() < Duration::from_secs(4), "{:?}", t0.elapsed());
}

/// Item 6: a body that cannot be read is a 400, not a 413.
#[tokio::test]
async fn body_errors_are_400_and_only_size_is_413() {
    let s = TestServer::start_with(|a| a.max_body_bytes = 4096, true).await;
    // A malformed chunk.
    let mut c = raw(&s, b"POST /predict HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nTransfer-Encoding: chunked\r\n\r\nzz\r\n{}\r\n0\r\n\r\n").await;
    let (text, _) = read_until_close(&mut c, Duration::from_secs(5)).await;
    assert!(text.starts_with("HTTP/1.1 400"), "{text}");
    // A body shorter than its Content-Length, the sender done writing.
    let mut c = TcpStream::connect(addr(&s)).await.unwrap();
    c.write_all(b"POST /predict HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: 100\r\n\r\n{\"scene\"")
        .await
        .unwrap();
    c.shutdown().await.unwrap();
    let (text, _) = read_until_close(&mut c, Duration::from_secs(5)).await;
    assert!(
        text.is_empty() || text.starts_with("HTTP/1.1 400"),
        "{text}"
    );
    // Too large, declared or streamed: 413.
    let big = vec![b' '; 10_000];
    let (status, _, v) = s.post_raw(big).await;
    assert_eq!(status, 413, "{v}");
    s.stop().await.unwrap();
}

/// Item 7: error messages do not echo input without bound.
#[tokio::test]
async fn error_messages_are_bounded() {
    let s = TestServer::start().await;
    let key = "k".repeat(500_000);
    let body = format!("{{\"{key}\": 1}}");
    let (status, _, v) = s.post_raw(body).await;
    assert!((400..500).contains(&status));
    let text = v.to_string();
    assert!(text.len() < 2048, "{} bytes of error", text.len());
    s.stop().await.unwrap();
}

/// Item 8: scenes that contradict themselves are 422 naming the field; tracker noise on a
/// stopped vehicle is not.
#[tokio::test]
async fn self_contradicting_scenes_are_refused() {
    let s = TestServer::start().await;
    type Edit = Box<dyn Fn(&mut Value)>;
    let cases: Vec<(Edit, &str)> = vec![
        (
            Box::new(|r| r["scene"]["vehicles"][0]["lane"] = json!(4)),
            "scene.vehicles[0].lane",
        ),
        (
            Box::new(|r| {
                r["scene"]["vehicles"][1]["x"] = json!(5.5);
                r["scene"]["vehicles"][1]["y"] = json!(100.5);
            }),
            "scene.vehicles[1]",
        ),
        (
            Box::new(|r| r["scene"]["road"]["lane_markings"] = json!([0.0, 3.6, 7.2, 10.8, 1e9])),
            "scene.road.lane_markings[4]",
        ),
        (
            Box::new(|r| r["scene"]["road"]["lane_markings"] = json!([0.0, 1.5, 7.2, 10.8, 14.4])),
            "scene.road.lane_markings[1]",
        ),
        (
            Box::new(|r| r["scene"]["vehicles"][3]["speed"] = json!(-1.0)),
            "scene.vehicles[3].speed",
        ),
    ];
    for (edit, field) in cases {
        let mut r = request(json!([1]), 8, 1);
        edit(&mut r);
        let (status, v) = s.post(&r).await;
        assert_eq!(status, 422, "{field}: {v}");
        assert_eq!(v["error"]["field"], field, "{v}");
    }
    // A lane given beside a straddling x is fine; so is a stopped vehicle's -0.004 m/s.
    let mut r = request(json!([1]), 8, 1);
    r["scene"]["vehicles"][0]["lane"] = json!(3);
    r["scene"]["vehicles"][0]["x"] = json!(7.0);
    r["scene"]["vehicles"][3]["speed"] = json!(-0.004);
    let (status, v) = s.post(&r).await;
    assert_eq!(status, 200, "{v}");
    assert_eq!(v["predictions"][0]["lane"], 3);
    s.stop().await.unwrap();
}

/// Item 9: server-chosen seeds fit in a double.
#[tokio::test]
async fn server_seeds_survive_a_double() {
    let s = TestServer::start().await;
    for _ in 0..16 {
        let mut r = request(json!([1]), 4, 0);
        r.as_object_mut().unwrap().remove("seed");
        let (status, v) = s.post(&r).await;
        assert_eq!(status, 200);
        let seed = v["seed"].as_u64().unwrap();
        assert!(seed < 1 << 53, "seed {seed}");
        assert_eq!(seed as f64 as u64, seed);
    }
    s.stop().await.unwrap();
}

/// Item 10: every status is counted, 503s by cause, protocol errors by kind.
#[tokio::test]
async fn every_status_and_every_refusal_cause_is_counted() {
    let s = TestServer::start_with(|a| a.api_token = Some("secret".into()), true).await;
    assert_eq!(s.get("/nope").await.0, 404);
    let r = s
        .client
        .put(format!("{}/predict", s.base))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 405);
    // A header block over hyper's limit: 431 from the protocol layer.
    let mut c = TcpStream::connect(addr(&s)).await.unwrap();
    let huge = format!(
        "GET /healthz HTTP/1.1\r\nHost: x\r\nX-Big: {}\r\n\r\n",
        "a".repeat(1 << 20)
    );
    let _ = c.write_all(huge.as_bytes()).await;
    let (text, _) = read_until_close(&mut c, Duration::from_secs(5)).await;
    assert!(text.starts_with("HTTP/1.1 431"), "{text:.100}");
    let m = s.get("/metrics").await.1;
    assert!(
        counter(&m, "scenecast_http_responses_total{status=\"404\"}") >= 1.0,
        "{m}"
    );
    assert!(counter(&m, "scenecast_http_responses_total{status=\"405\"}") >= 1.0);
    assert!(
        counter(
            &m,
            "scenecast_connection_errors_total{kind=\"headers_too_large\"}"
        ) >= 1.0
    );
    s.stop().await.unwrap();

    let s = TestServer::start_with(|a| a.max_concurrent = 1, true).await;
    let first = s.post_in_background(common::long_request(16, 512));
    tokio::time::sleep(Duration::from_millis(300)).await;
    let (status, _) = s.post(&request(json!([1]), 8, 1)).await;
    assert_eq!(status, 503);
    assert_eq!(first.await.unwrap().unwrap(), 200);
    let m = s.get("/metrics").await.1;
    assert!(
        counter(&m, "scenecast_unavailable_total{cause=\"overloaded\"}") >= 1.0,
        "{m}"
    );
    s.stop().await.unwrap();
}

/// Item 11: JSON only, an optional bearer token, and no filesystem path in any response.
#[tokio::test]
async fn content_type_token_and_no_paths() {
    let s = TestServer::start_with(|a| a.api_token = Some("secret".into()), true).await;
    let body = serde_json::to_vec(&request(json!([1]), 8, 1)).unwrap();
    let post = |ct: &'static str, token: Option<&'static str>| {
        let mut r = s
            .client
            .post(format!("{}/predict", s.base))
            .header("content-type", ct)
            .body(body.clone());
        if let Some(t) = token {
            r = r.bearer_auth(t);
        }
        r.send()
    };
    assert_eq!(post("application/json", None).await.unwrap().status(), 401);
    assert_eq!(
        post("application/json", Some("wrong"))
            .await
            .unwrap()
            .status(),
        401
    );
    let r = post("text/plain", Some("secret")).await.unwrap();
    assert_eq!(r.status(), 415);
    assert_eq!(
        r.json::<Value>().await.unwrap()["error"]["kind"],
        "unsupported_media_type"
    );
    assert_eq!(
        post("application/json; charset=utf-8", Some("secret"))
            .await
            .unwrap()
            .status(),
        200
    );
    let model = s
        .client
        .get(format!("{}/model", s.base))
        .bearer_auth("secret")
        .send()
        .await
        .unwrap();
    assert_eq!(model.status(), 200);
    let dir = common::models_dir().display().to_string();
    let text = model.text().await.unwrap();
    assert!(!text.contains(&dir), "/model shows the model directory");
    assert_eq!(s.get("/model").await.0, 401);
    // The token never shows in the arguments' Debug form (what a log line would print).
    let mut args = scenecast::server::ServeArgs::defaults();
    args.api_token = Some("secret".into());
    assert!(!format!("{args:?}").contains("secret"));
    // Health, readiness and metrics stay open for probes and scrapers.
    assert_eq!(s.get("/readyz").await.0, 200);
    s.stop().await.unwrap();

    let missing = tempfile::tempdir().unwrap();
    let s = TestServer::start_with(|a| a.models = missing.path().join("nothing"), false).await;
    let mut failed = String::new();
    for _ in 0..100 {
        let (status, text) = s.get("/readyz").await;
        if text.contains("failed") {
            failed = text;
            break;
        }
        assert_eq!(status, 503);
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert!(failed.contains("failed"), "load never failed");
    assert!(
        !failed.contains(&missing.path().display().to_string()),
        "/readyz shows a path: {failed}"
    );
    s.stop().await.unwrap();
}

/// The compute budget: a request whose rows do not fit beside the admitted ones is refused at
/// once with `over_budget`, not queued behind them.
#[tokio::test]
async fn the_compute_budget_refuses_what_does_not_fit() {
    let s = TestServer::start_with(
        |a| {
            a.compute_budget_rows = 200_000;
            a.workers = 1;
        },
        true,
    )
    .await;
    // 16 targets x 256 samples x 40 steps = 164 k rows: most of the budget, for a while.
    let first = s.post_in_background(common::long_request(16, 256));
    tokio::time::sleep(Duration::from_millis(300)).await;
    // 4 targets x 256 x 40 = 41 k rows do not fit now.
    let more = json!({"scene": big_scene(16), "targets": [100, 101, 102, 103], "samples": 256, "seed": 6, "output": {"samples_per_area": 0}});
    let (status, v) = s.post(&more).await;
    assert_eq!(status, 503, "{v}");
    assert_eq!(v["error"]["kind"], "over_budget");
    // A small one does.
    let (status, v) = s.post(&request(json!([1]), 8, 1)).await;
    assert_eq!(status, 200, "{v}");
    assert_eq!(first.await.unwrap().unwrap(), 200);
    // Once the big one is done, the refused one fits.
    assert_eq!(s.post(&more).await.0, 200);
    s.stop().await.unwrap();
}

/// Item 10: a flood of 503s is not a flood of ERROR lines (the real binary, its stderr read).
#[tokio::test]
async fn refusals_are_logged_sparingly_and_never_as_errors() {
    let port = {
        let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        l.local_addr().unwrap().port()
    };
    /// Kills the server if the test fails before its SIGTERM.
    struct Reaper(Option<std::process::Child>);
    impl Drop for Reaper {
        fn drop(&mut self) {
            if let Some(c) = self.0.as_mut() {
                let _ = c.kill();
                let _ = c.wait();
            }
        }
    }
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_scenecast"))
        .args(["serve", "--host", "127.0.0.1", "--port", &port.to_string()])
        .arg("--models")
        .arg(common::models_dir())
        .args([
            "--max-concurrent",
            "1",
            "--workers",
            "1",
            "--deadline-ms",
            "60000",
        ])
        .env("RUST_LOG", "info")
        .stderr(std::process::Stdio::piped())
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let pid = child.id();
    let mut reaper = Reaper(Some(child));
    let base = format!("http://127.0.0.1:{port}");
    let client = reqwest::Client::new();
    let mut ready = false;
    for _ in 0..600 {
        if client
            .get(format!("{base}/readyz"))
            .send()
            .await
            .is_ok_and(|r| r.status() == 200)
        {
            ready = true;
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert!(ready, "the server never became ready");
    let slow = common::long_request(32, 256);
    let c = client.clone();
    let url = format!("{base}/predict");
    let holder = tokio::spawn(async move {
        c.post(url)
            .header("content-type", "application/json")
            .body(slow)
            .send()
            .await
            .map(|r| r.status().as_u16())
    });
    tokio::time::sleep(Duration::from_millis(300)).await;
    let body = serde_json::to_vec(&request(json!([1]), 8, 1)).unwrap();
    let mut refused = 0;
    for _ in 0..200 {
        let r = client
            .post(format!("{base}/predict"))
            .header("content-type", "application/json")
            .body(body.clone())
            .send()
            .await
            .unwrap();
        refused += (r.status() == 503) as usize;
    }
    assert!(
        refused > 100,
        "only {refused} refusals: the holder finished too soon"
    );
    assert_eq!(holder.await.unwrap().unwrap(), 200);
    // SIGTERM, as an orchestrator sends it; then read what was logged.
    let _ = std::process::Command::new("kill")
        .args(["-TERM", &pid.to_string()])
        .status();
    let out = reaper.0.take().unwrap().wait_with_output().unwrap();
    let log = String::from_utf8_lossy(&out.stderr);
    let errors = log.lines().filter(|l| l.contains("ERROR")).count();
    let warns = log
        .lines()
        .filter(|l| l.contains("WARN") && l.contains("request refused"))
        .count();
    assert_eq!(errors, 0, "{log}");
    assert!(
        (1..=30).contains(&warns),
        "{warns} WARN lines for {refused} refusals:\n{log}"
    );
}
