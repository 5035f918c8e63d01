//! The subcommands other than `serve`, one file each: its arguments and what it runs.

use std::path::PathBuf;

/// `--models`, as every subcommand that loads a model directory takes it (`serve` too, in
/// `ServeArgs`).
#[derive(clap::Args)]
pub struct ModelsDir {
    /// Model directory.
    #[arg(
        long = "models",
        id = "models",
        value_name = "MODELS",
        env = "SCENECAST_MODELS",
        default_value = "models"
    )]
    pub dir: PathBuf,
}

pub mod calibrate;
pub mod commonroad;
pub mod eval;
pub mod healthcheck;
pub mod highd;
pub mod predict;
pub mod prepare;
pub mod scene;
pub mod stats;
pub mod synth_models;
