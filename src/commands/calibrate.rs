//! `scenecast calibrate`: fit SIMP's post-hoc calibration on prepared real data, k-fold over
//! disjoint window groups; prints the held-out scores and, with --write, stores the fit in the
//! models' manifest.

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
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let Args {
        data,
        models,
        folds,
        write,
        no_linear,
    } = args;
    let set = scenecast::tract::load_models(&models.dir)?;
    let folds = scenecast::eval::calibrate::Folds::read(&folds)?;
    let run = scenecast::eval::calibrate::calibrate(&data, &set, &folds, !no_linear)?;
    println!("{}", scenecast::eval::calibrate::summary_table(&run));
    println!("frames per fold: {:?}", run.fold_rows);
    println!("{}", serde_json::to_string_pretty(&run.spec)?);
    if write {
        let mut manifest = set.manifest.clone();
        manifest.simp_calibration = Some(run.spec);
        let path = models.dir.join("manifest.json");
        std::fs::write(&path, serde_json::to_string_pretty(&manifest)? + "\n")?;
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}
