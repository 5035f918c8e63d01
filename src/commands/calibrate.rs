//! `scenecast calibrate`: fit SIMP's post-hoc calibration, then the samples' spread
//! calibration, on prepared real data, k-fold over disjoint window groups; prints the held-out
//! scores and, with --write, stores both fits in the models' manifest.

use std::path::PathBuf;

/// Arguments of `scenecast calibrate`.
#[derive(clap::Args)]
pub struct Args {
    /// Directory written by `prepare` from real data.
    #[arg(long)]
    pub data: PathBuf,
    #[command(flatten)]
    pub models: super::ModelsDir,
    /// JSON file of the folds: `{"folds": [[source stem, ...], ...]}`.
    #[arg(long)]
    pub folds: PathBuf,
    /// Write the calibration into `<models>/manifest.json`.
    #[arg(long)]
    pub write: bool,
    /// Temperature and biases only, without the linear term in the features.
    #[arg(long)]
    pub no_linear: bool,
    /// SIMP's calibration only; the manifest's spread calibration is left as it is.
    #[arg(long, conflicts_with = "spread_only")]
    pub no_spread: bool,
    /// The spread calibration only, with SIMP as served; the manifest's SIMP calibration is
    /// left as it is.
    #[arg(long)]
    pub spread_only: bool,
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let Args {
        data,
        models,
        folds,
        write,
        no_linear,
        no_spread,
        spread_only,
    } = args;
    let set = std::sync::Arc::new(scenecast::tract::load_models(&models.dir)?);
    let folds = scenecast::eval::calibrate::Folds::read(&folds)?;
    let simp = (!spread_only)
        .then(|| scenecast::eval::calibrate::calibrate(&data, &set, &folds, !no_linear))
        .transpose()?;
    if let Some(run) = &simp {
        println!("{}", scenecast::eval::calibrate::summary_table(run));
        println!("frames per fold: {:?}", run.fold_rows);
        println!("{}", serde_json::to_string_pretty(&run.spec)?);
    }
    let spread = (!no_spread)
        .then(|| {
            scenecast::eval::spread_calibration::calibrate(
                &data,
                &set,
                &scenecast::tract::Tract,
                &folds,
                simp.as_ref().map(|r| &r.spec),
            )
        })
        .transpose()?;
    if let Some(s) = &spread {
        println!(
            "spread calibration, {} cases:\n{}",
            s.cases,
            scenecast::eval::spread_calibration::summary_table(s)
        );
        println!("{}", serde_json::to_string_pretty(&s.spec)?);
    }
    if write {
        let mut manifest = set.manifest.clone();
        if let Some(run) = simp {
            manifest.simp_calibration = Some(run.spec);
        }
        if let Some(s) = spread {
            manifest.spread_calibration = Some(s.spec);
        }
        let path = models.dir.join("manifest.json");
        std::fs::write(&path, serde_json::to_string_pretty(&manifest)? + "\n")?;
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}
