//! Command line: `serve` here, every other subcommand in `commands/`, one file each.

use clap::{Parser, Subcommand};
use scenecast::server::{self, ServeArgs};

mod commands;

/// Probabilistic traffic scene prediction service.
#[derive(Parser)]
#[command(version, about)]
struct Cli {
    /// Log as JSON lines instead of text.
    #[arg(long, env = "SCENECAST_LOG_JSON", global = true)]
    log_json: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Serve the HTTP API.
    Serve(ServeArgs),
    /// Predict one request body (a scene file) and print the JSON the server would return.
    Predict(commands::predict::Args),
    /// Exit 0 if the server at ADDR answers 200 on /readyz (container HEALTHCHECK; no curl needed).
    Healthcheck(commands::healthcheck::Args),
    /// NGSIM-format trajectories -> training arrays, split and summary (see `data::prepare`).
    Prepare(commands::prepare::Args),
    /// highD recordings -> NGSIM-format files, one per driving direction, with their road files
    /// (`<out>/<XX>_dir<1|2>.csv` and `.road.json`), for `prepare` and `stats`.
    Highd(commands::highd::Args),
    /// CommonRoad scenarios (XML 2018b and 2020a, with solution files) -> NGSIM-format files and
    /// their road files (`<out>/<name>.csv` and `.road.json`); consecutive windows of one
    /// recording become whole tracks.
    Commonroad(commands::commonroad::Args),
    /// Traffic statistics of NGSIM-format files (calibration of simulated against real traffic).
    Stats(commands::stats::Args),
    /// Held-out events -> the paper's Table I, baselines, probabilistic metrics and figures
    /// (see `eval`).
    Eval(commands::eval::Args),
    /// Fit SIMP's post-hoc calibration on prepared real data, k-fold over disjoint window groups;
    /// prints the held-out scores and, with --write, stores the fit in the models' manifest.
    Calibrate(commands::calibrate::Args),
    /// Print a POST /predict body made from one recorded frame of NGSIM-format data (the forward
    /// filter's estimates up to that frame, as a planner's tracker knows them), e.g. to replay
    /// real traffic against the server.
    Scene(commands::scene::Args),
    /// Write untrained ONNX models of the right shapes (tests, benchmarks).
    SynthModels(commands::synth_models::Args),
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    let filter =
        tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into());
    // Colours only on a terminal: logs in CI and in files stay plain text.
    let sub = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_writer(std::io::stderr);
    if cli.log_json {
        sub.json().init();
    } else {
        sub.init();
    }
    match cli.command {
        Command::Serve(args) => {
            let rt = tokio::runtime::Builder::new_multi_thread()
                .enable_all()
                .build()?;
            let served = rt.block_on(server::serve(args));
            // Cancelled computations stop within a roll-out step; never wait on one for long.
            rt.shutdown_timeout(std::time::Duration::from_secs(1));
            served
        }
        Command::Predict(args) => commands::predict::run(args),
        Command::Healthcheck(args) => commands::healthcheck::run(args),
        Command::Prepare(args) => commands::prepare::run(args),
        Command::Highd(args) => commands::highd::run(args),
        Command::Commonroad(args) => commands::commonroad::run(args),
        Command::Stats(args) => commands::stats::run(args),
        Command::Eval(args) => commands::eval::run(args),
        Command::Calibrate(args) => commands::calibrate::run(args),
        Command::Scene(args) => commands::scene::run(args),
        Command::SynthModels(args) => commands::synth_models::run(args),
    }
}
