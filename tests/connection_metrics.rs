//! What `/metrics` says about connections and clients that go away, on a real server on
//! loopback. A test binary of its own: the recorder is process-wide, and the other binaries'
//! stalled connections would move the counters these read.

mod common;

use common::{TestServer, read_until_close, scene};
use serde_json::json;
use std::time::{Duration, Instant};
use tokio::io::AsyncWriteExt;
use tokio::net::TcpStream;

fn counter(metrics: &str, name_and_labels: &str) -> f64 {
    metrics
        .lines()
        .find(|l| l.starts_with(name_and_labels))
        .and_then(|l| l.rsplit(' ').next())
        .and_then(|v| v.parse().ok())
        .unwrap_or(0.0)
}

/// A raw HTTP/1.1 request on `c`.
async fn send(c: &mut TcpStream, method: &str, path: &str, body: &[u8]) {
    let head = format!(
        "{method} {path} HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n",
        body.len()
    );
    c.write_all(head.as_bytes()).await.unwrap();
    c.write_all(body).await.unwrap();
}

/// A computation whose client went away is counted (`scenecast_cancelled_total{cause=
/// "client_gone"}`); a keep-alive connection left idle until the header timeout closes as
/// `scenecast_idle_connections_closed_total`, not as a `header_timeout` error, which stays for a
/// client that never finishes its head.
#[tokio::test]
async fn clients_gone_and_idle_keep_alives_are_counted_apart() {
    let s = TestServer::start_with(
        |a| {
            a.header_timeout_ms = 600;
            a.deadline_ms = 60_000;
        },
        true,
    )
    .await;
    let addr = s.base.trim_start_matches("http://").to_string();
    let before = s.get("/metrics").await.1;

    // A request that computes for seconds (1,024 samples, 8 s, every redraw bound up), then its
    // client leaves.
    let costly = json!({"scene": scene(), "targets": [1], "samples": 1024, "horizon": 8.0, "seed": 1,
        "output": {"samples_per_area": 0},
        "sampler": {"max_step_redraws": 20, "max_sample_redraws": 5,
                    "limits": {"max_accel": 1e-9, "max_decel": 1e-9, "max_lateral_speed": 1e-9}}});
    let mut c = TcpStream::connect(&addr).await.unwrap();
    send(
        &mut c,
        "POST",
        "/predict",
        &serde_json::to_vec(&costly).unwrap(),
    )
    .await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    drop(c);
    let gone = "scenecast_cancelled_total{cause=\"client_gone\"}";
    let t0 = Instant::now();
    loop {
        let m = s.get("/metrics").await.1;
        if counter(&m, gone) >= counter(&before, gone) + 1.0 {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "no client_gone counted:\n{m}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }

    // One request on a keep-alive connection, answered, then nothing until the timeout closes it.
    let mut c = TcpStream::connect(&addr).await.unwrap();
    send(&mut c, "GET", "/healthz", b"").await;
    let (text, closed) = read_until_close(&mut c, Duration::from_secs(5)).await;
    assert!(text.starts_with("HTTP/1.1 200") && closed, "{text}");
    // And a client that never finishes its head: that one is an error.
    let mut stalled = TcpStream::connect(&addr).await.unwrap();
    stalled
        .write_all(b"GET /healthz HTTP/1.1\r\nHost")
        .await
        .unwrap();
    let (_, closed) = read_until_close(&mut stalled, Duration::from_secs(5)).await;
    assert!(closed);
    tokio::time::sleep(Duration::from_millis(100)).await;
    let after = s.get("/metrics").await.1;
    let idle = "scenecast_idle_connections_closed_total";
    let timeouts = "scenecast_connection_errors_total{kind=\"header_timeout\"}";
    // (The test client's own pooled connections go idle too, and count there.)
    assert!(
        counter(&after, idle) >= counter(&before, idle) + 1.0,
        "{after}"
    );
    assert_eq!(
        counter(&after, timeouts),
        counter(&before, timeouts) + 1.0,
        "{after}"
    );
    s.stop().await.unwrap();
}
