//! `scenecast stats`: traffic statistics of NGSIM-format files (calibration of simulated against
//! real traffic).

use std::path::PathBuf;

/// Arguments of `scenecast stats`.
#[derive(clap::Args)]
pub struct Args {
    /// Trajectory files, each with `<name>.road.json` beside it.
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
    /// Cut each file into disjoint windows of this many seconds first, to see simulated
    /// traffic as the real windows see real traffic (docs/calibration.md).
    #[arg(long)]
    pub window_s: Option<f64>,
    /// With `--window-s`: also cut the road into stretches of this many metres.
    #[arg(long, requires = "window_s")]
    pub window_m: Option<f64>,
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let Args {
        inputs,
        window_s,
        window_m,
    } = args;
    use scenecast::data::{events::Traffic, stats};
    let mut traffics = Vec::new();
    let progress = scenecast::data::progress::Progress::new("stats", inputs.len() as u64);
    for i in &inputs {
        progress.set_file(i);
        let road = scenecast::data::road::read(&scenecast::data::road::beside(i))?;
        let tracks = scenecast::data::ngsim::read(i)?;
        let parts = match window_s {
            Some(seconds) => stats::windows(
                &tracks,
                stats::Window {
                    seconds,
                    metres: window_m,
                },
            ),
            None => vec![tracks],
        };
        for part in parts {
            traffics.push(Traffic::new(road.clone(), &part, &Default::default()));
        }
        progress.inc(1);
    }
    progress.finish();
    println!(
        "{}",
        serde_json::to_string_pretty(&scenecast::data::stats::stats(&traffics))?
    );
    Ok(())
}
