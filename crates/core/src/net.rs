//! What the predictor needs from a neural-network runtime, and nothing more: run `n` rows of
//! `input_width` values into `n` rows of `output_width`. SIMP and the CVAE decoders hold a
//! [`Net`]; a [`NetLoader`] makes one from a model file. The `scenecast-tract` crate
//! implements both with tract for the ONNX files of a model directory, and tests implement
//! [`Net`] with plain functions ([`RowFn`]), so the sampler and the predictor run without
//! model files and this crate without a runtime.

use crate::error::Result;
use std::fmt::Debug;
use std::path::Path;
use std::sync::Arc;

/// A runtime's way of turning one model file into a [`Net`].
pub trait NetLoader {
    /// Loads `path`, whose one input must be named `input.0` with rows of `input.1` values
    /// and whose first output must be named `output` with rows of `output_width` values.
    fn load(
        &self,
        path: &Path,
        input: (&str, usize),
        output: &str,
        output_width: usize,
    ) -> Result<Arc<dyn Net>>;
}

/// A network shared by every worker (behind an `Arc`).
pub trait Net: Send + Sync + Debug {
    /// Values per input row.
    fn input_width(&self) -> usize;
    /// Values per output row.
    fn output_width(&self) -> usize;
    /// A fresh execution session; each worker keeps one and reuses it call after call.
    fn session(&self) -> Result<Box<dyn NetSession + '_>>;
}

/// One worker's execution state of a [`Net`].
pub trait NetSession: Send {
    /// Runs `n` rows (`input` holds `n * input_width` values, row-major), writing the
    /// `n * output_width` outputs into `out`, replacing its contents: a caller running step
    /// after step reuses one buffer.
    fn run_into(&mut self, n: usize, input: &[f32], out: &mut Vec<f32>) -> Result<()>;
}

/// A [`Net`] computed row by row by a function: for tests and for runtimes without batching.
pub struct RowFn<F> {
    input_width: usize,
    output_width: usize,
    f: F,
}

impl<F> RowFn<F>
where
    F: Fn(&[f32], &mut [f32]) + Send + Sync,
{
    /// A net whose output row is `f(input row, output row)`.
    pub fn new(input_width: usize, output_width: usize, f: F) -> RowFn<F> {
        RowFn {
            input_width,
            output_width,
            f,
        }
    }
}

impl<F> Debug for RowFn<F> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "RowFn({} -> {})", self.input_width, self.output_width)
    }
}

impl<F> Net for RowFn<F>
where
    F: Fn(&[f32], &mut [f32]) + Send + Sync,
{
    fn input_width(&self) -> usize {
        self.input_width
    }

    fn output_width(&self) -> usize {
        self.output_width
    }

    fn session(&self) -> Result<Box<dyn NetSession + '_>> {
        Ok(Box::new(RowFnSession(self)))
    }
}

struct RowFnSession<'a, F>(&'a RowFn<F>);

impl<F> NetSession for RowFnSession<'_, F>
where
    F: Fn(&[f32], &mut [f32]) + Send + Sync,
{
    fn run_into(&mut self, n: usize, input: &[f32], out: &mut Vec<f32>) -> Result<()> {
        let net = self.0;
        if input.len() != n * net.input_width {
            return Err(crate::error::Error::Inference(format!(
                "{} input values for {n} rows of {}",
                input.len(),
                net.input_width
            )));
        }
        out.clear();
        out.resize(n * net.output_width, 0.0);
        for (x, y) in input
            .chunks_exact(net.input_width)
            .zip(out.chunks_exact_mut(net.output_width))
        {
            (net.f)(x, y);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn row_fn_runs_each_row_and_reuses_the_buffer() {
        let net = RowFn::new(2, 1, |x: &[f32], y: &mut [f32]| y[0] = x[0] + 10.0 * x[1]);
        let mut s = net.session().unwrap();
        let mut out = vec![99.0; 7];
        s.run_into(3, &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], &mut out)
            .unwrap();
        assert_eq!(out, [21.0, 43.0, 65.0]);
        assert!(s.run_into(2, &[1.0], &mut out).is_err());
    }
}
