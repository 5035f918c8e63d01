//! `scenecast prepare`: nGSIM-format trajectories -> training arrays, split and summary (see
//! `data::prepare`).

use std::path::PathBuf;

/// Arguments of `scenecast prepare`.
#[derive(clap::Args)]
pub struct Args {
    /// Trajectory files (NGSIM CSV or TXT); each needs `<name>.road.json` beside it.
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
    /// One road file for every input instead of the files beside them.
    #[arg(long)]
    pub road: Option<PathBuf>,
    /// Share of vehicles in the test split.
    #[arg(long, default_value_t = 0.2)]
    pub test_fraction: f64,
    /// Salt of the split hash.
    #[arg(long, default_value_t = 0)]
    pub split_seed: u64,
    /// Vehicle ids name the same vehicle across files (windows that share traffic).
    #[arg(long)]
    pub ids_global: bool,
    /// Estimate the SIMP features come from (CVAE rows always use the smoothed tracks).
    #[arg(long, value_enum, default_value_t = scenecast::data::events::Inputs::Causal)]
    pub simp_inputs: scenecast::data::events::Inputs,
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let Args {
        inputs,
        out,
        road,
        test_fraction,
        split_seed,
        ids_global,
        simp_inputs,
    } = args;
    let opts = scenecast::data::prepare::PrepareOptions {
        test_fraction,
        split_seed,
        ids_global,
        inputs: simp_inputs,
        ..Default::default()
    };
    let s = scenecast::data::prepare::prepare(&inputs, road.as_deref(), &out, &opts)?;
    let lc: usize = s.sources.iter().map(|x| x.lane_changes).sum();
    let lc_id: usize = s.sources.iter().map(|x| x.lane_changes_by_lane_id).sum();
    eprintln!(
        "{} sources, {} events ({lc} lane changes; {lc_id} by Lane_ID); SIMP rows {:?}; CVAE rows {:?}; wrote {}",
        s.sources.len(),
        s.events.len(),
        s.simp_rows,
        s.cvae_rows,
        out.display()
    );
    Ok(())
}
