//! The lower module's motion models (paper Section II-B): CVAE decoders for yield, pass, keep
//! and the pass-without-time ablation. The service runs only the decoder: it draws
//! z ~ N(0, I) itself and feeds the condition (s_t, o_t, T_j) built by `features`, in the
//! decoder's [`StateLayout`].

use crate::areas::MotionModel;
use crate::error::{Error, Result};
use crate::features::{self, ActionKind, N_ACTION, N_LATENT, StateLayout};
use crate::models::{DecoderSpec, OnnxModel};
use std::path::Path;
use tract_onnx::prelude::TypedSimpleState;

/// A loaded decoder.
#[derive(Debug, Clone)]
pub struct Decoder {
    model: OnnxModel,
    kind: MotionModel,
    layout: StateLayout,
    cond_len: usize,
}

impl Decoder {
    /// Loads the decoder of motion model `kind` as the manifest describes it.
    pub fn load(dir: &Path, kind: MotionModel, spec: &DecoderSpec) -> Result<Decoder> {
        let cond_len = features::condition_len(kind, spec.layout);
        if spec.latent_dim != N_LATENT {
            return Err(Error::Model(format!(
                "{}: latent_dim {} != {N_LATENT}",
                kind.name(),
                spec.latent_dim
            )));
        }
        let model = OnnxModel::load(
            &dir.join(&spec.file),
            (&spec.input, cond_len + N_LATENT),
            &spec.output,
            N_ACTION,
        )?;
        Ok(Decoder {
            model,
            kind,
            layout: spec.layout,
            cond_len,
        })
    }

    /// The motion model this decoder implements.
    pub fn kind(&self) -> MotionModel {
        self.kind
    }

    /// The state layout of its condition.
    pub fn layout(&self) -> StateLayout {
        self.layout
    }

    /// How its actions move a vehicle laterally.
    pub fn action_kind(&self) -> ActionKind {
        self.layout.action_kind()
    }

    /// Length of the condition part of an input row.
    pub fn cond_len(&self) -> usize {
        self.cond_len
    }

    /// Length of an input row: the condition, then z.
    pub fn row_len(&self) -> usize {
        self.cond_len + N_LATENT
    }

    /// A reusable session (one tract state) for a worker.
    pub fn session(&self) -> Result<DecoderSession<'_>> {
        Ok(DecoderSession {
            decoder: self,
            state: self.model.state()?,
        })
    }
}

/// One worker's handle on a decoder: owns a tract state.
pub struct DecoderSession<'a> {
    decoder: &'a Decoder,
    state: TypedSimpleState,
}

impl DecoderSession<'_> {
    /// Decodes `n` actions from `n` input rows of [`Decoder::row_len`] values (row-major:
    /// condition, then z) into `actions`, a buffer the caller reuses step after step.
    pub fn decode_into(&mut self, n: usize, rows: &[f32], actions: &mut Vec<f32>) -> Result<()> {
        self.decoder
            .model
            .run_into(&mut self.state, n, rows, actions)
    }
}
