//! `scenecast commonroad`: CommonRoad scenarios (XML 2018b and 2020a, with their solution files)
//! -> NGSIM-format files with their road files (`<out>/<name>.csv` and `.road.json`), for
//! `prepare`, `stats` and `eval`. Consecutive windows of one recording become whole tracks.

use std::path::PathBuf;

/// Arguments of `scenecast commonroad`.
#[derive(clap::Args)]
pub struct Args {
    /// Scenario and solution files, or directories of them (every `*.xml` inside).
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
    /// Output directory (keep highD's out of any repository: it is non-commercial).
    #[arg(long)]
    pub out: PathBuf,
    /// Seconds per time step for every file, instead of the declared `timeStepSize` (or the step
    /// the vehicles' motion shows, where the two disagree).
    #[arg(long)]
    pub time_step: Option<f64>,
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let Args {
        inputs,
        out,
        time_step,
    } = args;
    anyhow::ensure!(
        time_step.is_none_or(|s| s.is_finite() && s > 0.0),
        "--time-step must be a positive number of seconds"
    );
    let opts = scenecast::data::commonroad::Options { time_step };
    let (files, notes) = scenecast::data::commonroad::convert(&inputs, &out, &opts)?;
    for n in notes {
        eprintln!("note: {n}");
    }
    for f in &files {
        eprintln!("wrote {}", f.display());
    }
    Ok(())
}
