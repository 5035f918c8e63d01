//! `scenecast synth-models`: write untrained ONNX models of the right shapes (tests, benchmarks).

use std::path::PathBuf;

/// Arguments of `scenecast synth-models`.
#[derive(clap::Args)]
pub struct Args {
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
    /// Weight seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let Args { out, seed } = args;
    scenecast::tract::modelgen::write_models(
        &out,
        &scenecast::tract::modelgen::GenSpec {
            seed,
            ..Default::default()
        },
    )?;
    eprintln!("wrote untrained models to {}", out.display());
    Ok(())
}
