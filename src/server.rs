//! The HTTP service (axum): `POST /predict`, health, readiness, metrics and model metadata.
//!
//! Habits taken from text-embeddings-inference's router: clap arguments with environment
//! fallbacks, a [`run`] entry point tests call on a loopback listener, one mapping from
//! [`Error`] to status codes, bounded concurrency with a fast 503, a per-request deadline,
//! graceful shutdown, and Prometheus metrics through the `metrics` crate.

use crate::api::{PredictRequest, RequestLimits};
use crate::error::Error;
use crate::models::ModelSet;
use crate::predictor::Predictor;
use crate::scene::SceneLimits;
use axum::body::Body;
use axum::extract::State;
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use metrics_exporter_prometheus::{Matcher, PrometheusBuilder, PrometheusHandle};
use serde_json::json;
use std::future::Future;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};
use tokio::sync::Semaphore;

/// Command-line and environment configuration of `serve`.
#[derive(Debug, Clone, clap::Args)]
pub struct ServeArgs {
    /// Address to listen on.
    #[arg(long, env = "SCENECAST_HOST", default_value = "0.0.0.0")]
    pub host: String,
    /// Port to listen on.
    #[arg(long, env = "SCENECAST_PORT", default_value_t = 8080)]
    pub port: u16,
    /// Model directory (manifest.json plus ONNX files).
    #[arg(long, env = "SCENECAST_MODELS", default_value = "models")]
    pub models: PathBuf,
    /// Sampling worker threads; 0 means one per core.
    #[arg(long, env = "SCENECAST_WORKERS", default_value_t = 0)]
    pub workers: usize,
    /// Requests computed at once; more get 503 with Retry-After.
    #[arg(long, env = "SCENECAST_MAX_CONCURRENT", default_value_t = 8)]
    pub max_concurrent: usize,
    /// Deadline per request (ms); a request past it gets 503.
    #[arg(long, env = "SCENECAST_DEADLINE_MS", default_value_t = 2000)]
    pub deadline_ms: u64,
    /// Largest request body (bytes).
    #[arg(long, env = "SCENECAST_MAX_BODY_BYTES", default_value_t = 1 << 20)]
    pub max_body_bytes: usize,
    /// Most vehicles per scene.
    #[arg(long, env = "SCENECAST_MAX_VEHICLES", default_value_t = 256)]
    pub max_vehicles: usize,
    /// Most targets per request.
    #[arg(long, env = "SCENECAST_MAX_TARGETS", default_value_t = 32)]
    pub max_targets: usize,
    /// Most samples N_s per target.
    #[arg(long, env = "SCENECAST_MAX_SAMPLES", default_value_t = 1024)]
    pub max_samples: usize,
    /// Longest horizon (s).
    #[arg(long, env = "SCENECAST_MAX_HORIZON", default_value_t = 8.0)]
    pub max_horizon: f64,
}

impl ServeArgs {
    /// Defaults, as if no flag or variable were given.
    pub fn defaults() -> ServeArgs {
        use clap::Parser;
        #[derive(clap::Parser)]
        struct Wrap {
            #[command(flatten)]
            a: ServeArgs,
        }
        Wrap::parse_from(["scenecast"]).a
    }

    /// The request limits these arguments set.
    pub fn limits(&self) -> RequestLimits {
        RequestLimits {
            scene: SceneLimits {
                max_vehicles: self.max_vehicles,
                ..SceneLimits::default()
            },
            max_targets: self.max_targets,
            max_samples: self.max_samples,
            max_horizon: self.max_horizon,
        }
    }

    fn worker_count(&self) -> usize {
        if self.workers > 0 {
            self.workers
        } else {
            std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(1)
        }
    }
}

struct AppState {
    predictor: OnceLock<Arc<Predictor>>,
    load_error: OnceLock<String>,
    permits: Arc<Semaphore>,
    args: ServeArgs,
    limits: RequestLimits,
    metrics: PrometheusHandle,
}

/// Metric names, in one place.
mod metric {
    pub const REQUESTS: &str = "scenecast_requests_total";
    pub const LATENCY: &str = "scenecast_request_duration_seconds";
    pub const IN_FLIGHT: &str = "scenecast_requests_in_flight";
    pub const SAMPLES: &str = "scenecast_samples_total";
    pub const REDRAWS: &str = "scenecast_redraws_total";
    pub const DECODER_CALLS: &str = "scenecast_decoder_calls_total";
    pub const RESPONSE_BYTES: &str = "scenecast_response_bytes";
    pub const ENCODE: &str = "scenecast_response_encode_seconds";
    pub const MODEL_INFO: &str = "scenecast_model_info";
    pub const OOD_TARGETS: &str = "scenecast_out_of_distribution_targets_total";
    pub const OOD_INPUTS: &str = "scenecast_out_of_distribution_inputs_total";
}

/// The process-wide Prometheus recorder; installed once, shared by every server in the process.
fn metrics_handle() -> PrometheusHandle {
    static HANDLE: OnceLock<PrometheusHandle> = OnceLock::new();
    HANDLE
        .get_or_init(|| {
            let latency = [
                0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0,
            ];
            let bytes = [1e3, 1e4, 1e5, 3e5, 1e6, 3e6, 1e7];
            let builder = PrometheusBuilder::new()
                .set_buckets_for_metric(Matcher::Full(metric::LATENCY.into()), &latency)
                .and_then(|b| {
                    b.set_buckets_for_metric(Matcher::Full(metric::ENCODE.into()), &latency)
                })
                .and_then(|b| {
                    b.set_buckets_for_metric(Matcher::Full(metric::RESPONSE_BYTES.into()), &bytes)
                });
            let recorder = match builder {
                Ok(b) => b.build_recorder(),
                Err(_) => PrometheusBuilder::new().build_recorder(),
            };
            let handle = recorder.handle();
            // Another recorder may already be installed (an embedding application's); then our
            // handle renders nothing but the service still works.
            let _ = metrics::set_global_recorder(recorder);
            handle
        })
        .clone()
}

impl IntoResponse for Error {
    fn into_response(self) -> Response {
        let status = match &self {
            Error::MalformedJson { .. } => StatusCode::BAD_REQUEST,
            Error::InvalidField { .. } | Error::LimitExceeded { .. } => {
                StatusCode::UNPROCESSABLE_ENTITY
            }
            Error::PayloadTooLarge { .. } => StatusCode::PAYLOAD_TOO_LARGE,
            Error::Overloaded(_) | Error::DeadlineExceeded(_) | Error::NotReady => {
                StatusCode::SERVICE_UNAVAILABLE
            }
            Error::Model(_)
            | Error::Inference(_)
            | Error::Data { .. }
            | Error::Io { .. }
            | Error::Plot { .. } => StatusCode::INTERNAL_SERVER_ERROR,
        };
        if status.is_server_error() && status != StatusCode::SERVICE_UNAVAILABLE {
            tracing::error!(error = %self, "request failed");
        }
        let mut body = json!({ "error": { "kind": self.kind(), "message": self.to_string() } });
        if let Some(f) = self.field_name() {
            body["error"]["field"] = json!(f);
        }
        let mut resp = (status, Json(body)).into_response();
        if status == StatusCode::SERVICE_UNAVAILABLE {
            resp.headers_mut()
                .insert(header::RETRY_AFTER, HeaderValue::from_static("1"));
        }
        resp
    }
}

/// Builds the router on a state whose models may still be loading.
fn router(state: Arc<AppState>) -> Router {
    Router::new()
        .route("/predict", post(predict))
        .route("/healthz", get(|| async { Json(json!({"status": "ok"})) }))
        .route("/readyz", get(readyz))
        .route("/metrics", get(metrics_text))
        .route("/model", get(model_info))
        .route(
            "/openapi.yaml",
            get(|| async { ([(header::CONTENT_TYPE, "application/yaml")], OPENAPI) }),
        )
        .layer(tower_http::trace::TraceLayer::new_for_http())
        .with_state(state)
}

/// The API description, served as-is.
pub const OPENAPI: &str = include_str!("../openapi.yaml");

async fn readyz(State(s): State<Arc<AppState>>) -> Response {
    match (s.predictor.get(), s.load_error.get()) {
        (Some(p), _) => {
            Json(json!({"status": "ready", "model_version": p.models().manifest.model_version}))
                .into_response()
        }
        (None, Some(e)) => (
            StatusCode::SERVICE_UNAVAILABLE,
            Json(json!({"status": "failed", "error": e})),
        )
            .into_response(),
        (None, None) => (
            StatusCode::SERVICE_UNAVAILABLE,
            Json(json!({"status": "loading"})),
        )
            .into_response(),
    }
}

async fn metrics_text(State(s): State<Arc<AppState>>) -> Response {
    (
        [(header::CONTENT_TYPE, "text/plain; version=0.0.4")],
        s.metrics.render(),
    )
        .into_response()
}

async fn model_info(State(s): State<Arc<AppState>>) -> Result<Response, Error> {
    let p = s.predictor.get().ok_or(Error::NotReady)?;
    let m = &p.models().manifest;
    let l = &s.limits;
    Ok(Json(json!({
        "model_version": m.model_version,
        "trained": m.trained,
        "schema_version": m.schema_version,
        "feature_names": m.feature_names,
        "n_components": m.simp.n_components,
        "decoders": p.models().decoders.keys().map(|k| k.name()).collect::<Vec<_>>(),
        "manifest": m,
        "limits": {
            "max_body_bytes": s.args.max_body_bytes,
            "max_vehicles": l.scene.max_vehicles,
            "max_lanes": l.scene.max_lanes,
            "max_targets": l.max_targets,
            "max_samples": l.max_samples,
            "max_horizon": l.max_horizon,
            "max_concurrent": s.args.max_concurrent,
            "deadline_ms": s.args.deadline_ms,
        }
    }))
    .into_response())
}

async fn predict(State(s): State<Arc<AppState>>, body: Body) -> Response {
    let started = Instant::now();
    let result = predict_inner(&s, body).await;
    let resp = match result {
        Ok(r) => r,
        Err(e) => e.into_response(),
    };
    metrics::counter!(metric::REQUESTS, "status" => resp.status().as_u16().to_string())
        .increment(1);
    metrics::histogram!(metric::LATENCY).record(started.elapsed().as_secs_f64());
    resp
}

async fn predict_inner(s: &Arc<AppState>, body: Body) -> Result<Response, Error> {
    let predictor = s.predictor.get().cloned().ok_or(Error::NotReady)?;
    // Fast refusal before reading the body: no unbounded queue.
    let permit = s
        .permits
        .clone()
        .try_acquire_owned()
        .map_err(|_| Error::Overloaded(s.args.max_concurrent))?;
    let limit = s.args.max_body_bytes;
    let bytes = axum::body::to_bytes(body, limit)
        .await
        .map_err(|_| Error::PayloadTooLarge { limit })?;
    let req = PredictRequest::from_json(&bytes)?.validate(&s.limits)?;
    let deadline = Duration::from_millis(s.args.deadline_ms);
    metrics::gauge!(metric::IN_FLIGHT).increment(1.0);
    // The permit moves into the blocking task, so a request past its deadline still counts
    // against the concurrency bound until its computation really ends.
    let job = tokio::task::spawn_blocking(move || {
        let _permit = permit;
        let out = predictor.predict(&req).and_then(|resp| {
            for t in &resp.predictions {
                if !t.out_of_distribution.is_empty() {
                    metrics::counter!(metric::OOD_TARGETS).increment(1);
                }
                for f in &t.out_of_distribution {
                    metrics::counter!(metric::OOD_INPUTS, "feature" => f.feature.clone()).increment(1);
                }
                for a in &t.areas {
                    if let Some(r) = &a.redraws {
                        let m = a.model.clone();
                        metrics::counter!(metric::SAMPLES, "model" => m.clone()).increment(a.n_samples as u64);
                        metrics::counter!(metric::REDRAWS, "model" => m.clone(), "kind" => "step").increment(r.step);
                        metrics::counter!(metric::REDRAWS, "model" => m.clone(), "kind" => "trajectory").increment(r.trajectories());
                        metrics::counter!(metric::DECODER_CALLS, "model" => m).increment(r.decoder_calls);
                    }
                }
            }
            let t0 = Instant::now();
            let body = serde_json::to_vec(&resp).map_err(|e| Error::Inference(format!("encoding the response: {e}")))?;
            metrics::histogram!(metric::ENCODE).record(t0.elapsed().as_secs_f64());
            metrics::histogram!(metric::RESPONSE_BYTES).record(body.len() as f64);
            Ok(body)
        });
        metrics::gauge!(metric::IN_FLIGHT).decrement(1.0);
        out
    });
    let body = match tokio::time::timeout(deadline, job).await {
        Err(_) => return Err(Error::DeadlineExceeded(s.args.deadline_ms)),
        Ok(Err(join)) => return Err(Error::Inference(format!("worker failed: {join}"))),
        Ok(Ok(r)) => r?,
    };
    Ok(([(header::CONTENT_TYPE, "application/json")], body).into_response())
}

/// Serves on `listener` until `shutdown` resolves, then finishes in-flight requests.
/// Models load in the background: `/readyz` answers 503 until they are in.
pub async fn run(
    args: ServeArgs,
    listener: tokio::net::TcpListener,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> anyhow::Result<()> {
    let state = Arc::new(AppState {
        predictor: OnceLock::new(),
        load_error: OnceLock::new(),
        permits: Arc::new(Semaphore::new(args.max_concurrent.max(1))),
        limits: args.limits(),
        metrics: metrics_handle(),
        args: args.clone(),
    });
    let loader = state.clone();
    tokio::task::spawn_blocking(move || {
        let t0 = Instant::now();
        let loaded = ModelSet::load(&loader.args.models)
            .and_then(|m| Predictor::new(Arc::new(m), loader.args.worker_count()));
        match loaded {
            Ok(p) => {
                let v = p.models().manifest.model_version.clone();
                metrics::gauge!(metric::MODEL_INFO, "version" => v.clone()).set(1.0);
                tracing::info!(version = %v, dir = %loader.args.models.display(), ms = t0.elapsed().as_millis() as u64, "models loaded");
                let _ = loader.predictor.set(Arc::new(p));
            }
            Err(e) => {
                tracing::error!(error = %e, dir = %loader.args.models.display(), "cannot load models");
                let _ = loader.load_error.set(e.to_string());
            }
        }
    });
    let addr = listener.local_addr()?;
    tracing::info!(%addr, "listening");
    axum::serve(listener, router(state))
        .with_graceful_shutdown(shutdown)
        .await?;
    tracing::info!("shut down");
    Ok(())
}

/// Binds the configured address and serves until SIGINT or SIGTERM.
pub async fn serve(args: ServeArgs) -> anyhow::Result<()> {
    let addr: SocketAddr = format!("{}:{}", args.host, args.port).parse()?;
    let listener = tokio::net::TcpListener::bind(addr).await?;
    run(args, listener, shutdown_signal()).await
}

async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = term => {},
    }
    tracing::info!("shutdown signal received; finishing in-flight requests");
}
