//! The HTTP service (axum): `POST /predict`, health, readiness, metrics and model metadata.
//!
//! Habits taken from text-embeddings-inference's router: clap arguments with environment
//! fallbacks, a [`run`] entry point tests call on a loopback listener, one mapping from
//! [`Error`] to status codes ([`AppError`]), bounded concurrency with a fast 503, a
//! per-request deadline, graceful shutdown, and Prometheus metrics through the `metrics`
//! crate. Admission reads the body first (timed), bounds the request's cost and response size,
//! then takes a slot and a share of the compute budget; the computation is cancelled at its
//! deadline or when the client goes away (docs/reliability.md). `connections` is the accept
//! loop beneath.

mod connections;
mod viewer;

use axum::extract::State;
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use metrics_exporter_prometheus::{Matcher, PrometheusBuilder, PrometheusHandle};
use scenecast_core::api::{self, PredictRequest, RequestLimits};
use scenecast_core::cancel::{Cancel, CancelOnDrop};
use scenecast_core::error::Error;
use scenecast_core::predictor::Predictor;
use scenecast_core::scene::SceneLimits;
use serde_json::json;
use std::future::Future;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};
use tokio::sync::Semaphore;

/// Command-line and environment configuration of `serve`.
#[derive(Debug, Clone, clap::Args)]
pub struct ServeArgs {
    /// Address to listen on. The default serves every interface (a container's port mapping);
    /// beside a planner on one host prefer 127.0.0.1, or put a sidecar proxy in front.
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
    /// Requests admitted at once (computing or queued for the workers); more get 503 with
    /// Retry-After. 32 absorbs Poisson bursts at 80 % load without refusals (8 refused 3.6 %,
    /// docs/reliability.md); the compute budget bounds the work they hold.
    #[arg(long, env = "SCENECAST_MAX_CONCURRENT", default_value_t = 32)]
    pub max_concurrent: usize,
    /// Deadline per request (ms), from admission; a request past it is cancelled (503).
    #[arg(long, env = "SCENECAST_DEADLINE_MS", default_value_t = 2000)]
    pub deadline_ms: u64,
    /// Largest request body (bytes).
    #[arg(long, env = "SCENECAST_MAX_BODY_BYTES", default_value_t = 1 << 20)]
    pub max_body_bytes: usize,
    /// Most vehicles per scene.
    #[arg(long, env = "SCENECAST_MAX_VEHICLES", default_value_t = scenecast_core::scene::DEFAULT_MAX_VEHICLES)]
    pub max_vehicles: usize,
    /// Most targets per request.
    #[arg(long, env = "SCENECAST_MAX_TARGETS", default_value_t = api::DEFAULT_MAX_TARGETS)]
    pub max_targets: usize,
    /// Most samples N_s per target.
    #[arg(long, env = "SCENECAST_MAX_SAMPLES", default_value_t = api::DEFAULT_MAX_SAMPLES)]
    pub max_samples: usize,
    /// Longest horizon (s).
    #[arg(long, env = "SCENECAST_MAX_HORIZON", default_value_t = api::DEFAULT_MAX_HORIZON_S)]
    pub max_horizon: f64,
    /// Most decoder rows one request may cost in the worst case (every redraw bound used up);
    /// more is refused at admission with 422.
    #[arg(long, env = "SCENECAST_MAX_REQUEST_ROWS", default_value_t = api::DEFAULT_MAX_REQUEST_ROWS)]
    pub max_request_rows: u64,
    /// Decoder rows (without redraws) all admitted requests may have in flight at once; a
    /// request that would go past it gets a fast 503. 0: what the workers compute in one
    /// deadline at the measured rate (docs/reliability.md).
    #[arg(long, env = "SCENECAST_COMPUTE_BUDGET_ROWS", default_value_t = 0)]
    pub compute_budget_rows: u64,
    /// Largest response a request may ask for (bytes); more is refused at admission with 422.
    #[arg(long, env = "SCENECAST_MAX_RESPONSE_BYTES", default_value_t = api::DEFAULT_MAX_RESPONSE_BYTES)]
    pub max_response_bytes: u64,
    /// Most candidate plans of the ego per request.
    #[arg(long, env = "SCENECAST_MAX_PLANS", default_value_t = api::DEFAULT_MAX_PLANS)]
    pub max_plans: usize,
    /// Time a client has to send a request's headers, and the longest a keep-alive
    /// connection may stay idle between requests (ms).
    #[arg(long, env = "SCENECAST_HEADER_TIMEOUT_MS", default_value_t = 5000)]
    pub header_timeout_ms: u64,
    /// Time a client has to send a request's body (ms); a slower body gets 408. The body is
    /// read before admission, so a slow client never holds a computation slot.
    #[arg(long, env = "SCENECAST_BODY_TIMEOUT_MS", default_value_t = 5000)]
    pub body_timeout_ms: u64,
    /// Most open connections; further ones wait in the kernel's accept queue.
    #[arg(long, env = "SCENECAST_MAX_CONNECTIONS", default_value_t = 4096)]
    pub max_connections: usize,
    /// After SIGTERM: the longest the server waits for in-flight requests before it exits (ms).
    #[arg(long, env = "SCENECAST_GRACE_MS", default_value_t = 10_000)]
    pub grace_ms: u64,
    /// If set, `/predict` and `/model` require `Authorization: Bearer <token>`.
    #[arg(long, env = "SCENECAST_API_TOKEN", hide_env_values = true)]
    pub api_token: Option<ApiToken>,
}

/// The bearer token; its Debug form never shows it (ServeArgs may be logged).
#[derive(Clone, PartialEq, Eq)]
pub struct ApiToken(String);

impl std::fmt::Debug for ApiToken {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("ApiToken(***)")
    }
}

impl std::str::FromStr for ApiToken {
    type Err = std::convert::Infallible;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Ok(ApiToken(s.to_string()))
    }
}

impl From<&str> for ApiToken {
    fn from(s: &str) -> Self {
        ApiToken(s.to_string())
    }
}

/// Decoder rows one worker computes per second: measured with the bundled models on this
/// 2-core host, 5.0 ms of server CPU per `examples/request.json` (5,120 rows) at saturation
/// (`scripts/reliability --phase capacity`); sets the default compute budget.
pub const ROWS_PER_WORKER_SECOND: u64 = 1_000_000;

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
            max_request_rows: self.max_request_rows,
            max_response_bytes: self.max_response_bytes,
            max_plans: self.max_plans,
        }
    }

    /// Worker threads: the flag, else one per core.
    pub fn worker_count(&self) -> usize {
        scenecast_core::predictor::worker_count(self.workers)
    }

    /// The compute budget in decoder rows: the flag, else what the workers do in one deadline.
    pub fn compute_budget(&self) -> u64 {
        if self.compute_budget_rows > 0 {
            self.compute_budget_rows
        } else {
            (self.worker_count() as u64 * ROWS_PER_WORKER_SECOND * self.deadline_ms / 1000).max(1)
        }
    }
}

struct AppState {
    predictor: OnceLock<Arc<Predictor>>,
    load_error: OnceLock<String>,
    permits: Arc<Semaphore>,
    /// Decoder rows (nominal) of the admitted requests, as permits.
    budget: Arc<Semaphore>,
    budget_rows: u64,
    args: ServeArgs,
    limits: RequestLimits,
    metrics: PrometheusHandle,
    /// Raised at SIGTERM: `/readyz` turns 503 and every response closes its connection.
    draining: Arc<AtomicBool>,
}

/// Metric names, in one place.
mod metric {
    pub const REQUESTS: &str = "scenecast_requests_total";
    pub const RESPONSES: &str = "scenecast_http_responses_total";
    pub const UNAVAILABLE: &str = "scenecast_unavailable_total";
    pub const CONNECTION_ERRORS: &str = "scenecast_connection_errors_total";
    pub const CONNECTIONS: &str = "scenecast_connections_open";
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
    pub const BEYOND_CALIBRATION: &str = "scenecast_beyond_calibration_targets_total";
    pub const CANCELLED: &str = "scenecast_cancelled_total";
    pub const IDLE_CLOSES: &str = "scenecast_idle_connections_closed_total";
}

/// Counts an admitted computation whose client went away before its answer (the handler's
/// future dropped): nothing else sees it, since no response is sent.
struct ClientGone {
    answered: bool,
}

impl Drop for ClientGone {
    fn drop(&mut self) {
        if !self.answered {
            metrics::counter!(metric::CANCELLED, "cause" => "client_gone").increment(1);
        }
    }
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

/// Longest message an error body carries; longer ones (which echo input) are cut.
const MAX_ERROR_MESSAGE: usize = 512;

/// `s` cut to at most `max` bytes on a character boundary, marked when cut.
fn truncate(s: String, max: usize) -> String {
    if s.len() <= max {
        return s;
    }
    let mut end = max;
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    format!("{}... ({} bytes cut)", &s[..end], s.len() - end)
}

/// 503s come in floods under overload; one line a second says how many.
fn log_unavailable(error: &Error) {
    static LAST_SECOND: AtomicU64 = AtomicU64::new(0);
    static SUPPRESSED: AtomicU64 = AtomicU64::new(0);
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    if LAST_SECOND.swap(now, Ordering::Relaxed) != now {
        let more = SUPPRESSED.swap(0, Ordering::Relaxed);
        tracing::warn!(error = %error, similar_in_the_last_second = more, "request refused");
    } else {
        SUPPRESSED.fetch_add(1, Ordering::Relaxed);
    }
}

/// An [`Error`] on its way out as an HTTP response: the one place that maps errors to status
/// codes and bodies (a newtype, since the error lives in scenecast-core and the trait in axum).
#[derive(Debug)]
pub struct AppError(pub Error);

impl From<Error> for AppError {
    fn from(e: Error) -> AppError {
        AppError(e)
    }
}

impl IntoResponse for AppError {
    fn into_response(self) -> Response {
        let AppError(error) = self;
        let status = match &error {
            Error::MalformedJson { .. } | Error::BadBody(_) => StatusCode::BAD_REQUEST,
            Error::Unauthorized => StatusCode::UNAUTHORIZED,
            Error::BodyTimeout(_) => StatusCode::REQUEST_TIMEOUT,
            Error::UnsupportedMediaType(_) => StatusCode::UNSUPPORTED_MEDIA_TYPE,
            Error::InvalidField { .. } | Error::LimitExceeded { .. } => {
                StatusCode::UNPROCESSABLE_ENTITY
            }
            Error::PayloadTooLarge { .. } => StatusCode::PAYLOAD_TOO_LARGE,
            Error::Overloaded(_)
            | Error::OverBudget { .. }
            | Error::DeadlineExceeded(_)
            | Error::Cancelled
            | Error::NotReady => StatusCode::SERVICE_UNAVAILABLE,
            Error::Model(_)
            | Error::Inference(_)
            | Error::Data { .. }
            | Error::Io { .. }
            | Error::Plot { .. } => StatusCode::INTERNAL_SERVER_ERROR,
        };
        if status == StatusCode::SERVICE_UNAVAILABLE {
            metrics::counter!(metric::UNAVAILABLE, "cause" => error.kind()).increment(1);
            log_unavailable(&error);
        } else if status.is_server_error() {
            tracing::error!(error = %error, "request failed");
        }
        let message = truncate(error.to_string(), MAX_ERROR_MESSAGE);
        let mut body = json!({ "error": { "kind": error.kind(), "message": message } });
        if let Some(f) = error.field_name() {
            body["error"]["field"] = json!(truncate(f.to_string(), MAX_ERROR_MESSAGE / 4));
        }
        let mut resp = (status, Json(body)).into_response();
        if status == StatusCode::SERVICE_UNAVAILABLE {
            resp.headers_mut()
                .insert(header::RETRY_AFTER, HeaderValue::from_static("1"));
        }
        if status == StatusCode::UNAUTHORIZED {
            resp.headers_mut()
                .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
        }
        resp
    }
}

impl AppState {
    /// A state with no models yet (`/readyz` says 503 until `predictor` is set).
    fn new(args: &ServeArgs) -> Arc<AppState> {
        // One permit per decoder row; a budget past u32 (the most one acquire takes) is capped.
        let budget_rows = args.compute_budget().min(u32::MAX as u64);
        Arc::new(AppState {
            predictor: OnceLock::new(),
            load_error: OnceLock::new(),
            permits: Arc::new(Semaphore::new(args.max_concurrent.max(1))),
            budget: Arc::new(Semaphore::new(budget_rows as usize)),
            budget_rows,
            limits: args.limits(),
            metrics: metrics_handle(),
            args: args.clone(),
            draining: Arc::new(AtomicBool::new(false)),
        })
    }
}

/// The service's routes and admission, configured by `args`, on models already loaded: what
/// [`run`] serves behind its connection handling. Tests drive it without a socket
/// (`tower::ServiceExt::oneshot`); the header timeout, the connection cap and the drain live in
/// the connection layer (`connections`), not here.
pub fn app(args: &ServeArgs, predictor: Arc<Predictor>) -> Router {
    let state = AppState::new(args);
    let _ = state.predictor.set(predictor);
    router(state)
}

/// Builds the router on a state whose models may still be loading.
fn router(state: Arc<AppState>) -> Router {
    // 5xx other than 503 are logged where they are mapped; the trace layer stays quiet on them.
    let trace = tower_http::trace::TraceLayer::new_for_http().on_failure(());
    Router::new()
        .route("/predict", post(predict))
        .route("/healthz", get(|| async { Json(json!({"status": "ok"})) }))
        .route("/readyz", get(readyz))
        .route("/metrics", get(metrics_text))
        .route("/model", get(model_info))
        .route("/viewer", get(viewer::get))
        .route(
            "/openapi.yaml",
            get(|| async { ([(header::CONTENT_TYPE, "application/yaml")], OPENAPI) }),
        )
        .fallback(|| async {
            (
                StatusCode::NOT_FOUND,
                Json(json!({"error": {"kind": "not_found", "message": "no such path"}})),
            )
        })
        // Every 4xx carries an `Error` (openapi.yaml); axum still adds the `Allow` header.
        .method_not_allowed_fallback(|| async {
            (
                StatusCode::METHOD_NOT_ALLOWED,
                Json(json!({"error": {"kind": "method_not_allowed", "message": "this path does not take that method"}})),
            )
        })
        .layer(axum::middleware::from_fn_with_state(
            state.clone(),
            every_response,
        ))
        .layer(trace)
        .with_state(state)
}

/// Counts every response by status (404 and 405 included) and, while draining, asks the client
/// to close its connection after this response.
async fn every_response(
    State(s): State<Arc<AppState>>,
    req: axum::extract::Request,
    next: axum::middleware::Next,
) -> Response {
    let mut resp = next.run(req).await;
    metrics::counter!(metric::RESPONSES, "status" => resp.status().as_u16().to_string())
        .increment(1);
    if s.draining.load(Ordering::Relaxed) {
        resp.headers_mut()
            .insert(header::CONNECTION, HeaderValue::from_static("close"));
    }
    resp
}

/// The API description, served as-is.
pub const OPENAPI: &str = include_str!("../../../openapi.yaml");

async fn readyz(State(s): State<Arc<AppState>>) -> Response {
    if s.draining.load(Ordering::Relaxed) {
        return (
            StatusCode::SERVICE_UNAVAILABLE,
            Json(json!({"status": "draining"})),
        )
            .into_response();
    }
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

/// `Authorization: Bearer <token>` when a token is configured (compared in constant time).
fn authorise(s: &AppState, headers: &HeaderMap) -> Result<(), Error> {
    let Some(token) = &s.args.api_token else {
        return Ok(());
    };
    // RFC 9110: the scheme is case-insensitive and one or more spaces separate the token.
    let given = headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.split_once(' '))
        .filter(|(scheme, _)| scheme.eq_ignore_ascii_case("bearer"))
        .map_or("", |(_, token)| token.trim_start_matches(' '));
    let (a, b) = (given.as_bytes(), token.0.as_bytes());
    let differ = a.len() != b.len() || a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) != 0;
    if differ {
        Err(Error::Unauthorized)
    } else {
        Ok(())
    }
}

async fn model_info(
    State(s): State<Arc<AppState>>,
    headers: HeaderMap,
) -> Result<Response, AppError> {
    authorise(&s, &headers)?;
    let p = s.predictor.get().ok_or(Error::NotReady)?;
    let m = &p.models().manifest;
    let l = &s.limits;
    let mut manifest =
        serde_json::to_value(m).map_err(|e| Error::Model(format!("encoding the manifest: {e}")))?;
    scrub_paths(&mut manifest);
    Ok(Json(json!({
        "model_version": m.model_version,
        "trained": m.trained,
        "schema_version": m.schema_version,
        "feature_names": m.feature_names,
        "n_components": m.simp.n_components,
        "decoders": p.models().decoders.keys().map(|k| k.name()).collect::<Vec<_>>(),
        "manifest": manifest,
        "limits": {
            "max_body_bytes": s.args.max_body_bytes,
            "max_vehicles": l.scene.max_vehicles,
            "max_lanes": l.scene.max_lanes,
            "max_targets": l.max_targets,
            "max_samples": l.max_samples,
            "max_horizon": l.max_horizon,
            "max_request_rows": l.max_request_rows,
            "max_response_bytes": l.max_response_bytes,
            "max_plans": l.max_plans,
            "compute_budget_rows": s.budget_rows,
            "max_concurrent": s.args.max_concurrent,
            "deadline_ms": s.args.deadline_ms,
            "body_timeout_ms": s.args.body_timeout_ms,
            "header_timeout_ms": s.args.header_timeout_ms,
        }
    }))
    .into_response())
}

/// Absolute filesystem paths in the manifest (where a user trained) become their last two
/// components: the metadata says what, not where on the server's disk.
fn scrub_paths(v: &mut serde_json::Value) {
    match v {
        serde_json::Value::String(s) if s.starts_with('/') => {
            let tail: Vec<&str> = s.rsplit('/').take(2).collect();
            *s = tail.into_iter().rev().collect::<Vec<_>>().join("/");
        }
        serde_json::Value::Array(a) => a.iter_mut().for_each(scrub_paths),
        serde_json::Value::Object(o) => o.values_mut().for_each(scrub_paths),
        _ => {}
    }
}

async fn predict(State(s): State<Arc<AppState>>, req: axum::extract::Request) -> Response {
    let started = Instant::now();
    let result = predict_inner(&s, req).await;
    let resp = match result {
        Ok(r) => r,
        Err(e) => AppError(e).into_response(),
    };
    metrics::counter!(metric::REQUESTS, "status" => resp.status().as_u16().to_string())
        .increment(1);
    metrics::histogram!(metric::LATENCY).record(started.elapsed().as_secs_f64());
    resp
}

/// The body, read within the body timeout and the size limit, before any permit is taken.
async fn read_body(s: &AppState, req: axum::extract::Request) -> Result<axum::body::Bytes, Error> {
    let limit = s.args.max_body_bytes;
    let declared = req
        .headers()
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<u64>().ok());
    if declared.is_some_and(|n| n > limit as u64) {
        return Err(Error::PayloadTooLarge { limit });
    }
    let read = axum::body::to_bytes(req.into_body(), limit);
    match tokio::time::timeout(Duration::from_millis(s.args.body_timeout_ms), read).await {
        Err(_) => Err(Error::BodyTimeout(s.args.body_timeout_ms)),
        Ok(Ok(b)) => Ok(b),
        Ok(Err(e)) => {
            let mut source: Option<&(dyn std::error::Error + 'static)> = Some(&e);
            while let Some(err) = source {
                if err.is::<http_body_util::LengthLimitError>() {
                    return Err(Error::PayloadTooLarge { limit });
                }
                source = err.source();
            }
            Err(Error::BadBody(truncate(e.to_string(), 200)))
        }
    }
}

/// `application/json`, parameters (charset) allowed; anything else, or none, is 415.
fn check_content_type(headers: &HeaderMap) -> Result<(), Error> {
    let ct = headers
        .get(header::CONTENT_TYPE)
        .map(|v| String::from_utf8_lossy(v.as_bytes()))
        .unwrap_or_default();
    let essence = ct.split(';').next().unwrap_or("").trim();
    if essence.eq_ignore_ascii_case("application/json") {
        Ok(())
    } else {
        Err(Error::UnsupportedMediaType(truncate(ct.into_owned(), 100)))
    }
}

async fn predict_inner(s: &Arc<AppState>, req: axum::extract::Request) -> Result<Response, Error> {
    authorise(s, req.headers())?;
    check_content_type(req.headers())?;
    let predictor = s.predictor.get().cloned().ok_or(Error::NotReady)?;
    // The body comes first: a slow client holds a connection, never a computation slot.
    let bytes = read_body(s, req).await?;
    let req = PredictRequest::from_json(&bytes)?.validate(&s.limits)?;
    drop(bytes);
    // Admission: a slot, then the request's share of the compute budget; both refuse at once.
    let permit = s
        .permits
        .clone()
        .try_acquire_owned()
        .map_err(|_| Error::Overloaded(s.args.max_concurrent))?;
    // A request larger than the whole budget waits for an idle server rather than never fitting.
    let rows = req.nominal_rows().clamp(1, s.budget_rows);
    let share = u32::try_from(rows).unwrap_or(u32::MAX);
    let budget = s
        .budget
        .clone()
        .try_acquire_many_owned(share)
        .map_err(|_| Error::OverBudget {
            rows: req.nominal_rows(),
            budget: s.budget_rows,
        })?;
    let cancel = Cancel::until(Instant::now() + Duration::from_millis(s.args.deadline_ms));
    // Dropped when this future is (the client went away) or returns: the workers stop.
    let _stop = CancelOnDrop(cancel.clone());
    let mut gone = ClientGone { answered: false };
    let max_bytes = s.limits.max_response_bytes;
    metrics::gauge!(metric::IN_FLIGHT).increment(1.0);
    // The permits move into the blocking task, so a request past its deadline still counts
    // against the bounds until its computation really ends (within a step of the cancel).
    let job = tokio::task::spawn_blocking(move || {
        let _held = (permit, budget);
        let out = predictor
            .predict_until(&req, &cancel)
            .and_then(|resp| encode(&resp, max_bytes));
        metrics::gauge!(metric::IN_FLIGHT).decrement(1.0);
        out
    });
    // The workers stop themselves at the deadline; this is the backstop if one cannot.
    let backstop = Duration::from_millis(s.args.deadline_ms) + Duration::from_millis(250);
    let finished = tokio::time::timeout(backstop, job).await;
    // Whatever it was, the client is still here to be answered.
    gone.answered = true;
    let body = match finished {
        Err(_) => return Err(Error::DeadlineExceeded(s.args.deadline_ms)),
        Ok(Err(join)) => return Err(Error::Inference(format!("worker failed: {join}"))),
        Ok(Ok(Err(Error::Cancelled))) => return Err(Error::DeadlineExceeded(s.args.deadline_ms)),
        Ok(Ok(r)) => r?,
    };
    Ok(([(header::CONTENT_TYPE, "application/json")], body).into_response())
}

/// Counts what the response says, then encodes it within the size limit.
fn encode(resp: &scenecast_core::api::PredictResponse, max_bytes: u64) -> Result<Vec<u8>, Error> {
    for t in &resp.predictions {
        if !t.out_of_distribution.is_empty() {
            metrics::counter!(metric::OOD_TARGETS).increment(1);
        }
        for f in &t.out_of_distribution {
            metrics::counter!(metric::OOD_INPUTS, "feature" => f.feature.clone()).increment(1);
        }
        if t.calibration_strength.is_some_and(|s| s < 1.0) {
            metrics::counter!(metric::BEYOND_CALIBRATION).increment(1);
        }
        for a in &t.areas {
            if let Some(r) = &a.redraws {
                let m = a.model.clone();
                metrics::counter!(metric::SAMPLES, "model" => m.clone())
                    .increment(a.n_samples as u64);
                metrics::counter!(metric::REDRAWS, "model" => m.clone(), "kind" => "step")
                    .increment(r.step);
                metrics::counter!(metric::REDRAWS, "model" => m.clone(), "kind" => "trajectory")
                    .increment(r.trajectories());
                metrics::counter!(metric::DECODER_CALLS, "model" => m).increment(r.decoder_calls);
            }
        }
    }
    let t0 = Instant::now();
    let body = serde_json::to_vec(resp)
        .map_err(|e| Error::Inference(format!("encoding the response: {e}")))?;
    metrics::histogram!(metric::ENCODE).record(t0.elapsed().as_secs_f64());
    metrics::histogram!(metric::RESPONSE_BYTES).record(body.len() as f64);
    if body.len() as u64 > max_bytes {
        // The admission estimate should have caught it; refuse rather than send it.
        return Err(Error::limit(
            "output",
            format!(
                "the response is {} bytes, over the limit of {max_bytes}: return fewer trajectories (output.samples_per_area) or fields",
                body.len()
            ),
        ));
    }
    Ok(body)
}

/// Serves on `listener` until `shutdown` resolves, then drains (docs/reliability.md): stops
/// accepting, answers what is in flight within the grace period, closes every connection.
/// Models load in the background: `/readyz` answers 503 until they are in.
pub async fn run(
    args: ServeArgs,
    listener: tokio::net::TcpListener,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> anyhow::Result<()> {
    let state = AppState::new(&args);
    let loader = state.clone();
    tokio::task::spawn_blocking(move || {
        let t0 = Instant::now();
        let dir = &loader.args.models;
        let loaded = scenecast_tract::load_models(dir)
            .and_then(|m| Predictor::new(Arc::new(m), loader.args.worker_count()));
        match loaded {
            Ok(p) => {
                let v = p.models().manifest.model_version.clone();
                metrics::gauge!(metric::MODEL_INFO, "version" => v.clone()).set(1.0);
                tracing::info!(version = %v, dir = %dir.display(), ms = t0.elapsed().as_millis() as u64, "models loaded");
                let _ = loader.predictor.set(Arc::new(p));
            }
            Err(e) => {
                tracing::error!(error = %e, dir = %dir.display(), "cannot load models");
                // The log has the path; the endpoint does not show the server's filesystem.
                let shown = e
                    .to_string()
                    .replace(&dir.display().to_string(), "$SCENECAST_MODELS");
                let _ = loader.load_error.set(shown);
            }
        }
    });
    let addr = listener.local_addr()?;
    tracing::info!(%addr, "listening");
    let limits = connections::Limits {
        max_connections: args.max_connections.max(1),
        header_timeout: Duration::from_millis(args.header_timeout_ms.max(1)),
        grace: Duration::from_millis(args.grace_ms),
    };
    connections::serve(
        listener,
        router(state.clone()),
        limits,
        state.draining.clone(),
        shutdown,
    )
    .await;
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_command_line_defaults_are_the_cores_default_limits() {
        let (served, core) = (ServeArgs::defaults().limits(), RequestLimits::default());
        assert_eq!(served.scene.max_vehicles, core.scene.max_vehicles);
        assert_eq!(served.scene.max_lanes, core.scene.max_lanes);
        assert_eq!(served.max_targets, core.max_targets);
        assert_eq!(served.max_samples, core.max_samples);
        assert_eq!(served.max_horizon, core.max_horizon);
        assert_eq!(served.max_request_rows, core.max_request_rows);
        assert_eq!(served.max_response_bytes, core.max_response_bytes);
        assert_eq!(served.max_plans, core.max_plans);
    }
}
