//! Writes small ONNX models of the right shapes with seeded random weights, and a manifest for
//! them: what the service's tests and benchmarks run on, independent of training. The graphs
//! have the same structure the trainer exports (input normalisation inside the graph, tanh MLPs,
//! raw-unit outputs), written directly as ONNX protobuf so no Python is needed.
//!
//! These models are *untrained*: their manifest says `"trained": false`.

use prost::Message;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use scenecast_core::areas::{Area, MotionModel, N_AREAS};
use scenecast_core::error::{Error, Result};
use scenecast_core::features::{
    self, ActionKind, N_ACTION, N_LATENT, N_SIMP_FEATURES, SCHEMA_VERSION, SIMP_FEATURES,
    StateLayout,
};
use scenecast_core::gmm::RAW_PER_COMPONENT;
use scenecast_core::manifest::{DecoderSpec, Manifest, SimpSpec};
use std::collections::BTreeMap;
use std::path::Path;
use tract_onnx::pb;

/// Sizes of the generated networks.
#[derive(Debug, Clone, Copy)]
pub struct GenSpec {
    /// SIMP hidden width (the paper: 400).
    pub simp_hidden: usize,
    /// Decoder hidden width (the paper: 128).
    pub decoder_hidden: usize,
    /// Mixture components per area.
    pub n_components: usize,
    /// Weight seed.
    pub seed: u64,
}

impl Default for GenSpec {
    fn default() -> Self {
        GenSpec {
            simp_hidden: 400,
            decoder_hidden: 128,
            n_components: 3,
            seed: 1,
        }
    }
}

const FLOAT: i32 = 1;

fn tensor(name: &str, dims: &[usize], data: Vec<f32>) -> pb::TensorProto {
    pb::TensorProto {
        name: name.into(),
        dims: dims.iter().map(|&d| d as i64).collect(),
        data_type: FLOAT,
        float_data: data,
        ..Default::default()
    }
}

fn value_info(name: &str, width: usize) -> pb::ValueInfoProto {
    use pb::tensor_shape_proto::{Dimension, dimension::Value};
    pb::ValueInfoProto {
        name: name.into(),
        r#type: Some(pb::TypeProto {
            value: Some(pb::type_proto::Value::TensorType(pb::type_proto::Tensor {
                elem_type: FLOAT,
                shape: Some(pb::TensorShapeProto {
                    dim: vec![
                        Dimension {
                            value: Some(Value::DimParam("N".into())),
                            ..Default::default()
                        },
                        Dimension {
                            value: Some(Value::DimValue(width as i64)),
                            ..Default::default()
                        },
                    ],
                }),
            })),
            ..Default::default()
        }),
        ..Default::default()
    }
}

fn node(op: &str, inputs: &[&str], output: &str, attrs: Vec<pb::AttributeProto>) -> pb::NodeProto {
    pb::NodeProto {
        op_type: op.into(),
        name: output.into(),
        input: inputs.iter().map(|s| s.to_string()).collect(),
        output: vec![output.into()],
        attribute: attrs,
        ..Default::default()
    }
}

/// A graph under construction: nodes, initializers, and a name counter.
struct Builder {
    nodes: Vec<pb::NodeProto>,
    inits: Vec<pb::TensorProto>,
    rng: ChaCha8Rng,
}

impl Builder {
    fn constant(&mut self, name: &str, dims: &[usize], data: Vec<f32>) -> String {
        self.inits.push(tensor(name, dims, data));
        name.to_string()
    }

    /// Dense layer: x [N, i] @ W [i, o] + b, with uniform Glorot weights times `gain`.
    fn dense(
        &mut self,
        x: &str,
        name: &str,
        i: usize,
        o: usize,
        gain: f32,
        bias: Vec<f32>,
    ) -> String {
        let bound = gain * (6.0 / (i + o) as f32).sqrt();
        let w: Vec<f32> = (0..i * o)
            .map(|_| self.rng.random_range(-bound..bound))
            .collect();
        let wn = self.constant(&format!("{name}.weight"), &[i, o], w);
        let bn = self.constant(&format!("{name}.bias"), &[o], bias);
        self.nodes.push(node("Gemm", &[x, &wn, &bn], name, vec![]));
        name.to_string()
    }

    fn op(&mut self, op: &str, inputs: &[&str], out: &str) -> String {
        self.nodes.push(node(op, inputs, out, vec![]));
        out.to_string()
    }

    fn normalise(&mut self, x: &str, prefix: &str, mean: Vec<f32>, std: Vec<f32>) -> String {
        let w = mean.len();
        let m = self.constant(&format!("{prefix}.mean"), &[w], mean);
        let s = self.constant(&format!("{prefix}.std"), &[w], std);
        let c = self.op("Sub", &[x, &m], &format!("{prefix}.centred"));
        self.op("Div", &[&c, &s], &format!("{prefix}.normalised"))
    }

    fn finish(
        self,
        name: &str,
        inputs: Vec<pb::ValueInfoProto>,
        output: pb::ValueInfoProto,
    ) -> Vec<u8> {
        let model = pb::ModelProto {
            ir_version: 8,
            producer_name: "scenecast-modelgen".into(),
            opset_import: vec![pb::OperatorSetIdProto {
                domain: String::new(),
                version: 17,
            }],
            graph: Some(pb::GraphProto {
                name: name.into(),
                node: self.nodes,
                initializer: self.inits,
                input: inputs,
                output: vec![output],
                ..Default::default()
            }),
            ..Default::default()
        };
        model.encode_to_vec()
    }
}

/// Plausible feature scales so that raw inputs come out near unit scale after normalisation.
fn simp_norm() -> (Vec<f32>, Vec<f32>) {
    SIMP_FEATURES
        .iter()
        .map(|n| match n.as_str() {
            "ego_speed" => (15.0, 8.0),
            s if s.ends_with("_mark") && s.contains("time") => (9.0, 2.5),
            s if s.ends_with("_mark") => (1.8, 0.5),
            s if s.ends_with("_dy") => (0.0, 40.0),
            s if s.ends_with("_dx") => (0.0, 3.5),
            s if s.ends_with("_dv") => (0.0, 3.0),
            s if s.ends_with("present") || s.ends_with("exists") => (0.5, 0.5),
            _ => (0.0, 1.0),
        })
        .unzip()
}

/// SIMP: normalise -> 3 x (dense 400, tanh) -> dense head in raw units.
fn simp_model(spec: &GenSpec) -> Vec<u8> {
    let mut b = Builder {
        nodes: vec![],
        inits: vec![],
        rng: ChaCha8Rng::seed_from_u64(spec.seed),
    };
    let (mean, std) = simp_norm();
    let mut x = b.normalise("features", "input", mean, std);
    let mut width = N_SIMP_FEATURES;
    for l in 0..3 {
        let d = b.dense(
            &x,
            &format!("hidden{l}"),
            width,
            spec.simp_hidden,
            1.0,
            vec![0.0; spec.simp_hidden],
        );
        x = b.op("Tanh", &[&d], &format!("hidden{l}.tanh"));
        width = spec.simp_hidden;
    }
    // Output biases put the untrained mixtures where real ones live: TTLC around 2-3 s, y_s
    // behind the reference for yield and keep, ahead for pass.
    let mut bias = vec![0.0f32; N_AREAS];
    for area in Area::ALL {
        for m in 0..spec.n_components {
            let ys = match area.model() {
                MotionModel::Yield => -8.0,
                MotionModel::Keep => -30.0,
                _ => 8.0,
            };
            bias.extend_from_slice(&[
                0.0,
                ys,
                2.0 + m as f32 * 0.5,
                (6.0f32).ln(),
                (0.8f32).ln(),
                0.0,
            ]);
        }
    }
    let out_w = N_AREAS + N_AREAS * spec.n_components * RAW_PER_COMPONENT;
    b.dense(&x, "simp_out", width, out_w, 0.1, bias);
    b.finish(
        "simp",
        vec![value_info("features", N_SIMP_FEATURES)],
        value_info("simp_out", out_w),
    )
}

/// Decoder: [condition, z] normalised -> 2 x (dense 128, tanh) -> dense -> action scale.
fn decoder_model(spec: &GenSpec, kind: MotionModel, layout: StateLayout, seed: u64) -> Vec<u8> {
    let mut b = Builder {
        nodes: vec![],
        inits: vec![],
        rng: ChaCha8Rng::seed_from_u64(seed),
    };
    let names = features::condition_names(kind, layout);
    let (mut mean, mut std): (Vec<f32>, Vec<f32>) = names
        .iter()
        .map(|n| match n.as_str() {
            "v_pred" | "v_ref" => (15.0, 8.0),
            "dx_ref_pred" => (0.0, 3.5),
            "t_remaining" => (2.0, 1.2),
            "vx_pred" | "vx_ref" | "ref_from_lane_centre" => (0.0, 0.5),
            "pred_to_lane_centre" => (0.0, 1.5),
            "pred_to_mark" => (1.5, 1.5),
            s if s.ends_with("_dy") || s == "dy_ref_pred" => (0.0, 40.0),
            s if s.ends_with("_dv") => (0.0, 3.0),
            _ => (0.5, 0.5),
        })
        .unzip();
    // One input row: the condition, then z (which is already standard normal).
    mean.extend([0.0; N_LATENT]);
    std.extend([1.0; N_LATENT]);
    let c = b.normalise("cond_z", "cond_z", mean, std);
    let mut x = c.clone();
    let mut width = names.len() + N_LATENT;
    for l in 0..2 {
        let d = b.dense(
            &x,
            &format!("dec{l}"),
            width,
            spec.decoder_hidden,
            1.0,
            vec![0.0; spec.decoder_hidden],
        );
        x = b.op("Tanh", &[&d], &format!("dec{l}.tanh"));
        width = spec.decoder_hidden;
    }
    let raw = b.dense(&x, "dec_out", width, N_ACTION, 0.5, vec![0.0; N_ACTION]);
    // Per-step action scale: lateral moves of centimetres (or lateral speed changes of a few
    // cm/s), speed changes of a few cm/s.
    let scale = match (kind, layout.action_kind()) {
        (MotionModel::Keep, _) => [0.01, 0.05, 0.01, 0.05],
        (_, ActionKind::Displacement) => [0.03, 0.08, 0.01, 0.08],
        (_, ActionKind::LateralVelocityChange) => [0.02, 0.08, 0.01, 0.08],
    };
    let s = b.constant("action.scale", &[N_ACTION], scale.to_vec());
    let scaled = b.op("Mul", &[&raw, &s], "action.scaled");
    // A fixed linear path from the normalised condition steers the vehicles, so untrained
    // roll-outs still go the right way without piling up redraws.
    let row = names.len() + N_LATENT;
    let mut skip = vec![0.0f32; row * N_ACTION];
    let index = |n: &str| names.iter().position(|m| m == n);
    match layout.action_kind() {
        // Paper: the lane-changing models drift P towards the target side (x_ref - x_pred).
        ActionKind::Displacement => {
            if let (false, Some(i)) = (kind == MotionModel::Keep, index("dx_ref_pred")) {
                skip[i * N_ACTION] = 0.05;
            }
        }
        // Lateral: a critically damped pull of each vehicle's lateral speed towards its lane
        // centre (omega = 0.8 rad/s: dvx = dt (omega^2 e - 2 omega vx), within the default
        // lateral-acceleration limit for a whole lane), in normalised units
        // (pred_to_lane_centre / 1.5, ref_from_lane_centre / 0.5, vx / 0.5).
        ActionKind::LateralVelocityChange => {
            for (name, out, gain) in [
                ("pred_to_lane_centre", 0, 0.064 * 1.5),
                ("vx_pred", 0, -0.16 * 0.5),
                ("ref_from_lane_centre", 2, -0.064 * 0.5),
                ("vx_ref", 2, -0.16 * 0.5),
            ] {
                if let Some(i) = index(name) {
                    skip[i * N_ACTION + out] = gain as f32;
                }
            }
        }
    }
    let w = b.constant("skip.weight", &[row, N_ACTION], skip);
    let zero = b.constant("skip.bias", &[N_ACTION], vec![0.0; N_ACTION]);
    b.nodes.push(node("Gemm", &[&c, &w, &zero], "skip", vec![]));
    b.op("Add", &[&scaled, "skip"], "action");
    b.finish(
        &format!("{}_{}", kind.name(), layout.name()),
        vec![value_info("cond_z", names.len() + N_LATENT)],
        value_info("action", N_ACTION),
    )
}

/// Writes SIMP, the four decoders and `manifest.json` into `dir`.
pub fn write_models(dir: &Path, spec: &GenSpec) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let write = |name: &str, bytes: Vec<u8>| {
        let p = dir.join(name);
        std::fs::write(&p, bytes).map_err(|e| Error::io(&p, e))
    };
    write("simp.onnx", simp_model(spec))?;
    let mut decoders = BTreeMap::new();
    let mut paper_decoders = BTreeMap::new();
    for (i, kind) in MotionModel::ALL.into_iter().enumerate() {
        for layout in [StateLayout::Lateral, StateLayout::Paper] {
            let (set, file) = match layout {
                StateLayout::Lateral => (&mut decoders, format!("{}_decoder.onnx", kind.name())),
                StateLayout::Paper if kind == MotionModel::PassNoTime => continue,
                StateLayout::Paper => (
                    &mut paper_decoders,
                    format!("{}_paper_decoder.onnx", kind.name()),
                ),
            };
            let seed = spec.seed.wrapping_add(1 + i as u64 + 10 * layout as u64);
            write(&file, decoder_model(spec, kind, layout, seed))?;
            set.insert(
                kind.name().to_string(),
                DecoderSpec {
                    file,
                    input: "cond_z".into(),
                    output: "action".into(),
                    layout,
                    condition_names: features::condition_names(kind, layout),
                    latent_dim: N_LATENT,
                },
            );
        }
    }
    let manifest = Manifest {
        schema_version: SCHEMA_VERSION,
        model_version: format!("synthetic-untrained-seed{}", spec.seed),
        trained: false,
        feature_names: SIMP_FEATURES.clone(),
        simp: SimpSpec {
            file: "simp.onnx".into(),
            input: "features".into(),
            output: "simp_out".into(),
            n_areas: N_AREAS,
            n_components: spec.n_components,
        },
        decoders,
        paper_decoders,
        given_t_decoders: BTreeMap::new(),
        simp_calibration: None,
        spread_calibration: None,
        decoder_folds: None,
        training_ranges: None,
        extra: BTreeMap::from([(
            "note".to_string(),
            serde_json::Value::String(
                "untrained random weights of the right shapes (scenecast synth-models)".into(),
            ),
        )]),
    };
    let text = serde_json::to_string_pretty(&manifest).map_err(|e| Error::Model(e.to_string()))?;
    write("manifest.json", text.into_bytes())
}
