//! The subcommands other than `serve`, one file each: its arguments and what it runs.

pub mod calibrate;
pub mod eval;
pub mod healthcheck;
pub mod highd;
pub mod predict;
pub mod prepare;
pub mod scene;
pub mod stats;
pub mod synth_models;
