//! The crate's error type. Every failure a request can reach is one of these variants;
//! `server` maps them to HTTP status codes in exactly one place.

use thiserror::Error;

/// Everything that can go wrong between a request body and a response.
#[derive(Debug, Error)]
pub enum Error {
    /// The body is not valid JSON (syntax, truncation, non-finite literals).
    #[error("malformed JSON at line {line}, column {column}: {reason}")]
    MalformedJson {
        /// 1-based line of the first problem.
        line: usize,
        /// 1-based column of the first problem.
        column: usize,
        /// What the parser saw.
        reason: String,
    },
    /// A field is present but wrong: type, range, consistency with the rest of the scene.
    #[error("invalid field `{field}`: {reason}")]
    InvalidField {
        /// JSON path of the offending field, e.g. `scene.vehicles[3].x`.
        field: String,
        /// Why it was refused.
        reason: String,
    },
    /// The request exceeds a configured limit (vehicles, targets, samples, horizon).
    #[error("limit exceeded for `{field}`: {reason}")]
    LimitExceeded {
        /// The field whose limit was exceeded.
        field: String,
        /// The limit and the value seen.
        reason: String,
    },
    /// The body is larger than the configured limit.
    #[error("request body exceeds {limit} bytes")]
    PayloadTooLarge {
        /// The limit in bytes.
        limit: usize,
    },
    /// The body could not be read (a malformed chunk, a connection closed before its end).
    #[error("cannot read the request body: {0}")]
    BadBody(String),
    /// The body did not arrive within the body timeout.
    #[error("request body not received within {0} ms")]
    BodyTimeout(u64),
    /// The body is not declared as JSON.
    #[error("content type must be application/json, got `{0}`")]
    UnsupportedMediaType(String),
    /// A bearer token is configured and the request does not carry it.
    #[error("missing or wrong bearer token")]
    Unauthorized,
    /// The admitted requests already hold the compute budget.
    #[error("server busy: {rows} decoder rows do not fit in the compute budget of {budget} now")]
    OverBudget {
        /// The request's nominal decoder rows.
        rows: u64,
        /// The budget over all admitted requests.
        budget: u64,
    },
    /// Bounded concurrency is saturated; the caller should retry after a short wait.
    #[error("server busy: {0} requests in flight")]
    Overloaded(usize),
    /// The request did not finish within the configured deadline.
    #[error("request exceeded its deadline of {0} ms")]
    DeadlineExceeded(u64),
    /// The computation was stopped: its deadline passed or its client went away.
    #[error("computation cancelled")]
    Cancelled,
    /// Models are not loaded yet (or failed to load).
    #[error("models not ready")]
    NotReady,
    /// The model directory or manifest is unusable.
    #[error("model error: {0}")]
    Model(String),
    /// An inference call failed inside the network runtime.
    #[error("inference failed: {0}")]
    Inference(String),
    /// A data file is malformed: the file, line and column say where.
    #[error("{path}:{line}: column `{column}`: {reason}")]
    Data {
        /// The file.
        path: String,
        /// 1-based line.
        line: usize,
        /// Column name (or number).
        column: String,
        /// What is wrong.
        reason: String,
    },
    /// A report plot could not be drawn.
    #[error("plot {path}: {reason}")]
    Plot {
        /// The file being drawn.
        path: String,
        /// What the drawing backend said.
        reason: String,
    },
    /// File or stream I/O.
    #[error("{path}: {source}")]
    Io {
        /// The file involved.
        path: String,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
}

impl Error {
    /// Shorthand for an [`Error::InvalidField`].
    pub fn field(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Error::InvalidField {
            field: field.into(),
            reason: reason.into(),
        }
    }

    /// Shorthand for an [`Error::LimitExceeded`].
    pub fn limit(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Error::LimitExceeded {
            field: field.into(),
            reason: reason.into(),
        }
    }

    /// Machine-readable error kind, stable across releases (used in JSON error bodies).
    pub fn kind(&self) -> &'static str {
        match self {
            Error::MalformedJson { .. } => "malformed_json",
            Error::InvalidField { .. } => "invalid_field",
            Error::LimitExceeded { .. } => "limit_exceeded",
            Error::PayloadTooLarge { .. } => "payload_too_large",
            Error::BadBody(_) => "bad_body",
            Error::BodyTimeout(_) => "body_timeout",
            Error::UnsupportedMediaType(_) => "unsupported_media_type",
            Error::Unauthorized => "unauthorized",
            Error::OverBudget { .. } => "over_budget",
            Error::Overloaded(_) => "overloaded",
            Error::DeadlineExceeded(_) => "deadline_exceeded",
            Error::Cancelled => "cancelled",
            Error::NotReady => "not_ready",
            Error::Model(_) => "model",
            Error::Inference(_) => "inference",
            Error::Data { .. } => "data",
            Error::Io { .. } => "io",
            Error::Plot { .. } => "plot",
        }
    }

    /// An I/O error on `path`.
    pub fn io(path: &std::path::Path, source: std::io::Error) -> Error {
        Error::Io {
            path: path.display().to_string(),
            source,
        }
    }

    /// A data file at `path` that is not the JSON it should be (where the parser stopped).
    pub fn json(path: &std::path::Path, e: &serde_json::Error) -> Error {
        Error::Data {
            path: path.display().to_string(),
            line: e.line(),
            column: e.column().to_string(),
            reason: e.to_string(),
        }
    }

    /// The field the error is about, when there is one.
    pub fn field_name(&self) -> Option<&str> {
        match self {
            Error::InvalidField { field, .. } | Error::LimitExceeded { field, .. } => Some(field),
            _ => None,
        }
    }
}

/// Result alias used across the crate.
pub type Result<T> = std::result::Result<T, Error>;
