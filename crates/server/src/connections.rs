//! The accept loop under the router: a cap on open connections, hyper's header-read timeout
//! (which also closes keep-alive connections left idle), and a bounded drain at shutdown in
//! which no accepted connection is reset (docs/reliability.md).

use super::metric;
use axum::Router;
use hyper_util::rt::{TokioIo, TokioTimer};
use hyper_util::service::TowerToHyperService;
use std::future::Future;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{Semaphore, watch};
use tokio::task::JoinSet;

/// Connection-level bounds.
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    /// Most open connections; more wait in the kernel's accept queue.
    pub max_connections: usize,
    /// Time to receive a request's headers, and the longest idle wait between requests.
    pub header_timeout: Duration,
    /// How long in-flight work may take after shutdown begins.
    pub grace: Duration,
}

/// After shutdown begins, an idle connection stays open this long (bounded by the grace
/// period) so that a request already on its way is answered rather than reset.
const LINGER: Duration = Duration::from_millis(500);

/// Serves `app` on `listener` until `shutdown` resolves, then drains: stops accepting (after
/// taking the connections already queued in the kernel), answers every request in flight with
/// `Connection: close`, closes idle connections after a short linger, and returns once all
/// connections are closed or the grace period is over.
pub async fn serve(
    listener: TcpListener,
    app: Router,
    limits: Limits,
    draining: Arc<AtomicBool>,
    shutdown: impl Future<Output = ()> + Send + 'static,
) {
    let slots = Arc::new(Semaphore::new(limits.max_connections));
    let (close_tx, close_rx) = watch::channel(false);
    let mut conns = JoinSet::new();
    tokio::pin!(shutdown);
    loop {
        while conns.try_join_next().is_some() {}
        let slot = tokio::select! {
            biased;
            _ = &mut shutdown => break,
            s = slots.clone().acquire_owned() => s,
        };
        let Ok(slot) = slot else { break };
        let accepted = tokio::select! {
            biased;
            _ = &mut shutdown => break,
            a = listener.accept() => a,
        };
        match accepted {
            Ok((stream, _)) => {
                conns.spawn(connection(
                    stream,
                    app.clone(),
                    limits,
                    close_rx.clone(),
                    Some(slot),
                ));
            }
            Err(e) => {
                // Out of file descriptors or a connection reset while queued: wait, go on.
                metrics::counter!(metric::CONNECTION_ERRORS, "kind" => "accept").increment(1);
                tracing::warn!(error = %e, "accept failed");
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
        }
    }
    tracing::info!("shutdown: draining connections");
    draining.store(true, Ordering::Relaxed);
    // Connections the kernel accepted before the signal are served, not reset.
    while let Ok(Ok((stream, _))) = tokio::time::timeout(Duration::ZERO, listener.accept()).await {
        let slot = slots.clone().try_acquire_owned().ok();
        conns.spawn(connection(
            stream,
            app.clone(),
            limits,
            close_rx.clone(),
            slot,
        ));
    }
    drop(listener);
    let _ = close_tx.send(true);
    let drained = tokio::time::timeout(limits.grace, async {
        while conns.join_next().await.is_some() {}
    })
    .await;
    if drained.is_err() {
        tracing::warn!(
            open = conns.len(),
            grace_ms = limits.grace.as_millis() as u64,
            "grace period over; closing the remaining connections"
        );
        conns.abort_all();
        while conns.join_next().await.is_some() {}
    }
}

/// One HTTP/1.1 connection, closed gracefully once `close` turns true.
async fn connection(
    stream: TcpStream,
    app: Router,
    limits: Limits,
    mut close: watch::Receiver<bool>,
    slot: Option<tokio::sync::OwnedSemaphorePermit>,
) {
    let _slot = slot;
    metrics::gauge!(metric::CONNECTIONS).increment(1.0);
    let _ = stream.set_nodelay(true);
    let mut builder = hyper::server::conn::http1::Builder::new();
    builder
        .timer(TokioTimer::new())
        .header_read_timeout(limits.header_timeout)
        .keep_alive(true);
    // Requests this connection has begun: a header timeout after one is a keep-alive left
    // idle (hyper closes those at the same timeout), not a client failing to send its head.
    let begun = Arc::new(AtomicU64::new(0));
    let counted = begun.clone();
    let app =
        tower::ServiceExt::map_request(app, move |r: hyper::Request<hyper::body::Incoming>| {
            counted.fetch_add(1, Ordering::Relaxed);
            r
        });
    let conn = builder.serve_connection(TokioIo::new(stream), TowerToHyperService::new(app));
    tokio::pin!(conn);
    let result = tokio::select! {
        r = conn.as_mut() => r,
        _ = async { drop(close.wait_for(|c| *c).await) } => {
            // A request on its way gets LINGER to arrive; it is answered with
            // `Connection: close`. Then hyper closes the connection once it is idle.
            let linger = LINGER.min(limits.grace / 2);
            match tokio::time::timeout(linger, conn.as_mut()).await {
                Ok(r) => r,
                Err(_) => {
                    conn.as_mut().graceful_shutdown();
                    conn.await
                }
            }
        }
    };
    if let Err(e) = result {
        let kind = if e.is_timeout() && begun.load(Ordering::Relaxed) > 0 {
            None
        } else if e.is_timeout() {
            Some("header_timeout")
        } else if e.is_parse_too_large() {
            Some("headers_too_large")
        } else if e.is_parse() || e.is_parse_status() {
            Some("bad_request")
        } else if e.is_incomplete_message() {
            Some("incomplete")
        } else {
            Some("io")
        };
        match kind {
            Some(kind) => {
                metrics::counter!(metric::CONNECTION_ERRORS, "kind" => kind).increment(1);
                tracing::debug!(error = %e, kind, "connection ended with an error");
            }
            None => metrics::counter!(metric::IDLE_CLOSES).increment(1),
        }
    }
    metrics::gauge!(metric::CONNECTIONS).decrement(1.0);
}
