//! `manifest.json`, the description of a model directory: which files hold SIMP and the
//! decoders, the feature schema and condition layouts they were trained on, the served
//! calibration and the training ranges. [`Manifest::check_schema`] refuses a manifest whose
//! schema, feature names or condition layouts differ from this build's `features` module.

use crate::areas::MotionModel;
use crate::error::{Error, Result};
use crate::features::{self, SCHEMA_VERSION, SIMP_FEATURES, StateLayout};
use crate::out_of_distribution::TrainingRanges;
use crate::simp_calibration::SimpCalibration;
use crate::spread_calibration::SpreadCalibration;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// SIMP entry of the manifest.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SimpSpec {
    /// ONNX file, relative to the model directory.
    pub file: String,
    /// Input name (shape [N, n_features]).
    pub input: String,
    /// Output name (shape [N, n_areas + n_areas * n_components * 6]).
    pub output: String,
    /// Number of insertion areas (5 on a highway).
    pub n_areas: usize,
    /// Mixture components per area.
    pub n_components: usize,
}

/// Decoder entry of the manifest.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DecoderSpec {
    /// ONNX file, relative to the model directory.
    pub file: String,
    /// The one input's name: shape [N, condition_len + latent_dim], each row the condition
    /// followed by z. One input rather than two: tract splits a Concat feeding a Gemm into two
    /// matrix products and an unfused Add, which made every decoder call ~30 % slower.
    pub input: String,
    /// Action output name (shape [N, 4]).
    pub output: String,
    /// The state layout of the condition (and so how the action is read).
    pub layout: StateLayout,
    /// Names of the condition entries, as written by `features::condition_names`.
    pub condition_names: Vec<String>,
    /// Latent dimension.
    pub latent_dim: usize,
}

/// `models/manifest.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Manifest {
    /// Feature schema version the models were trained with.
    pub schema_version: u32,
    /// Human-readable model version, reported in every response and in `/metrics`.
    pub model_version: String,
    /// False for the shape-only models made by `scenecast synth-models`.
    pub trained: bool,
    /// SIMP feature names, in input order.
    pub feature_names: Vec<String>,
    /// The upper module.
    pub simp: SimpSpec,
    /// Decoders by motion-model name (`yield`, `pass`, `keep`, optionally `pass_notime`).
    pub decoders: BTreeMap<String, DecoderSpec>,
    /// Optional ablation decoders on the paper's state (`yield`, `pass`, `keep`), which the
    /// evaluation reports as the "paper state" rows; the service never serves them.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub paper_decoders: BTreeMap<String, DecoderSpec>,
    /// Optional yield and pass decoders trained on the true T, which roll out an area whose T is
    /// given (a what-if override) rather than drawn from SIMP; without them the served decoders
    /// roll those out too (docs/motion-models.md).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub given_t_decoders: BTreeMap<String, DecoderSpec>,
    /// Post-hoc calibration of SIMP fitted on real data (`scenecast calibrate`); none means
    /// the identity.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub simp_calibration: Option<CalibrationSpec<SimpCalibration>>,
    /// Post-hoc calibration of the samples' spread fitted on real data (`scenecast calibrate`);
    /// none means the samples as drawn.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spread_calibration: Option<CalibrationSpec<SpreadCalibration>>,
    /// Decoders trained with real rows, one set per fold of that real data, each without its
    /// fold's windows: the evaluation rolls out every real window with the set that did not
    /// see it. The service serves `decoders` (trained on every fold) and never loads these.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub decoder_folds: Option<DecoderFolds>,
    /// Per SIMP feature, the range of the training rows: inputs far outside it are flagged in
    /// every response (`out_of_distribution`). None: nothing is flagged.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub training_ranges: Option<TrainingRanges>,
    /// Anything else the trainer records (data summary and hash, seeds, held-out losses).
    #[serde(default, flatten)]
    pub extra: BTreeMap<String, serde_json::Value>,
}

impl Manifest {
    /// Reads and parses a manifest file.
    pub fn read(path: &Path) -> Result<Manifest> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        serde_json::from_str(&text).map_err(|e| Error::Model(format!("{}: {e}", path.display())))
    }

    /// Checks the manifest against this build's feature definitions.
    pub fn check_schema(&self) -> Result<()> {
        if self.schema_version != SCHEMA_VERSION {
            return Err(Error::Model(format!(
                "models were trained with feature schema {} but this build uses schema {}",
                self.schema_version, SCHEMA_VERSION
            )));
        }
        if self.feature_names != *SIMP_FEATURES {
            return Err(Error::Model(
                "manifest feature_names differ from this build's SIMP features".into(),
            ));
        }
        for m in MotionModel::ALL {
            match self.decoders.get(m.name()) {
                Some(d) => check_decoder(m, d, StateLayout::Lateral)?,
                None if m != MotionModel::PassNoTime => {
                    return Err(Error::Model(format!(
                        "manifest has no `{}` decoder",
                        m.name()
                    )));
                }
                None => {}
            }
        }
        if let Some(r) = &self.training_ranges {
            r.check()?;
        }
        if let Some(c) = &self.simp_calibration {
            for cal in std::iter::once(&c.served).chain(c.folds.iter().map(|f| &f.calibration)) {
                cal.check()
                    .map_err(|e| Error::Model(format!("simp_calibration: {e}")))?;
            }
        }
        if let Some(c) = &self.spread_calibration {
            for cal in std::iter::once(&c.served).chain(c.folds.iter().map(|f| &f.calibration)) {
                cal.check()
                    .map_err(|e| Error::Model(format!("spread_calibration: {e}")))?;
            }
        }
        for fold in self.decoder_folds.iter().flat_map(|f| &f.folds) {
            for m in MotionModel::ALL {
                if let Some(d) = fold.decoders.get(m.name()) {
                    check_decoder(m, d, StateLayout::Lateral)?;
                }
            }
            for m in [MotionModel::Yield, MotionModel::Pass] {
                if let Some(d) = fold.given_t_decoders.get(m.name()) {
                    check_decoder(m, d, StateLayout::Lateral)?;
                }
            }
        }
        for (name, d) in &self.paper_decoders {
            let m = MotionModel::ALL
                .into_iter()
                .find(|m| m.name() == name && *m != MotionModel::PassNoTime)
                .ok_or_else(|| Error::Model(format!("paper decoder `{name}` is not a model")))?;
            check_decoder(m, d, StateLayout::Paper)?;
        }
        for (name, d) in &self.given_t_decoders {
            let m = [MotionModel::Yield, MotionModel::Pass]
                .into_iter()
                .find(|m| m.name() == name)
                .ok_or_else(|| {
                    Error::Model(format!("given-T decoder `{name}` is not yield or pass"))
                })?;
            check_decoder(m, d, StateLayout::Lateral)?;
        }
        Ok(())
    }
}

/// A calibration fitted on real data by folds (`simp_calibration`, `spread_calibration`): the
/// served fit and one per fold.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationSpec<C> {
    /// How it was fitted (data, folds, method), for the reader.
    pub fitted_on: String,
    /// SHA-256 of the prepared data it was fitted on (`summary.json`'s `data_sha256`).
    pub data_sha256: String,
    /// The calibration the service applies, fitted on every fold.
    pub served: C,
    /// One calibration per fold, fitted on the other folds: the evaluation applies each to its
    /// own fold's sources only, so that no reported real number comes from data it was fitted on.
    pub folds: Vec<FoldCalibration<C>>,
}

/// A fold of a k-fold fit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FoldCalibration<C> {
    /// File stems of the fold's sources (the real windows), e.g. `USA_US101-3_1_T-1`.
    pub sources: Vec<String>,
    /// Fitted on every other fold.
    pub calibration: C,
}

impl<C> CalibrationSpec<C> {
    /// The entry of a k-fold run: one fit per fold of `folds` (each made without that fold),
    /// and the served fit made on every fold.
    pub fn from_fits(
        fitted_on: String,
        data_sha256: String,
        folds: &[Vec<String>],
        fold_fits: Vec<C>,
        served: C,
    ) -> Self {
        CalibrationSpec {
            fitted_on,
            data_sha256,
            served,
            folds: folds
                .iter()
                .zip(fold_fits)
                .map(|(sources, calibration)| FoldCalibration {
                    sources: sources.clone(),
                    calibration,
                })
                .collect(),
        }
    }

    /// The fold holding source `stem`, if any fold does.
    pub fn fold_of(&self, stem: &str) -> Option<usize> {
        self.folds
            .iter()
            .position(|f| f.sources.iter().any(|s| s == stem))
    }
}

/// The k-fold decoder sets of a manifest (`decoder_folds`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DecoderFolds {
    /// Which real data, folds and share of real rows, for the reader.
    pub fitted_on: String,
    /// SHA-256 of the prepared real data (`summary.json`'s `data_sha256`).
    pub data_sha256: String,
    /// One decoder set per fold.
    pub folds: Vec<DecoderFold>,
}

/// One fold's decoders, trained on the real rows of every other fold.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DecoderFold {
    /// File stems of the fold's sources (the windows these decoders never saw).
    pub sources: Vec<String>,
    /// The served decoders' counterparts, by motion-model name.
    pub decoders: BTreeMap<String, DecoderSpec>,
    /// The given-T decoders' counterparts.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub given_t_decoders: BTreeMap<String, DecoderSpec>,
    /// Anything else the trainer records per fold (its held-out losses), kept when a command
    /// rewrites the manifest.
    #[serde(default, flatten)]
    pub extra: BTreeMap<String, serde_json::Value>,
}

/// Checks one decoder entry: its layout and condition names are this build's.
fn check_decoder(m: MotionModel, d: &DecoderSpec, layout: StateLayout) -> Result<()> {
    if d.layout != layout {
        return Err(Error::Model(format!(
            "decoder `{}`: layout `{}`, expected `{}`",
            m.name(),
            d.layout.name(),
            layout.name()
        )));
    }
    if d.condition_names != features::condition_names(m, layout) {
        return Err(Error::Model(format!(
            "decoder `{}` ({}): condition_names differ from this build",
            m.name(),
            layout.name()
        )));
    }
    if d.latent_dim != features::N_LATENT {
        return Err(Error::Model(format!(
            "decoder `{}`: latent_dim {} != {}",
            m.name(),
            d.latent_dim,
            features::N_LATENT
        )));
    }
    Ok(())
}
