//! scenecast-data, the data side: NGSIM-format trajectories in, training arrays out.
//!
//! `ngsim` reads the files (feet -> metres), `highd` converts highD recordings into them and
//! `commonroad` CommonRoad scenarios, `road` the lane markings beside them, `ekf` (core's,
//! re-exported: the server filters vehicle histories with the same filter) smooths every track,
//! `events` cuts lane-change and lane-keep events and labels them with the same `areas` and
//! `features` code the server runs, `prepare` writes the arrays, the split and the summary, and
//! `stats` computes the traffic statistics used to calibrate simulated traffic; `resample`
//! brings other rates to 10 Hz.
//! `progress` shows how far the long commands are.

pub use scenecast_core::ekf;
pub mod commonroad;
pub mod events;
pub mod highd;
pub mod ngsim;
pub mod prepare;
pub mod progress;
pub mod resample;
pub mod road;
pub mod stats;
