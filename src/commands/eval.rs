//! `scenecast eval`: held-out events -> the paper's Table I, baselines, probabilistic metrics and
//! figures (see `eval`).

use std::path::PathBuf;
use std::sync::Arc;

/// Arguments of `scenecast eval`.
#[derive(clap::Args)]
pub struct Args {
    /// Directory written by `prepare` (its sources are re-read and checked by hash).
    #[arg(long)]
    pub data: PathBuf,
    #[command(flatten)]
    pub models: super::ModelsDir,
    /// Output directory for report.md, report.json and the SVG figures.
    #[arg(long)]
    pub out: PathBuf,
    /// Events to evaluate.
    #[arg(long, value_enum, default_value_t = scenecast::eval::SplitFilter::Test)]
    pub split: scenecast::eval::SplitFilter,
    /// Samples per case.
    #[arg(long, default_value_t = 64)]
    pub samples: usize,
    /// K of minADE/minFDE.
    #[arg(long, default_value_t = 10)]
    pub k: usize,
    /// Seed of every random stream.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Lane changes drawn like the paper's Fig. 3.
    #[arg(long, default_value_t = 3)]
    pub plot_events: usize,
    /// Report title.
    #[arg(long, default_value = "held-out events")]
    pub title: String,
    /// Diagnostic: Table I's lane-change samples take T = the true time to the crossing plus
    /// this offset (s) instead of drawing it from SIMP (docs/motion-models.md, "What limits 4 s")
    #[arg(long, value_name = "OFFSET_S", allow_hyphen_values = true)]
    pub ttlc_from_truth: Option<f64>,
    /// Folds file (training/folds/): with --fold, evaluate only that fold's windows, for models
    /// whose decoders were trained on the other folds (docs/motion-models.md)
    #[arg(long, requires = "fold")]
    pub folds: Option<PathBuf>,
    /// The fold of --folds to evaluate (0-based).
    #[arg(long, requires = "folds")]
    pub fold: Option<usize>,
    /// Samples of each request the full-horizon scores post.
    #[arg(long, default_value_t = 128)]
    pub full_samples: usize,
    /// Write the full-horizon requests with their truths here (JSON lines), to post them over
    /// HTTP (`scripts/eval-over-http`). Made from the data: keep highD's out of the repository.
    #[arg(long)]
    pub requests_out: Option<PathBuf>,
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let Args {
        data,
        models,
        out,
        split,
        samples,
        k,
        seed,
        plot_events,
        title,
        ttlc_from_truth,
        folds,
        fold,
        full_samples,
        requests_out,
    } = args;
    anyhow::ensure!(
        samples > 0 && k > 0 && full_samples > 0,
        "--samples, --k and --full-samples must be positive"
    );
    anyhow::ensure!(
        ttlc_from_truth.is_none_or(f64::is_finite),
        "--ttlc-from-truth must be a finite number of seconds"
    );
    let sources = match (folds, fold) {
        (Some(path), Some(k)) => {
            let folds = scenecast::eval::calibrate::Folds::read(&path)?;
            let fold = folds.folds.get(k).ok_or_else(|| {
                anyhow::anyhow!(
                    "--fold {k}: {} has folds 0..{}",
                    path.display(),
                    folds.folds.len() - 1
                )
            })?;
            Some(fold.iter().cloned().collect())
        }
        _ => None,
    };
    let set = Arc::new(scenecast::tract::load_models(&models.dir)?);
    let opts = scenecast::eval::EvalOptions {
        split,
        samples,
        k,
        seed,
        plot_events,
        title,
        ttlc_from_truth,
        sources,
        full_samples,
        requests_out,
        ..Default::default()
    };
    let report = scenecast::eval::evaluate(&data, set, &scenecast::tract::Tract, &opts)?;
    for f in scenecast::eval::report::write(&report, &out)? {
        eprintln!("wrote {}", f.display());
    }
    Ok(())
}
