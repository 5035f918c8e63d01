//! scenecast-tract: the tract implementation of scenecast-core's [`Net`]. An ONNX file is
//! loaded, checked against the manifest's names and widths, optimised once and shared by every
//! worker, each with its own state; [`load_models`] loads a whole model directory this way.
//! `modelgen` writes untrained ONNX models of the right shapes (tests, benchmarks).

pub mod modelgen;

use scenecast_core::error::{Error, Result};
use scenecast_core::models::ModelSet;
use scenecast_core::net::{Net, NetLoader, NetSession};
use std::path::Path;
use std::sync::Arc;
use tract_onnx::prelude::*;

/// The ONNX runtime as a [`NetLoader`].
#[derive(Debug, Clone, Copy, Default)]
pub struct Tract;

impl NetLoader for Tract {
    fn load(
        &self,
        path: &Path,
        input: (&str, usize),
        output: &str,
        output_width: usize,
    ) -> Result<Arc<dyn Net>> {
        Ok(Arc::new(OnnxNet::load(path, input, output, output_width)?))
    }
}

/// Loads and optimises every model of the directory `dir` (manifest checked first).
pub fn load_models(dir: &Path) -> Result<ModelSet> {
    ModelSet::load(dir, &Tract)
}

/// A tract failure during a call, as the crate's error.
fn inference(e: TractError) -> Error {
    Error::Inference(format!("{e:#}"))
}

/// Clears the upper halves of the vector registers, which tract's AVX-512 kernels leave dirty.
/// Until they are cleared every legacy-SSE instruction that follows pays for the mixed state:
/// measured here, the sampler's final-state check (a few `exp` per trajectory) ran 8 times
/// slower straight after a decoder call.
fn clear_upper_vector_state() {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx") {
            // SAFETY: the CPU has AVX, checked just above.
            unsafe { zeroupper() }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
unsafe fn zeroupper() {
    std::arch::x86_64::_mm256_zeroupper();
}

/// A loaded, optimised ONNX graph; shared by all workers.
#[derive(Debug, Clone)]
pub struct OnnxNet {
    plan: Arc<TypedSimplePlan>,
    input_width: usize,
    output_width: usize,
}

impl OnnxNet {
    /// Loads `path`, checking its one input is `input` of shape `[N, input_width]` and its first
    /// output is `output` with `output_width` columns for any batch size.
    pub fn load(
        path: &Path,
        (input, input_width): (&str, usize),
        output: &str,
        output_width: usize,
    ) -> Result<OnnxNet> {
        let shown = path.display().to_string();
        let err = |e: TractError| Error::Model(format!("{shown}: {e:#}"));
        let mut model = tract_onnx::onnx().model_for_path(path).map_err(err)?;
        let batch = model.symbols.sym("N");
        let in_names: Vec<String> = model
            .input_outlets()
            .map_err(err)?
            .iter()
            .map(|o| model.node(o.node).name.clone())
            .collect();
        if in_names != [input] {
            return Err(Error::Model(format!(
                "{shown}: inputs are {in_names:?}, the manifest says [\"{input}\"]"
            )));
        }
        model
            .set_input_fact(
                0,
                InferenceFact::dt_shape(
                    f32::datum_type(),
                    tvec![batch.to_dim(), input_width.to_dim()],
                ),
            )
            .map_err(err)?;
        let out_names: Vec<String> = model
            .output_outlets()
            .map_err(err)?
            .iter()
            // Outputs are named by their ONNX tensor names (the outlet labels), not their nodes.
            .map(|o| {
                model
                    .outlet_label(*o)
                    .map(str::to_string)
                    .unwrap_or_else(|| model.node(o.node).name.clone())
            })
            .collect();
        if out_names.first().map(|s| s.as_str()) != Some(output) {
            return Err(Error::Model(format!(
                "{shown}: outputs are {out_names:?}, the manifest says `{output}`"
            )));
        }
        let typed = model.into_optimized().map_err(err)?;
        let fact = typed.output_fact(0).map_err(err)?.clone();
        let dims: Vec<String> = fact.shape.iter().map(|d| d.to_string()).collect();
        if fact.shape.len() != 2 || fact.shape[1] != output_width.to_dim() {
            return Err(Error::Model(format!(
                "{shown}: output shape {dims:?}, expected [N, {output_width}]"
            )));
        }
        let plan = typed.into_runnable().map_err(err)?;
        Ok(OnnxNet {
            plan,
            input_width,
            output_width,
        })
    }
}

impl Net for OnnxNet {
    fn input_width(&self) -> usize {
        self.input_width
    }

    fn output_width(&self) -> usize {
        self.output_width
    }

    fn session(&self) -> Result<Box<dyn NetSession + '_>> {
        Ok(Box::new(TractSession {
            net: self,
            state: self.plan.spawn().map_err(inference)?,
        }))
    }
}

/// One worker's tract state of an [`OnnxNet`].
struct TractSession<'a> {
    net: &'a OnnxNet,
    state: TypedSimpleState,
}

impl NetSession for TractSession<'_> {
    fn run_into(&mut self, n: usize, input: &[f32], out: &mut Vec<f32>) -> Result<()> {
        let (iw, ow) = (self.net.input_width, self.net.output_width);
        if input.len() != n * iw {
            return Err(Error::Inference(format!(
                "{} input values for {n} rows of {iw}",
                input.len()
            )));
        }
        let tensor = Tensor::from_shape(&[n, iw], input).map_err(inference)?;
        let result = self.state.run(tvec![tensor.into()]).map_err(inference)?;
        clear_upper_vector_state();
        let plain = result[0].try_as_plain_ram().map_err(inference)?;
        let view = plain.as_slice::<f32>().map_err(inference)?;
        if view.len() != n * ow {
            return Err(Error::Inference(format!(
                "output has {} values, expected {}",
                view.len(),
                n * ow
            )));
        }
        out.clear();
        out.extend_from_slice(view);
        Ok(())
    }
}
