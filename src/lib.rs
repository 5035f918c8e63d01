//! scenecast: probabilistic traffic scene prediction (Hu, Zhan, Tomizuka, ITSC 2018) as a service.
//!
//! This crate is the binary (`serve` and one file per offline subcommand in `commands/`) and a
//! facade over the workspace's layers, so that tests, benchmarks and users name one crate:
//! the core's modules at the top (`scenecast::scene`, `scenecast::predictor`, ...), the other
//! crates under their layer's name. docs/design.md has the crate map.

pub use scenecast_core::*;
pub use scenecast_data as data;
pub use scenecast_eval as eval;
pub use scenecast_server as server;
pub use scenecast_tract as tract;
