//! scenecast: probabilistic traffic scene prediction (Hu, Zhan, Tomizuka, ITSC 2018) as a service.
//!
//! The flow of one request, module by module:
//! `scene` (validated snapshot) -> `areas` (insertion areas, reference vehicles) ->
//! `features` (SIMP input, CVAE conditions; shared with dataset preparation) -> `simp` (area
//! weights and GMMs, via `gmm`, calibrated by `simp_calibration`) -> `sampler` (Algorithm 1 over the `cvae` decoders, with
//! `kinematics`) -> `api` (response), orchestrated by `predictor` and served by `server`.
//! `out_of_distribution` flags inputs outside the training data. `models` loads the manifest
//! and a model directory; SIMP and the decoders run on the `net` trait, which `tract_net`
//! implements for ONNX files (and tests with plain functions); `modelgen` writes untrained
//! models of the right shapes for tests.

pub mod api;
pub mod areas;
pub mod cancel;
pub mod cvae;
pub mod data;
pub mod error;
pub mod eval;
pub mod features;
pub mod gmm;
pub mod kinematics;
pub mod modelgen;
pub mod models;
pub mod net;
pub mod out_of_distribution;
pub mod predictor;
pub mod sampler;
pub mod scene;
pub mod server;
pub mod simp;
pub mod simp_calibration;
pub mod tract_net;

pub use error::{Error, Result};
