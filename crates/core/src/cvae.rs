//! The lower module's motion models (paper Section II-B): CVAE decoders for yield, pass, keep
//! and the pass-without-time ablation. The service runs only the decoder: it draws
//! z ~ N(0, I) itself and feeds the condition (s_t, o_t, T_j) built by `features`, in the
//! decoder's [`StateLayout`].

use crate::areas::MotionModel;
use crate::error::{Error, Result};
use crate::features::{self, ActionKind, N_ACTION, N_LATENT, StateLayout};
use crate::manifest::DecoderSpec;
use crate::net::{Net, NetLoader, NetSession};
use std::path::Path;
use std::sync::Arc;

/// A loaded decoder.
#[derive(Debug, Clone)]
pub struct Decoder {
    net: Arc<dyn Net>,
    kind: MotionModel,
    layout: StateLayout,
    cond_len: usize,
}

impl Decoder {
    /// Loads the decoder of motion model `kind` as the manifest describes it.
    pub fn load(
        dir: &Path,
        kind: MotionModel,
        spec: &DecoderSpec,
        loader: &dyn NetLoader,
    ) -> Result<Decoder> {
        let cond_len = features::condition_len(kind, spec.layout);
        if spec.latent_dim != N_LATENT {
            return Err(Error::Model(format!(
                "{}: latent_dim {} != {N_LATENT}",
                kind.name(),
                spec.latent_dim
            )));
        }
        let net = loader.load(
            &dir.join(&spec.file),
            (&spec.input, cond_len + N_LATENT),
            &spec.output,
            N_ACTION,
        )?;
        Decoder::new(kind, spec.layout, net)
    }

    /// The decoder of motion model `kind` in `layout` computed by `net`, whose rows must be the
    /// condition of that layout followed by z, and whose output rows are actions.
    pub fn new(kind: MotionModel, layout: StateLayout, net: Arc<dyn Net>) -> Result<Decoder> {
        let cond_len = features::condition_len(kind, layout);
        if net.input_width() != cond_len + N_LATENT || net.output_width() != N_ACTION {
            return Err(Error::Model(format!(
                "{}: a net of {} -> {} values, expected {} -> {N_ACTION}",
                kind.name(),
                net.input_width(),
                net.output_width(),
                cond_len + N_LATENT
            )));
        }
        Ok(Decoder {
            net,
            kind,
            layout,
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

    /// A reusable session (one runtime state) for a worker.
    pub fn session(&self) -> Result<DecoderSession<'_>> {
        Ok(DecoderSession {
            session: self.net.session()?,
        })
    }
}

/// One worker's handle on a decoder: owns a runtime state.
pub struct DecoderSession<'a> {
    session: Box<dyn NetSession + 'a>,
}

impl DecoderSession<'_> {
    /// Decodes `n` actions from `n` input rows of [`Decoder::row_len`] values (row-major:
    /// condition, then z) into `actions`, a buffer the caller reuses step after step.
    pub fn decode_into(&mut self, n: usize, rows: &[f32], actions: &mut Vec<f32>) -> Result<()> {
        self.session.run_into(n, rows, actions)
    }
}
