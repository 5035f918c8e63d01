//! scenecast-core: probabilistic traffic scene prediction (Hu, Zhan, Tomizuka, ITSC 2018)
//! without a runtime. It knows no ONNX engine, async runtime, HTTP stack or plotting library;
//! SIMP and the decoders run on the [`net::Net`] trait.
//!
//! The flow of one request, module by module:
//! `scene` (validated snapshot) -> `areas` (insertion areas, reference vehicles) ->
//! `features` (SIMP input, CVAE conditions; shared with dataset preparation) -> `simp` (area
//! weights and GMMs, via `gmm`, calibrated by `simp_calibration`) -> `sampler` (Algorithm 1
//! over the `cvae` decoders, with `kinematics`; the samples' spread calibrated by
//! `spread_calibration`) -> `api` (response), orchestrated by
//! `predictor`. A planner's questions ride on the same flow: `ego_plan` (the ego's candidate
//! plans, which the sampler follows for the ego), `what_if` (forced models, fixed T, chosen
//! areas or weights) and `ekf` (a vehicle's history -> its state, the data path's forward
//! filter). `out_of_distribution` flags inputs outside the training data, `cancel` stops
//! work whose client is gone, `reference_line` is a road's polyline and the (arc length, offset)
//! frame it defines, `models` reads the manifest and loads a model directory through
//! a [`net::NetLoader`]. Every failure is an [`Error`].

pub mod api;
pub mod areas;
pub mod cancel;
pub mod cvae;
pub mod ego_plan;
pub mod ekf;
pub mod error;
pub mod features;
pub mod gmm;
pub mod kinematics;
pub mod manifest;
pub mod models;
pub mod net;
pub mod out_of_distribution;
pub mod predictor;
pub mod reference_line;
pub mod sampler;
pub mod scene;
pub mod simp;
pub mod simp_calibration;
pub mod spread_calibration;
pub mod what_if;

pub use error::{Error, Result};
