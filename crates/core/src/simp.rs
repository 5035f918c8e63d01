//! The upper module: SIMP (paper Section II-A). One ONNX call per request gives, for every
//! target, the area weights and a 2-D GMM over [y_s, y_t] per area.
//!
//! Output layout of the ONNX graph (row per target): `n_areas` weight logits, then per area
//! `n_components` x (alpha logit, mu_s, mu_t, ln sigma_s, ln sigma_t, pre-tanh rho), all in raw
//! units (metres, seconds). Weights are a softmax over the areas that exist; the mask is applied
//! here, exactly as in the training loss. The manifest's post-hoc calibration
//! (`simp_calibration`) is applied to every output.

use crate::areas::N_AREAS;
use crate::error::{Error, Result};
use crate::features::N_SIMP_FEATURES;
use crate::gmm::{Gmm2, RAW_PER_COMPONENT};
use crate::manifest::SimpSpec;
use crate::net::{Net, NetLoader};
pub use crate::simp_calibration::SimpOutput;
use crate::simp_calibration::{RawSimp, SimpCalibration};
use std::path::Path;
use std::sync::Arc;

/// Values per SIMP output row with `n_components` components per area.
pub fn output_width(n_components: usize) -> usize {
    N_AREAS + N_AREAS * n_components * RAW_PER_COMPONENT
}

/// The loaded SIMP network and the calibration it is served with.
#[derive(Debug, Clone)]
pub struct Simp {
    net: Arc<dyn Net>,
    n_components: usize,
    calibration: SimpCalibration,
}

impl Simp {
    /// Loads the SIMP graph described by `spec`, served with `calibration`.
    pub fn load(
        dir: &Path,
        spec: &SimpSpec,
        calibration: SimpCalibration,
        loader: &dyn NetLoader,
    ) -> Result<Simp> {
        if spec.n_areas != N_AREAS {
            return Err(Error::Model(format!(
                "SIMP has {} areas, this build expects {N_AREAS}",
                spec.n_areas
            )));
        }
        let net = loader.load(
            &dir.join(&spec.file),
            (&spec.input, N_SIMP_FEATURES),
            &spec.output,
            output_width(spec.n_components),
        )?;
        Simp::new(net, spec.n_components, calibration)
    }

    /// SIMP computed by `net` (rows of the SIMP features in, the layout above out), with
    /// `n_components` mixture components per area.
    pub fn new(
        net: Arc<dyn Net>,
        n_components: usize,
        calibration: SimpCalibration,
    ) -> Result<Simp> {
        if net.input_width() != N_SIMP_FEATURES || net.output_width() != output_width(n_components)
        {
            return Err(Error::Model(format!(
                "SIMP: a net of {} -> {} values, expected {N_SIMP_FEATURES} -> {}",
                net.input_width(),
                net.output_width(),
                output_width(n_components)
            )));
        }
        Ok(Simp {
            net,
            n_components,
            calibration,
        })
    }

    /// The same network served with another calibration (the evaluation's held-out folds).
    pub fn with_calibration(&self, calibration: SimpCalibration) -> Simp {
        Simp {
            calibration,
            ..self.clone()
        }
    }

    /// The calibration this network is served with.
    pub fn calibration(&self) -> &SimpCalibration {
        &self.calibration
    }

    /// Mixture components per area.
    pub fn n_components(&self) -> usize {
        self.n_components
    }

    /// Raw network output for a batch of feature rows (used by the golden-pair test).
    pub fn run_raw(&self, features: &[[f32; N_SIMP_FEATURES]]) -> Result<Vec<f32>> {
        let flat: Vec<f32> = features.iter().flatten().copied().collect();
        let mut out = Vec::new();
        self.net
            .session()?
            .run_into(features.len(), &flat, &mut out)?;
        Ok(out)
    }

    /// Runs SIMP on a batch of targets; `masks[i][a]` says whether area `a` exists for target `i`.
    pub fn predict(
        &self,
        features: &[[f32; N_SIMP_FEATURES]],
        masks: &[[bool; N_AREAS]],
    ) -> Result<Vec<SimpOutput>> {
        Ok(self
            .predict_raw(features)?
            .into_iter()
            .zip(masks)
            .map(|(raw, mask)| self.calibration.apply(raw, mask))
            .collect())
    }

    /// SIMP's output before calibration and masking (what a calibration is fitted on).
    pub fn predict_raw(&self, features: &[[f32; N_SIMP_FEATURES]]) -> Result<Vec<RawSimp>> {
        if features.is_empty() {
            return Ok(vec![]);
        }
        let raw = self.run_raw(features)?;
        let width = self.net.output_width();
        let per_area = self.n_components * RAW_PER_COMPONENT;
        Ok(raw
            .chunks_exact(width)
            .zip(features)
            .map(|(row, x)| RawSimp {
                features: *x,
                logits: std::array::from_fn(|a| row[a] as f64),
                gmms: (0..N_AREAS)
                    .map(|a| {
                        Gmm2::from_raw(&row[N_AREAS + a * per_area..N_AREAS + (a + 1) * per_area])
                    })
                    .collect(),
            })
            .collect())
    }
}
