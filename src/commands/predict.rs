//! `scenecast predict`: predict one request body (a scene file) and print the JSON the server would
//! return.

use anyhow::Context;
use scenecast::api::{PredictRequest, RequestLimits};

use scenecast::predictor::Predictor;
use std::path::PathBuf;
use std::sync::Arc;

/// Arguments of `scenecast predict`.
#[derive(clap::Args)]
pub struct Args {
    /// Request body as for POST /predict.
    pub request: PathBuf,
    #[command(flatten)]
    pub models: super::ModelsDir,
    /// Sampling worker threads (0 = one per core).
    #[arg(long, default_value_t = 0)]
    pub workers: usize,
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let Args {
        request,
        models,
        workers,
    } = args;
    let body = std::fs::read(&request).with_context(|| format!("reading {}", request.display()))?;
    let req = PredictRequest::from_json(&body)?.validate(&RequestLimits::default())?;
    let set = scenecast::tract::load_models(&models.dir)?;
    let p = Predictor::new(Arc::new(set), scenecast::predictor::worker_count(workers))?;
    let resp = p.predict(&req)?;
    println!("{}", serde_json::to_string(&resp)?);
    Ok(())
}
