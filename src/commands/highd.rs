//! `scenecast highd`: highD recordings -> NGSIM-format files, one per driving direction, with their
//! road files (`<out>/<XX>_dir<1|2>.csv` and `.road.json`), for `prepare` and `stats`.

use std::path::PathBuf;

/// Arguments of `scenecast highd`.
#[derive(clap::Args)]
pub struct Args {
    /// Recording prefixes, e.g. `highD/data/01` for `01_tracks.csv`, `01_tracksMeta.csv`
    /// and `01_recordingMeta.csv`.
    #[arg(required = true)]
    pub recordings: Vec<PathBuf>,
    /// Output directory (keep it out of any repository: highD is non-commercial).
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let Args { recordings, out } = args;
    let progress = scenecast::data::progress::Progress::new("highd", recordings.len() as u64);
    for r in &recordings {
        progress.set_file(r);
        for f in scenecast::data::highd::convert(r, &out)? {
            progress.println(format!("wrote {}", f.display()));
        }
        progress.inc(1);
    }
    progress.finish();
    Ok(())
}
