//! A model directory loaded: SIMP and the decoders a runtime's [`NetLoader`] made from the
//! files its [`Manifest`] names (`scenecast-tract` for ONNX), checked against this build's
//! features first.

use crate::areas::MotionModel;
use crate::cvae::Decoder;
use crate::error::{Error, Result};
use crate::features::{SCHEMA_VERSION, SIMP_FEATURES, StateLayout};
use crate::manifest::{DecoderSpec, Manifest, SimpSpec};
use crate::net::NetLoader;
use crate::simp::Simp;
use crate::simp_calibration::SimpCalibration;
use crate::spread_calibration::SpreadCalibration;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Everything the predictor needs: SIMP and the decoders, with the manifest they came from.
/// Cloning is cheap: the optimised graphs are shared.
#[derive(Debug, Clone)]
pub struct ModelSet {
    /// The manifest.
    pub manifest: Manifest,
    /// Where the models were read from.
    pub dir: PathBuf,
    /// Upper module.
    pub simp: Simp,
    /// Lower-module decoders; `pass_notime` only if the directory has it.
    pub decoders: BTreeMap<MotionModel, Decoder>,
    /// Ablation decoders on the paper's state, if the directory has them.
    pub paper_decoders: BTreeMap<MotionModel, Decoder>,
    /// Yield and pass decoders for a given T, if the directory has them.
    pub given_t_decoders: BTreeMap<MotionModel, Decoder>,
    /// The samples' spread calibration, if the manifest has one (the served fit).
    pub spread: Option<SpreadCalibration>,
}

impl ModelSet {
    /// Loads every model in `dir` with `loader`, checking the manifest first.
    pub fn load(dir: &Path, loader: &dyn NetLoader) -> Result<ModelSet> {
        let manifest = Manifest::read(&dir.join("manifest.json"))?;
        manifest.check_schema()?;
        let calibration = manifest
            .simp_calibration
            .as_ref()
            .map(|c| c.served.clone())
            .unwrap_or_default();
        let simp = Simp::load(dir, &manifest.simp, calibration, loader)?;
        let load = |specs| load_decoders(dir, specs, loader);
        let decoders = load(&manifest.decoders)?;
        let paper_decoders = load(&manifest.paper_decoders)?;
        let given_t_decoders = load(&manifest.given_t_decoders)?;
        let spread = manifest
            .spread_calibration
            .as_ref()
            .map(|c| c.served.clone());
        Ok(ModelSet {
            manifest,
            dir: dir.to_path_buf(),
            simp,
            decoders,
            paper_decoders,
            given_t_decoders,
            spread,
        })
    }

    /// Models from networks already made (another runtime, or functions in tests): a manifest
    /// of this build's schema, named `model_version`, with no calibration, training ranges or
    /// ablation decoders.
    pub fn from_nets(
        model_version: &str,
        simp: Simp,
        decoders: BTreeMap<MotionModel, Decoder>,
    ) -> ModelSet {
        let manifest = Manifest {
            schema_version: SCHEMA_VERSION,
            model_version: model_version.into(),
            trained: false,
            feature_names: SIMP_FEATURES.iter().map(|s| s.to_string()).collect(),
            simp: SimpSpec {
                file: String::new(),
                input: String::new(),
                output: String::new(),
                n_areas: crate::areas::N_AREAS,
                n_components: simp.n_components(),
            },
            decoders: BTreeMap::new(),
            paper_decoders: BTreeMap::new(),
            given_t_decoders: BTreeMap::new(),
            simp_calibration: None,
            spread_calibration: None,
            decoder_folds: None,
            training_ranges: None,
            extra: BTreeMap::new(),
        };
        ModelSet {
            manifest,
            dir: PathBuf::new(),
            simp,
            decoders,
            paper_decoders: BTreeMap::new(),
            given_t_decoders: BTreeMap::new(),
            spread: None,
        }
    }

    /// One model set per fold of the manifest's `decoder_folds` (none without them): these
    /// models with that fold's decoders and given-T decoders in place of the served ones.
    pub fn decoder_fold_sets(&self, loader: &dyn NetLoader) -> Result<Vec<ModelSet>> {
        let Some(folds) = &self.manifest.decoder_folds else {
            return Ok(vec![]);
        };
        folds
            .folds
            .iter()
            .map(|f| {
                Ok(ModelSet {
                    decoders: load_decoders(&self.dir, &f.decoders, loader)?,
                    given_t_decoders: load_decoders(&self.dir, &f.given_t_decoders, loader)?,
                    ..self.clone()
                })
            })
            .collect()
    }

    /// The same models with the samples' spread under another calibration (none: as drawn).
    pub fn with_spread_calibration(&self, spread: Option<SpreadCalibration>) -> ModelSet {
        ModelSet {
            spread,
            ..self.clone()
        }
    }

    /// The same models with SIMP served under another calibration.
    pub fn with_simp_calibration(&self, calibration: SimpCalibration) -> ModelSet {
        ModelSet {
            simp: self.simp.with_calibration(calibration),
            ..self.clone()
        }
    }

    /// The served decoder of a motion model.
    pub fn decoder(&self, m: MotionModel) -> Result<&Decoder> {
        self.decoder_in(m, StateLayout::Lateral)
    }

    /// The decoder that rolls out an area of motion model `m` whose T is given (`given_t`, a
    /// what-if override) or drawn from SIMP: the given-T decoder where there is one.
    pub fn decoder_for(&self, m: MotionModel, given_t: bool) -> Result<&Decoder> {
        match self.given_t_decoders.get(&m) {
            Some(d) if given_t => Ok(d),
            _ => self.decoder(m),
        }
    }

    /// The decoder of a motion model in a layout (the paper layout only for the ablation).
    pub fn decoder_in(&self, m: MotionModel, layout: StateLayout) -> Result<&Decoder> {
        let set = match layout {
            StateLayout::Lateral => &self.decoders,
            StateLayout::Paper => &self.paper_decoders,
        };
        set.get(&m).ok_or_else(|| {
            Error::Model(format!(
                "no `{}` decoder loaded for the {} state",
                m.name(),
                layout.name()
            ))
        })
    }
}

/// The decoders `specs` names, read from `dir`, by motion model.
fn load_decoders(
    dir: &Path,
    specs: &BTreeMap<String, DecoderSpec>,
    loader: &dyn NetLoader,
) -> Result<BTreeMap<MotionModel, Decoder>> {
    let mut out = BTreeMap::new();
    for m in MotionModel::ALL {
        if let Some(spec) = specs.get(m.name()) {
            out.insert(m, Decoder::load(dir, m, spec, loader)?);
        }
    }
    Ok(out)
}
