//! `scenecast eval`: held-out events in, the paper's Table I and more out.
//!
//! Protocol (paper Section IV-A): for every held-out lane change and every horizon h in
//! [`HORIZONS`] the prediction starts h before the crossing; for a lane keep, 4 s before the
//! window's end. Every predictor gets the scene as a planner's tracker knows it (forward-filter
//! estimates, [`Inputs::Causal`]); truths are the smoothed tracks. The service's own sampler
//! (`sampler::sample_group`, the served roll-out over the whole horizon) draws N samples from
//! the ground-truth motion model only — the area P really ends in, with that area's reference
//! vehicle — T drawn from SIMP's TTLC distribution of that area (the pass-without-time row
//! uses the ablation decoder, which ignores T; the "paper state" rows the decoders trained on
//! the paper's state). Each sample is compared step by step with the smoothed real trajectory;
//! the RMSE pools squared errors over cases, samples and steps. Baselines run on the same
//! cases, and a verdict table sets every cell against the better of constant velocity and
//! constant acceleration.
//!
//! Beyond the paper: minADE/minFDE over the first K samples and a miss rate, the NLL of the
//! truth under a per-step Gaussian fitted to the samples, the share of samples that needed a
//! redraw, and for SIMP over every held-out frame: area accuracy, Brier score, a reliability
//! table of w_a and the TTLC error against the time before the crossing.

pub mod baselines;
pub mod calibrate;
pub mod metrics;
pub mod plots;
pub mod report;

use crate::api::{Field, OutputOptions, ValidRequest};
use crate::areas::{Agent, Area, MotionModel, N_AREAS};
use crate::cancel::Cancel;
use crate::data::ekf::Estimators;
use crate::data::events::{self, Event, EventKind, Inputs, Labelled, Traffic};
use crate::data::{ngsim, road};
use crate::error::{Error, Result};
use crate::features::{self, N_SIMP_FEATURES, StateLayout};
use crate::models::ModelSet;
use crate::out_of_distribution::TrainingRanges;
use crate::predictor::Predictor;
use crate::sampler::{self, AreaSamples, AreaTask, DT, SamplerOptions};
use crate::simp::SimpOutput;
use crate::simp_calibration::{RawSimp, SimpCalibration};
use baselines::{Baseline, Crossing, Start};
use metrics::{BinnedError, Calibration, SquaredError};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

/// Prediction horizons of Table I (s).
pub const HORIZONS: [f64; 6] = [4.0, 3.0, 2.0, 1.5, 1.0, 0.5];

/// Rows of Table I.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Row {
    /// Lane keep, following the leader.
    Keep,
    /// Lane change behind the reference.
    Yield,
    /// Lane change ahead of the reference.
    Pass,
    /// Pass, with the decoder that does not see the TTLC.
    PassNoTime,
    /// Keep, with the decoders trained on the paper's state (ablation).
    KeepPaper,
    /// Yield on the paper's state.
    YieldPaper,
    /// Pass on the paper's state.
    PassPaper,
}

impl Row {
    /// Table order.
    pub const ALL: [Row; 7] = [
        Row::Keep,
        Row::Yield,
        Row::Pass,
        Row::PassNoTime,
        Row::KeepPaper,
        Row::YieldPaper,
        Row::PassPaper,
    ];

    /// Name in tables.
    pub fn label(self) -> &'static str {
        match self {
            Row::Keep => "Keep",
            Row::Yield => "Yield",
            Row::Pass => "Pass",
            Row::PassNoTime => "Pass (w/o time)",
            Row::KeepPaper => "Keep (paper state)",
            Row::YieldPaper => "Yield (paper state)",
            Row::PassPaper => "Pass (paper state)",
        }
    }

    /// The decoder it samples from.
    pub fn model(self) -> MotionModel {
        match self {
            Row::Keep | Row::KeepPaper => MotionModel::Keep,
            Row::Yield | Row::YieldPaper => MotionModel::Yield,
            Row::Pass | Row::PassPaper => MotionModel::Pass,
            Row::PassNoTime => MotionModel::PassNoTime,
        }
    }

    /// The state layout of its decoders.
    pub fn layout(self) -> StateLayout {
        match self {
            Row::KeepPaper | Row::YieldPaper | Row::PassPaper => StateLayout::Paper,
            _ => StateLayout::Lateral,
        }
    }

    /// The event group (`keep`, `yield`, `pass`) whose cases this row is scored on.
    pub(crate) fn events(self) -> &'static str {
        match self.model() {
            MotionModel::Keep => "keep",
            MotionModel::Yield => "yield",
            MotionModel::Pass | MotionModel::PassNoTime => "pass",
        }
    }

    /// The rows sampled for a case whose true motion model is `self` (a served row).
    pub(crate) fn sampled_for(self) -> &'static [Row] {
        match self {
            Row::Keep => &[Row::Keep, Row::KeepPaper],
            Row::Yield => &[Row::Yield, Row::YieldPaper],
            Row::Pass => &[Row::Pass, Row::PassNoTime, Row::PassPaper],
            _ => &[],
        }
    }

    /// The paper's Table I: (lateral pred, lateral ref, speed pred, speed ref) per horizon of
    /// [`HORIZONS`]; keep has only the 4 s column.
    pub fn paper(self, horizon: usize) -> Option<[f64; 4]> {
        let t: [[f64; 6]; 4] = match self {
            Row::Keep | Row::KeepPaper => [[0.30; 6], [0.28; 6], [1.11; 6], [1.07; 6]],
            Row::Yield | Row::YieldPaper => [
                [0.51, 0.48, 0.39, 0.21, 0.14, 0.08],
                [0.42, 0.36, 0.25, 0.18, 0.11, 0.07],
                [1.24, 1.19, 0.91, 0.79, 0.70, 0.31],
                [1.25, 1.05, 0.72, 0.67, 0.33, 0.22],
            ],
            Row::Pass | Row::PassPaper => [
                [0.43, 0.41, 0.37, 0.21, 0.19, 0.07],
                [0.41, 0.33, 0.22, 0.14, 0.04, 0.02],
                [1.23, 1.08, 0.89, 0.74, 0.50, 0.25],
                [1.34, 1.01, 0.74, 0.58, 0.49, 0.20],
            ],
            Row::PassNoTime => [
                [1.10, 0.77, 0.67, 0.51, 0.28, 0.12],
                [0.34, 0.30, 0.29, 0.18, 0.07, 0.03],
                [2.59, 2.25, 1.97, 1.41, 0.90, 0.79],
                [2.17, 2.06, 1.32, 1.08, 0.64, 0.43],
            ],
        };
        if self.model() == MotionModel::Keep && horizon > 0 {
            return None;
        }
        Some(std::array::from_fn(|q| t[q][horizon]))
    }
}

/// Which events of the prepared data to evaluate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum SplitFilter {
    /// The held-out split.
    Test,
    /// The training split.
    Train,
    /// Every event (data the models never saw, such as the real windows).
    All,
}

/// Settings of an evaluation run.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    /// Events evaluated.
    pub split: SplitFilter,
    /// Samples per case (N_s of the ground-truth model).
    pub samples: usize,
    /// K of minADE/minFDE (the first K samples).
    pub k: usize,
    /// A case is a miss when its minFDE exceeds this (m).
    pub miss_threshold_m: f64,
    /// Added to the diagonal of the per-step Gaussian of the NLL (m^2).
    pub nll_regularisation: f64,
    /// Seed of every random stream.
    pub seed: u64,
    /// Sampler options (the served defaults unless changed).
    pub sampler: SamplerOptions,
    /// Lane-change events drawn like the paper's Fig. 3.
    pub plot_events: usize,
    /// Title of the report.
    pub title: String,
}

impl Default for EvalOptions {
    fn default() -> Self {
        EvalOptions {
            split: SplitFilter::Test,
            samples: 64,
            k: 10,
            miss_threshold_m: 2.0,
            nll_regularisation: 0.01,
            seed: 1,
            sampler: SamplerOptions::default(),
            plot_events: 3,
            title: "evaluation".into(),
        }
    }
}

#[derive(Debug, Deserialize)]
struct PreparedSummary {
    schema_version: u32,
    data_sha256: String,
    /// The split rule, as the trainer records it.
    #[serde(default)]
    split: serde_json::Value,
    sources: Vec<SourceRef>,
    events: Vec<EventRef>,
}

#[derive(Debug, Deserialize)]
struct SourceRef {
    path: String,
    sha256: String,
    road_sha256: String,
}

#[derive(Debug, Deserialize)]
struct EventRef {
    source: String,
    kind: String,
    vehicle: u64,
    start: i64,
    end: i64,
    split: String,
}

/// The four error series of Table I, pooled over cases (and samples, for the models).
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct TableErrors {
    /// Lateral position of P (m).
    pub lateral_pred: SquaredError,
    /// Lateral position of the reference (m).
    pub lateral_ref: SquaredError,
    /// Longitudinal speed of P (m/s).
    pub speed_pred: SquaredError,
    /// Longitudinal speed of the reference (m/s).
    pub speed_ref: SquaredError,
}

impl TableErrors {
    fn merge(&mut self, o: &TableErrors) {
        self.lateral_pred.merge(&o.lateral_pred);
        self.lateral_ref.merge(&o.lateral_ref);
        self.speed_pred.merge(&o.speed_pred);
        self.speed_ref.merge(&o.speed_ref);
    }

    /// The four RMSEs (lateral pred, lateral ref, speed pred, speed ref).
    pub fn rmse(&self) -> [Option<f64>; 4] {
        [
            self.lateral_pred.rmse(),
            self.lateral_ref.rmse(),
            self.speed_pred.rmse(),
            self.speed_ref.rmse(),
        ]
    }

    /// Adds P's predicted (lateral, speed) per step against the true (x, y, speed).
    fn add_pred(&mut self, predicted: impl Iterator<Item = [f64; 2]>, truth: &[[f64; 3]]) {
        for (q, t) in predicted.zip(truth) {
            self.lateral_pred.add(q[0] - t[0]);
            self.speed_pred.add(q[1] - t[2]);
        }
    }

    /// The same for the reference.
    fn add_ref(&mut self, predicted: impl Iterator<Item = [f64; 2]>, truth: &[[f64; 3]]) {
        for (q, t) in predicted.zip(truth) {
            self.lateral_ref.add(q[0] - t[0]);
            self.speed_ref.add(q[1] - t[2]);
        }
    }
}

/// One row of Table I and the extra sample metrics, for one model and horizon.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ModelCell {
    /// Cases (event starts).
    pub cases: u64,
    /// Cases whose reference is a real vehicle seen over the whole horizon (ref columns).
    pub cases_with_reference: u64,
    /// Table I errors.
    #[serde(flatten)]
    pub errors: TableErrors,
    /// Sum over cases of minADE_K of P's position (m).
    pub min_ade_sum: f64,
    /// Sum over cases of minFDE_K (m).
    pub min_fde_sum: f64,
    /// Cases with minFDE_K above the miss threshold.
    pub misses: u64,
    /// Sum over cases of the per-step mean Gaussian NLL of P's position (nats).
    pub nll_sum: f64,
    /// Samples drawn.
    pub samples: u64,
    /// Samples that needed any redraw (an action or the whole trajectory).
    pub redrawn: u64,
    /// Redraw counters summed over cases.
    pub redraws: sampler::Redraws,
}

impl ModelCell {
    fn merge(&mut self, o: &ModelCell) {
        self.cases += o.cases;
        self.cases_with_reference += o.cases_with_reference;
        self.errors.merge(&o.errors);
        self.min_ade_sum += o.min_ade_sum;
        self.min_fde_sum += o.min_fde_sum;
        self.misses += o.misses;
        self.nll_sum += o.nll_sum;
        self.samples += o.samples;
        self.redrawn += o.redrawn;
        self.redraws.add(&o.redraws);
    }

    /// Mean over cases of a per-case sum.
    pub fn per_case(&self, sum: f64) -> Option<f64> {
        (self.cases > 0).then(|| sum / self.cases as f64)
    }
}

/// Squared errors of one baseline on one group of cases.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct BaselineCell {
    /// Cases.
    pub cases: u64,
    /// Table I errors.
    #[serde(flatten)]
    pub errors: TableErrors,
}

impl BaselineCell {
    fn merge(&mut self, o: &BaselineCell) {
        self.cases += o.cases;
        self.errors.merge(&o.errors);
    }
}

/// The served prediction (every area, Algorithm 1 as the server runs it) on one group of cases.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct ServedCell {
    /// Cases.
    pub cases: u64,
    /// Cases whose most likely area is the true one.
    pub top_area_hits: u64,
    /// Samples drawn (K per case).
    pub samples: u64,
    /// Samples allocated to the true area.
    pub true_area_samples: u64,
    /// Sum over cases of minADE_K over the steps each sample covers (m).
    pub min_ade_sum: f64,
    /// Sum over cases of minFDE_K at each sample's last step (m).
    pub min_fde_sum: f64,
    /// Cases with minFDE_K above the miss threshold.
    pub misses: u64,
    /// Sum over cases of constant velocity's ADE of P's position on the same cases (m).
    pub cv_ade_sum: f64,
    /// Sum over cases of constant velocity's FDE (m).
    pub cv_fde_sum: f64,
    /// Sum over cases of constant acceleration's ADE (m).
    pub ca_ade_sum: f64,
    /// Sum over cases of constant acceleration's FDE (m).
    pub ca_fde_sum: f64,
}

impl ServedCell {
    fn merge(&mut self, o: &ServedCell) {
        self.cases += o.cases;
        self.top_area_hits += o.top_area_hits;
        self.samples += o.samples;
        self.true_area_samples += o.true_area_samples;
        self.min_ade_sum += o.min_ade_sum;
        self.min_fde_sum += o.min_fde_sum;
        self.misses += o.misses;
        self.cv_ade_sum += o.cv_ade_sum;
        self.cv_fde_sum += o.cv_fde_sum;
        self.ca_ade_sum += o.ca_ade_sum;
        self.ca_fde_sum += o.ca_fde_sum;
    }
}

/// The upper module on every held-out frame.
#[derive(Debug, Clone, Serialize)]
pub struct SimpMetrics {
    /// Frames (SIMP rows).
    pub rows: u64,
    /// Rows per true area (1..=5).
    pub rows_per_area: [u64; N_AREAS],
    /// Share of rows whose largest weight is the true area.
    pub accuracy: f64,
    /// Mean multi-class Brier score of w.
    pub brier: f64,
    /// Accuracy of always answering keep.
    pub keep_accuracy: f64,
    /// Brier score of always answering keep with weight 1.
    pub keep_brier: f64,
    /// Accuracy of the training split's area frequencies (masked, renormalised), if known.
    pub prior_accuracy: Option<f64>,
    /// Brier score of those frequencies.
    pub prior_brier: Option<f64>,
    /// Confusion counts [true area][argmax area].
    pub confusion: [[u64; N_AREAS]; N_AREAS],
    /// Reliability of w_a over every (row, existing area).
    pub calibration: Calibration,
    /// Expected calibration error of that table.
    pub ece: f64,
    /// TTLC error (mean of the true area's TTLC marginal minus the truth, s) of lane-change rows,
    /// binned by the true time before the crossing.
    pub ttlc_error: BinnedError,
    /// Per true area: rows whose real outcome would pass the sampler's final-state check
    /// (p(y_s | y_t) of the true area at the true (y_s, y_t) >= epsilon).
    pub truth_passes_final_check: [u64; N_AREAS],
    /// The epsilon of that check (1/m).
    pub final_density_epsilon: f64,
    /// Lane-change rows at most [`LATE_S`] before the crossing.
    pub late_rows: u64,
    /// Of those, rows whose largest weight is the true area.
    pub late_top_hits: u64,
    /// Of those, rows whose true area gets samples (weight >= the sampler's `min_weight`).
    pub late_true_sampled: u64,
    /// The `min_weight` of that count.
    pub min_weight: f64,
    /// TTLC error of lane-change rows at most [`TTLC_RMSE_S`] before the crossing.
    pub ttlc_recent: SquaredError,
}

impl SimpMetrics {
    /// Share of the late lane-change rows whose top area is the true one.
    pub fn late_top_share(&self) -> Option<f64> {
        (self.late_rows > 0).then(|| self.late_top_hits as f64 / self.late_rows as f64)
    }

    /// Share of the late lane-change rows whose true area gets samples.
    pub fn late_sampled_share(&self) -> Option<f64> {
        (self.late_rows > 0).then(|| self.late_true_sampled as f64 / self.late_rows as f64)
    }
}

/// How close to the crossing a lane-change row counts as late (s): by then the top area should
/// be right and the true area sampled.
pub const LATE_S: f64 = 1.5;

/// Lane-change rows at most this long before the crossing enter the TTLC RMSE (s).
pub const TTLC_RMSE_S: f64 = 3.0;

/// One drawn scene for the Fig. 3-like plots.
#[derive(Debug, Clone)]
pub struct ScenePlot {
    /// Panel title.
    pub title: String,
    /// Lane markings (lateral, m).
    pub markings: Vec<f64>,
    /// Vehicles at the frame: (x, y front, length, width, role).
    pub vehicles: Vec<(f64, f64, f64, f64, Role)>,
    /// Sampled trajectories, in response order.
    pub samples: Vec<PlottedSample>,
    /// Weights per area (1..=5).
    pub weights: [f64; N_AREAS],
    /// P's real trajectory over the horizon.
    pub truth_pred: Vec<(f64, f64)>,
    /// The true area's reference, if real.
    pub truth_ref: Vec<(f64, f64)>,
}

/// One sample of a scene plot.
#[derive(Debug, Clone)]
pub struct PlottedSample {
    /// Area number (1..=5).
    pub area: u8,
    /// P's (x, y) points.
    pub pred: Vec<(f64, f64)>,
    /// The reference's (x, y) points.
    pub reference: Vec<(f64, f64)>,
}

/// Role of a vehicle in a scene plot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// The predicted vehicle.
    Pred,
    /// The true area's reference.
    Reference,
    /// Anyone else.
    Other,
}

/// Everything an evaluation produced.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// Title.
    pub title: String,
    /// Prepared directory evaluated.
    pub prepared: String,
    /// Its data hash.
    pub data_sha256: String,
    /// Whether the models were trained on the train split of this data's sources with the same
    /// split rule (so `test` is held out).
    pub trained_on_this_data: bool,
    /// Whether they were trained on other sources as well.
    pub trained_on_more: bool,
    /// Events evaluated.
    pub split: SplitFilter,
    /// Model version.
    pub model_version: String,
    /// Events per kind.
    pub events: BTreeMap<String, u64>,
    /// Samples per case.
    pub samples: usize,
    /// K of minADE/minFDE.
    pub k: usize,
    /// Miss threshold (m).
    pub miss_threshold_m: f64,
    /// NLL regularisation (m^2).
    pub nll_regularisation: f64,
    /// Seed.
    pub seed: u64,
    /// Horizons (s).
    pub horizons: Vec<f64>,
    /// Per (row, horizon index).
    pub models: ModelTable,
    /// Per (baseline, event row: keep, yield, pass, lane_changes) and horizon index.
    pub baselines: BaselineTable,
    /// The served prediction with K samples, per (event row: keep, yield, pass) and horizon.
    pub served: BTreeMap<String, Vec<Option<ServedCell>>>,
    /// Per model row: every (vehicle, quantity, horizon) cell against the better of constant
    /// velocity and constant acceleration on the same cases.
    pub verdicts: BTreeMap<String, Verdict>,
    /// Upper module.
    pub simp: SimpMetrics,
    /// Which SIMP calibration the frames were evaluated with.
    pub simp_calibration: String,
    /// The upper module without its calibration, on the same frames.
    pub simp_uncalibrated: SimpMetrics,
    /// Frames whose SIMP input the service would flag out of distribution, and how often each
    /// feature was flagged (None: the models record no training ranges).
    pub out_of_distribution: Option<(u64, BTreeMap<String, u64>)>,
    /// Wall time of the run (s).
    pub seconds: f64,
    /// Scenes to draw (not in the JSON).
    #[serde(skip)]
    pub scenes: Vec<(String, Vec<ScenePlot>)>,
}

/// One cell of the verdict: a model's RMSE against the better kinematic baseline.
#[derive(Debug, Clone, Serialize)]
pub struct VerdictCell {
    /// `pred` or `ref`.
    pub vehicle: &'static str,
    /// `lateral` (m) or `speed` (m/s).
    pub quantity: &'static str,
    /// Horizon (s).
    pub horizon: f64,
    /// Our RMSE.
    pub ours: f64,
    /// The better baseline's RMSE on the same cases.
    pub baseline: f64,
    /// Which baseline that is.
    pub baseline_name: &'static str,
    /// Ours at or below it.
    pub ours_better: bool,
}

/// A model row's verdict cells and the count of those it wins.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Verdict {
    /// Cells that have both numbers.
    pub cells: Vec<VerdictCell>,
    /// Cells where ours is at or below the better baseline.
    pub better: usize,
}

/// Every cell of one model row against min(constant velocity, constant acceleration).
fn verdict(
    row: Row,
    models: &BTreeMap<String, Vec<Option<ModelCell>>>,
    baselines: &BTreeMap<String, BTreeMap<String, Vec<Option<BaselineCell>>>>,
) -> Verdict {
    let events = row.events();
    let mut v = Verdict::default();
    let Some(ours) = models.get(row_key(row)) else {
        return v;
    };
    for (q, vehicle, quantity) in [
        (0, "pred", "lateral"),
        (1, "ref", "lateral"),
        (2, "pred", "speed"),
        (3, "ref", "speed"),
    ] {
        for (h, &horizon) in HORIZONS.iter().enumerate() {
            let Some(o) = ours[h].as_ref().and_then(|c| c.errors.rmse()[q]) else {
                continue;
            };
            let best = [Baseline::ConstantVelocity, Baseline::ConstantAcceleration]
                .into_iter()
                .filter_map(|b| {
                    let cell = baselines.get(b.key())?.get(events)?[h].as_ref()?;
                    Some((cell.errors.rmse()[q]?, b))
                })
                .min_by(|a, b| a.0.total_cmp(&b.0));
            let Some((baseline, b)) = best else { continue };
            let ours_better = o <= baseline;
            v.better += ours_better as usize;
            v.cells.push(VerdictCell {
                vehicle,
                quantity,
                horizon,
                ours: o,
                baseline,
                baseline_name: b.label(),
                ours_better,
            });
        }
    }
    v
}

/// Key of a row in the report maps.
pub fn row_key(r: Row) -> &'static str {
    match r {
        Row::Keep => "keep",
        Row::Yield => "yield",
        Row::Pass => "pass",
        Row::PassNoTime => "pass_notime",
        Row::KeepPaper => "keep_paper",
        Row::YieldPaper => "yield_paper",
        Row::PassPaper => "pass_paper",
    }
}

/// A sampled (case index, row) and its scores.
type Scored = ((usize, Row), ModelCell);

/// One prediction start.
struct Case {
    row: Row,
    horizon: usize,
    steps: usize,
    lab: Labelled,
    /// P's (x, y, speed) at steps 1..=steps.
    truth_pred: Vec<[f64; 3]>,
    /// The reference's, when it is a real vehicle seen at every step.
    truth_ref: Option<Vec<[f64; 3]>>,
}

/// An event's SIMP rows, and its cases with the index of their row.
type EventLabels = (Vec<SimpRow>, Vec<(usize, Case)>);

/// A SIMP row for the upper-module metrics.
struct SimpRow {
    /// Stem of the row's source file.
    source: String,
    features: [f32; N_SIMP_FEATURES],
    mask: [bool; N_AREAS],
    area: usize,
    y_s: f64,
    y_t: f64,
    lane_change: bool,
}

fn bad_data(path: &str, reason: String) -> Error {
    Error::Data {
        path: path.into(),
        line: 0,
        column: "-".into(),
        reason,
    }
}

/// Future states of a track at frames f+1..=f+n, or `None` if any is missing.
fn future(traffic: &Traffic, a: &Agent, f: i64, n: usize) -> Option<Vec<[f64; 3]>> {
    (1..=n as i64)
        .map(|k| events::agent_at(traffic, a, f, f + k).map(|s| [s.x, s.y, s.v]))
        .collect()
}

/// The prepared data, labelled: one SIMP row per frame of every selected event, and the
/// prediction cases (shared by the evaluation and the calibration fit).
pub(crate) struct LabelledData {
    summary: PreparedSummary,
    event_counts: BTreeMap<String, u64>,
    simp_rows: Vec<SimpRow>,
    cases: Vec<Case>,
    /// Per case: the index of its frame's SIMP row, and of its event.
    case_row: Vec<usize>,
    case_event: Vec<usize>,
}

/// The stem of a source path (`dir/USA_US101-3_1_T-1.csv` -> `USA_US101-3_1_T-1`), which names
/// a window in a calibration's folds.
fn source_stem(path: &str) -> String {
    Path::new(path)
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| path.to_string())
}

/// Reads `prepared` (re-reading and checking its sources), labels every frame of the events
/// in `split` and finds the prediction cases.
pub(crate) fn label_prepared(prepared: &Path, split: SplitFilter) -> Result<LabelledData> {
    let summary_path = prepared.join("summary.json");
    let text = std::fs::read_to_string(&summary_path).map_err(|e| Error::io(&summary_path, e))?;
    let summary: PreparedSummary = serde_json::from_str(&text)
        .map_err(|e| bad_data(&summary_path.display().to_string(), e.to_string()))?;
    if summary.schema_version != features::SCHEMA_VERSION {
        return Err(bad_data(
            &summary_path.display().to_string(),
            format!(
                "prepared with feature schema {}, this build uses {}",
                summary.schema_version,
                features::SCHEMA_VERSION
            ),
        ));
    }
    // Every source, re-read and smoothed as `prepare` did, checked against its hash.
    let mut traffics: BTreeMap<String, Traffic> = BTreeMap::new();
    for s in &summary.sources {
        let path = Path::new(&s.path);
        let road_path = road::beside(path);
        if crate::data::prepare::sha256_file(path)? != s.sha256
            || crate::data::prepare::sha256_file(&road_path)? != s.road_sha256
        {
            return Err(bad_data(
                &s.path,
                "file differs from the one `prepare` read (SHA-256 mismatch)".into(),
            ));
        }
        let tracks = ngsim::read(path)?;
        let traffic = Traffic::new(road::read(&road_path)?, &tracks, &Estimators::default());
        traffics.insert(s.path.clone(), traffic);
    }

    let selected: Vec<(&EventRef, Event)> = summary
        .events
        .iter()
        .filter(|e| match split {
            SplitFilter::Test => e.split == "test",
            SplitFilter::Train => e.split == "train",
            SplitFilter::All => true,
        })
        .filter_map(|e| {
            let kind = match e.kind.as_str() {
                "lane_change_left" => EventKind::LaneChangeLeft,
                "lane_change_right" => EventKind::LaneChangeRight,
                "keep" => EventKind::Keep,
                _ => return None,
            };
            Some((
                e,
                Event {
                    kind,
                    vehicle: e.vehicle,
                    start: e.start,
                    end: e.end,
                },
            ))
        })
        .collect();
    let mut event_counts: BTreeMap<String, u64> = BTreeMap::new();
    for (e, _) in &selected {
        *event_counts.entry(e.kind.clone()).or_default() += 1;
    }

    // Label every frame (SIMP rows) and every horizon start (cases), in parallel over events.
    // Label every frame once: each is a SIMP row, and the frames h before the event end are
    // also the cases (which keep the index of their row, for SIMP's output).
    let labelled: Vec<EventLabels> = selected
        .par_iter()
        .map(|(e, ev)| {
            let traffic = &traffics[&e.source];
            let lane_change = ev.kind != EventKind::Keep;
            let horizons: &[f64] = if lane_change {
                &HORIZONS
            } else {
                &HORIZONS[..1]
            };
            let mut rows = Vec::new();
            let mut cases = Vec::new();
            for f in ev.start..ev.end {
                let Some(lab) = events::label(traffic, ev, f, Inputs::Causal) else {
                    continue;
                };
                rows.push(SimpRow {
                    source: source_stem(&e.source),
                    features: features::simp_features(&lab.scene.road, &lab.pred, &lab.neighbours),
                    mask: std::array::from_fn(|a| lab.areas[a].exists),
                    area: lab.area.index(),
                    y_s: lab.y_s,
                    y_t: lab.y_t,
                    lane_change,
                });
                let steps = (ev.end - f) as usize;
                let Some(hi) = horizons
                    .iter()
                    .position(|h| (h / DT).round() as usize == steps)
                else {
                    continue;
                };
                let Some(truth_pred) = future(traffic, &Agent::of(&lab.pred), f, steps) else {
                    continue;
                };
                let truth_ref = if lab.reference.is_virtual() {
                    None
                } else {
                    future(traffic, &lab.reference, f, steps)
                };
                let row = match lab.area.model() {
                    MotionModel::Yield => Row::Yield,
                    MotionModel::Pass | MotionModel::PassNoTime => Row::Pass,
                    MotionModel::Keep => Row::Keep,
                };
                cases.push((
                    rows.len() - 1,
                    Case {
                        row,
                        horizon: hi,
                        steps,
                        lab,
                        truth_pred,
                        truth_ref,
                    },
                ));
            }
            // Longest horizon first, as the table reads.
            cases.sort_by_key(|c| c.1.horizon);
            (rows, cases)
        })
        .collect();
    let mut simp_rows = Vec::new();
    let mut cases = Vec::new();
    let mut case_row = Vec::new();
    let mut case_event = Vec::new();
    for (ei, (r, c)) in labelled.into_iter().enumerate() {
        let base = simp_rows.len();
        simp_rows.extend(r);
        case_event.extend(std::iter::repeat_n(ei, c.len()));
        for (ri, case) in c {
            case_row.push(base + ri);
            cases.push(case);
        }
    }
    tracing::info!(
        events = selected.len(),
        simp_rows = simp_rows.len(),
        cases = cases.len(),
        "labelled"
    );
    Ok(LabelledData {
        summary,
        event_counts,
        simp_rows,
        cases,
        case_row,
        case_event,
    })
}

/// Runs the evaluation of the prepared data in `prepared` with `models`.
pub fn evaluate(prepared: &Path, models: Arc<ModelSet>, opts: &EvalOptions) -> Result<Report> {
    let started = Instant::now();
    let LabelledData {
        summary,
        event_counts,
        simp_rows,
        cases,
        case_row,
        case_event,
    } = label_prepared(prepared, opts.split)?;
    let (trained_on_this_data, trained_on_more) = trained_on(&models, &summary);
    if opts.split == SplitFilter::Train && !trained_on_this_data {
        tracing::warn!("evaluating a train split the models were not trained on");
    }
    let SimpPhase {
        calibration,
        simp_out,
        simp,
        simp_uncalibrated,
        out_of_distribution,
    } = simp_phase(&models, &summary, &simp_rows, opts)?;
    let model_cells = model_cells(&models, &cases, &case_row, &simp_out, opts)?;
    let (models_out, baselines_out) = tables(&model_cells, &baseline_cells(&cases));
    let verdicts = Row::ALL
        .into_iter()
        .map(|r| {
            (
                row_key(r).to_string(),
                verdict(r, &models_out, &baselines_out),
            )
        })
        .collect();
    let case_fold: Vec<Option<usize>> = case_row.iter().map(|&r| calibration.row_fold[r]).collect();
    let predictors = Predictors::new(&models, &calibration)?;
    let served = served_scores(&predictors, &cases, &case_fold, opts)?;
    let scenes = scene_plots(&predictors, &cases, &case_event, &case_fold, opts)?;
    Ok(Report {
        verdicts,
        title: opts.title.clone(),
        prepared: prepared.display().to_string(),
        data_sha256: summary.data_sha256,
        trained_on_this_data,
        trained_on_more,
        split: opts.split,
        model_version: models.manifest.model_version.clone(),
        events: event_counts,
        samples: opts.samples,
        k: opts.k,
        miss_threshold_m: opts.miss_threshold_m,
        nll_regularisation: opts.nll_regularisation,
        seed: opts.seed,
        horizons: HORIZONS.to_vec(),
        models: models_out,
        baselines: baselines_out,
        served,
        simp,
        simp_calibration: calibration.description,
        simp_uncalibrated,
        out_of_distribution,
        seconds: started.elapsed().as_secs_f64(),
        scenes,
    })
}

/// What SIMP gives the evaluation: every frame's calibrated output (each real window with the
/// calibration that did not see its fold) and the scores with and without the calibration.
struct SimpPhase {
    calibration: CalibrationUse,
    simp_out: Vec<SimpOutput>,
    simp: SimpMetrics,
    simp_uncalibrated: SimpMetrics,
    out_of_distribution: Option<(u64, BTreeMap<String, u64>)>,
}

/// SIMP once over every frame; the cases read their frame's output.
fn simp_phase(
    models: &ModelSet,
    summary: &PreparedSummary,
    simp_rows: &[SimpRow],
    opts: &EvalOptions,
) -> Result<SimpPhase> {
    let feats: Vec<[f32; N_SIMP_FEATURES]> = simp_rows.iter().map(|r| r.features).collect();
    let calibration = CalibrationUse::new(models, summary, simp_rows)?;
    let raw = predict_raw_chunked(models, &feats)?;
    let identity = SimpCalibration::default();
    let uncalibrated: Vec<SimpOutput> = raw
        .iter()
        .zip(simp_rows)
        .map(|(raw, r)| identity.apply(raw.clone(), &r.mask))
        .collect();
    let simp_uncalibrated = simp_metrics(simp_rows, &uncalibrated, None, &opts.sampler);
    drop(uncalibrated);
    let simp_out: Vec<SimpOutput> = raw
        .into_iter()
        .zip(simp_rows)
        .zip(&calibration.row_fold)
        .map(|((raw, r), &fold)| calibration.of(fold).apply(raw, &r.mask))
        .collect();
    let out_of_distribution = models
        .manifest
        .training_ranges
        .as_ref()
        .map(|ranges| count_out_of_distribution(ranges, simp_rows));
    let prior = training_prior(models);
    let simp = simp_metrics(simp_rows, &simp_out, prior.as_ref(), &opts.sampler);

    Ok(SimpPhase {
        calibration,
        simp_out,
        simp,
        simp_uncalibrated,
        out_of_distribution,
    })
}

/// Table I's cells of our models: one sampling task per (case, row) — the case's served row and
/// its ablations, where the model directory has their decoders — packed into groups that share
/// decoder calls, sampled in parallel and scored against the truth.
fn model_cells(
    models: &ModelSet,
    cases: &[Case],
    case_row: &[usize],
    simp_out: &[SimpOutput],
    opts: &EvalOptions,
) -> Result<BTreeMap<(Row, usize), ModelCell>> {
    let mut tasks: Vec<(usize, Row)> = Vec::new();
    for (i, c) in cases.iter().enumerate() {
        for &r in c.row.sampled_for() {
            if models.decoder_in(r.model(), r.layout()).is_ok()
                && models.decoder_in(MotionModel::Keep, r.layout()).is_ok()
            {
                tasks.push((i, r));
            }
        }
    }
    tasks.sort_by_key(|&(i, r)| (r, i));
    let per_group = (256 / opts.samples.max(1)).max(1);
    let mut groups: Vec<Vec<(usize, Row)>> = Vec::new();
    for &(i, r) in &tasks {
        match groups.last_mut() {
            Some(g) if g[0].1 == r && g.len() < per_group => g.push((i, r)),
            _ => groups.push(vec![(i, r)]),
        }
    }
    let sampled: Vec<Result<Vec<Scored>>> = groups
        .par_iter()
        .map(|g| {
            let row = g[0].1;
            let decoders = sampler::Decoders {
                area: models.decoder_in(row.model(), row.layout())?,
                keep: models.decoder_in(MotionModel::Keep, row.layout())?,
            };
            let area_tasks: Vec<AreaTask> = g
                .iter()
                .map(|&(i, r)| {
                    let c = &cases[i];
                    let a = c.lab.area.index();
                    AreaTask {
                        area: &c.lab.areas[a],
                        gmm: &simp_out[case_row[i]].gmms[a],
                        pred: Agent::of(&c.lab.pred),
                        n: opts.samples,
                        horizon_steps: c.steps,
                        seed: sampler::task_seed(opts.seed, i, r as usize),
                    }
                })
                .collect();
            let out =
                sampler::sample_group(&area_tasks, decoders, &opts.sampler, &Cancel::never())?;
            Ok(g.iter()
                .zip(out)
                .map(|(&(i, r), s)| ((i, r), score_case(&cases[i], &s, opts)))
                .collect())
        })
        .collect();
    let mut model_cells: BTreeMap<(Row, usize), ModelCell> = BTreeMap::new();
    for g in sampled {
        for ((i, r), cell) in g? {
            model_cells
                .entry((r, cases[i].horizon))
                .or_default()
                .merge(&cell);
        }
    }
    Ok(model_cells)
}

/// The kinematic baselines' cells on the same cases (lane-change rows also pooled).
fn baseline_cells(cases: &[Case]) -> BTreeMap<(Baseline, &'static str, usize), BaselineCell> {
    let mut baseline_cells: BTreeMap<(Baseline, &'static str, usize), BaselineCell> =
        BTreeMap::new();
    for c in cases {
        for b in Baseline::ALL {
            let cell = score_baseline(c, b);
            baseline_cells
                .entry((b, row_key(c.row), c.horizon))
                .or_default()
                .merge(&cell);
            if c.row != Row::Keep {
                baseline_cells
                    .entry((b, "lane_changes", c.horizon))
                    .or_default()
                    .merge(&cell);
            }
        }
    }
    baseline_cells
}

/// Our cells by row key, one per horizon (the report's `models`).
pub type ModelTable = BTreeMap<String, Vec<Option<ModelCell>>>;
/// Each baseline's cells by row key, one per horizon (the report's `baselines`).
pub type BaselineTable = BTreeMap<String, BTreeMap<String, Vec<Option<BaselineCell>>>>;

/// The report's tables: per row key and horizon, our cells and each baseline's.
fn tables(
    model_cells: &BTreeMap<(Row, usize), ModelCell>,
    baseline_cells: &BTreeMap<(Baseline, &'static str, usize), BaselineCell>,
) -> (ModelTable, BaselineTable) {
    let mut models_out: BTreeMap<String, Vec<Option<ModelCell>>> = BTreeMap::new();
    for r in Row::ALL {
        models_out.insert(
            row_key(r).into(),
            (0..HORIZONS.len())
                .map(|h| model_cells.get(&(r, h)).cloned())
                .collect(),
        );
    }
    let mut baselines_out: BTreeMap<String, BTreeMap<String, Vec<Option<BaselineCell>>>> =
        BTreeMap::new();
    for b in Baseline::ALL {
        let key = b.key().to_string();
        let per: BTreeMap<String, Vec<Option<BaselineCell>>> =
            ["keep", "yield", "pass", "lane_changes"]
                .iter()
                .map(|g| {
                    (
                        g.to_string(),
                        (0..HORIZONS.len())
                            .map(|h| baseline_cells.get(&(b, *g, h)).copied())
                            .collect(),
                    )
                })
                .collect();
        baselines_out.insert(key, per);
    }

    (models_out, baselines_out)
}

/// Whether the models were trained on the train split of this data's sources, so that its test
/// split is held out; and whether on other sources as well. The split hashes each source's file
/// name with the vehicle id, so data whose every source (same file, same road, same split rule)
/// was among the models' training sources has its test split held out even if the models saw
/// other sources too.
fn trained_on(models: &ModelSet, summary: &PreparedSummary) -> (bool, bool) {
    let training = models.manifest.extra.get("training");
    let exactly = training
        .and_then(|t| t.pointer("/data/sha256"))
        .and_then(|v| v.as_str())
        == Some(summary.data_sha256.as_str());
    let trained_sources: Vec<(&str, &str)> = training
        .and_then(|t| t.pointer("/data/sources"))
        .and_then(|v| v.as_array())
        .map(|a| {
            a.iter()
                .filter_map(|s| Some((s.get("sha256")?.as_str()?, s.get("road_sha256")?.as_str()?)))
                .collect()
        })
        .unwrap_or_default();
    let same_split = training.and_then(|t| t.pointer("/data/split")) == Some(&summary.split);
    let these_sources = same_split
        && summary
            .sources
            .iter()
            .all(|s| trained_sources.contains(&(s.sha256.as_str(), s.road_sha256.as_str())));
    let on_this = exactly || these_sources;
    (on_this, on_this && !exactly)
}

/// Frames the service would flag out of distribution, and how often each feature was.
fn count_out_of_distribution(
    ranges: &TrainingRanges,
    rows: &[SimpRow],
) -> (u64, BTreeMap<String, u64>) {
    let mut per: BTreeMap<String, u64> = BTreeMap::new();
    let mut flagged = 0;
    for row in rows {
        let f = ranges.flag(&row.features);
        flagged += !f.is_empty() as u64;
        for x in f {
            *per.entry(x.feature).or_default() += 1;
        }
    }
    (flagged, per)
}

/// SIMP's raw output over many rows, in batches.
fn predict_raw_chunked(
    models: &ModelSet,
    feats: &[[f32; N_SIMP_FEATURES]],
) -> Result<Vec<RawSimp>> {
    let chunks: Vec<Result<Vec<RawSimp>>> = feats
        .par_chunks(2048)
        .map(|f| models.simp.predict_raw(f))
        .collect();
    let mut out = Vec::with_capacity(feats.len());
    for c in chunks {
        out.extend(c?);
    }
    Ok(out)
}

/// Which SIMP calibration each frame is evaluated with. On the data a calibration was fitted
/// on, each frame gets the calibration fitted without its fold (held out); on any other data,
/// the served calibration, as a user would get it.
struct CalibrationUse {
    served: SimpCalibration,
    folds: Vec<SimpCalibration>,
    /// Per SIMP row: its fold, or `None` for the served calibration.
    row_fold: Vec<Option<usize>>,
    /// For the report.
    description: String,
}

impl CalibrationUse {
    fn new(models: &ModelSet, summary: &PreparedSummary, rows: &[SimpRow]) -> Result<Self> {
        let served = models.simp.calibration().clone();
        let Some(spec) = &models.manifest.simp_calibration else {
            return Ok(CalibrationUse {
                served,
                folds: vec![],
                row_fold: vec![None; rows.len()],
                description: "none (the models carry no SIMP calibration)".into(),
            });
        };
        if spec.data_sha256 != summary.data_sha256 {
            return Ok(CalibrationUse {
                served,
                folds: vec![],
                row_fold: vec![None; rows.len()],
                description: format!(
                    "the served one, fitted on other data ({}); none of it was fitted here",
                    spec.fitted_on
                ),
            });
        }
        let mut row_fold = Vec::with_capacity(rows.len());
        for r in rows {
            let k = spec.fold_of(&r.source).ok_or_else(|| {
                bad_data(
                    &r.source,
                    "the SIMP calibration was fitted on this data, but this source is in none of \
                     its folds: it cannot be evaluated held out"
                        .into(),
                )
            })?;
            row_fold.push(Some(k));
        }
        Ok(CalibrationUse {
            served,
            folds: spec.folds.iter().map(|f| f.calibration.clone()).collect(),
            row_fold,
            description: format!(
                "held out: each window with the calibration fitted on the other {} folds ({})",
                spec.folds.len().saturating_sub(1),
                spec.fitted_on
            ),
        })
    }

    fn of(&self, fold: Option<usize>) -> &SimpCalibration {
        fold.map(|k| &self.folds[k]).unwrap_or(&self.served)
    }
}

/// The whole service under each calibration the evaluation applies.
struct Predictors {
    served: Predictor,
    folds: Vec<Predictor>,
}

impl Predictors {
    fn new(models: &Arc<ModelSet>, calibration: &CalibrationUse) -> Result<Self> {
        Ok(Predictors {
            served: Predictor::new(models.clone(), 2)?,
            folds: calibration
                .folds
                .iter()
                .map(|c| Predictor::new(Arc::new(models.with_simp_calibration(c.clone())), 2))
                .collect::<Result<_>>()?,
        })
    }

    fn of(&self, fold: Option<usize>) -> &Predictor {
        fold.map(|k| &self.folds[k]).unwrap_or(&self.served)
    }
}

/// Area frequencies of the training split the models were trained on, from their manifest.
fn training_prior(models: &ModelSet) -> Option<[f64; N_AREAS]> {
    let rows = models
        .manifest
        .extra
        .get("training")?
        .pointer("/data/simp_rows/train")?;
    let counts: [f64; N_AREAS] = std::array::from_fn(|a| {
        rows.get((a + 1).to_string())
            .and_then(|v| v.as_f64())
            .unwrap_or(0.0)
    });
    (counts.iter().sum::<f64>() > 0.0).then_some(counts)
}

/// Weights renormalised over the areas that exist.
fn masked(w: &[f64; N_AREAS], mask: &[bool; N_AREAS]) -> [f64; N_AREAS] {
    let total: f64 = (0..N_AREAS).filter(|&a| mask[a]).map(|a| w[a]).sum();
    std::array::from_fn(|a| {
        if mask[a] && total > 0.0 {
            w[a] / total
        } else {
            0.0
        }
    })
}

fn simp_metrics(
    rows: &[SimpRow],
    outs: &[SimpOutput],
    prior: Option<&[f64; N_AREAS]>,
    sampler: &SamplerOptions,
) -> SimpMetrics {
    let n = rows.len().max(1) as f64;
    let keep = Area::Keep.index();
    let mut m = SimpMetrics {
        rows: rows.len() as u64,
        rows_per_area: [0; N_AREAS],
        accuracy: 0.0,
        brier: 0.0,
        keep_accuracy: 0.0,
        keep_brier: 0.0,
        prior_accuracy: prior.map(|_| 0.0),
        prior_brier: prior.map(|_| 0.0),
        confusion: [[0; N_AREAS]; N_AREAS],
        calibration: Calibration::new(10),
        ece: 0.0,
        ttlc_error: BinnedError::new(vec![0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 5.0, 6.0]),
        truth_passes_final_check: [0; N_AREAS],
        final_density_epsilon: sampler.final_density_epsilon,
        late_rows: 0,
        late_top_hits: 0,
        late_true_sampled: 0,
        min_weight: sampler.min_weight,
        ttlc_recent: SquaredError::default(),
    };
    let one_keep: [f64; N_AREAS] = std::array::from_fn(|a| (a == keep) as u8 as f64);
    for (r, o) in rows.iter().zip(outs) {
        m.rows_per_area[r.area] += 1;
        let best = metrics::argmax(&o.weights);
        m.confusion[r.area][best] += 1;
        m.accuracy += (best == r.area) as u8 as f64 / n;
        m.brier += metrics::brier(&o.weights, r.area) / n;
        m.keep_accuracy += (r.area == keep) as u8 as f64 / n;
        m.keep_brier += metrics::brier(&one_keep, r.area) / n;
        if let (Some(p), Some(acc), Some(br)) =
            (prior, m.prior_accuracy.as_mut(), m.prior_brier.as_mut())
        {
            let w = masked(p, &r.mask);
            *acc += (metrics::argmax(&w) == r.area) as u8 as f64 / n;
            *br += metrics::brier(&w, r.area) / n;
        }
        for a in (0..N_AREAS).filter(|&a| r.mask[a]) {
            m.calibration.add(o.weights[a], a == r.area);
        }
        let truth_density = o.gmms[r.area].conditional_s_given_t(r.y_t).density(r.y_s);
        m.truth_passes_final_check[r.area] +=
            (truth_density >= sampler.final_density_epsilon) as u64;
        if r.lane_change {
            let t = o.gmms[r.area].marginal_t().mean();
            m.ttlc_error.add(r.y_t, t - r.y_t);
            if r.y_t <= TTLC_RMSE_S + 1e-9 {
                m.ttlc_recent.add(t - r.y_t);
            }
            if r.y_t <= LATE_S + 1e-9 {
                m.late_rows += 1;
                m.late_top_hits += (best == r.area) as u64;
                m.late_true_sampled += (o.weights[r.area] >= sampler.min_weight) as u64;
            }
        }
    }
    m.ece = m.calibration.ece();
    m
}

/// Table I errors and the extra metrics of one case's samples.
fn score_case(c: &Case, s: &AreaSamples, opts: &EvalOptions) -> ModelCell {
    let mut cell = ModelCell {
        cases: 1,
        cases_with_reference: c.truth_ref.is_some() as u64,
        samples: s.samples.len() as u64,
        redrawn: s.samples.iter().filter(|t| t.redrawn()).count() as u64,
        redraws: s.redraws,
        ..Default::default()
    };
    let lateral_speed = |p: &[f32; 3]| [p[0] as f64, p[2] as f64];
    for t in &s.samples {
        let pred = t.pred.iter().take(c.steps).map(lateral_speed);
        cell.errors.add_pred(pred, &c.truth_pred);
        if let Some(tr) = &c.truth_ref {
            cell.errors
                .add_ref(t.reference.iter().take(c.steps).map(lateral_speed), tr);
        }
    }
    let truth: Vec<[f64; 2]> = c.truth_pred.iter().map(|p| [p[0], p[1]]).collect();
    let paths: Vec<Vec<[f64; 2]>> = s
        .samples
        .iter()
        .map(|t| t.pred.iter().map(|p| [p[0] as f64, p[1] as f64]).collect())
        .collect();
    let k = opts.k.min(paths.len());
    if let Some((ade, fde)) = metrics::min_ade_fde(&paths[..k], &truth) {
        cell.min_ade_sum = ade;
        cell.min_fde_sum = fde;
        cell.misses = (fde > opts.miss_threshold_m) as u64;
    }
    if !paths.is_empty() {
        let nll: f64 = (0..c.steps)
            .map(|j| {
                let pts: Vec<[f64; 2]> = paths.iter().filter_map(|p| p.get(j).copied()).collect();
                metrics::gaussian_nll(&pts, truth[j], opts.nll_regularisation)
            })
            .sum::<f64>()
            / c.steps as f64;
        cell.nll_sum = nll;
    }
    cell
}

/// A vehicle's start for the baselines.
fn start_of(a: &Agent) -> Start {
    Start {
        x: a.x,
        y: a.y,
        lateral_velocity: a.lateral_velocity,
        speed: a.speed,
        acceleration: a.acceleration,
    }
}

/// A baseline's prediction of P on one case: (x, y, speed) per step.
fn baseline_pred(c: &Case, b: Baseline) -> Vec<[f64; 3]> {
    let crossing = c.lab.areas[c.lab.area.index()]
        .crossing_mark
        .filter(|_| c.row != Row::Keep)
        .map(|mark| Crossing {
            mark,
            time: c.steps as f64 * DT,
        });
    baselines::predict(b, &start_of(&Agent::of(&c.lab.pred)), crossing, c.steps, DT)
}

/// A baseline's errors on one case.
fn score_baseline(c: &Case, b: Baseline) -> BaselineCell {
    let mut cell = BaselineCell {
        cases: 1,
        ..Default::default()
    };
    let lateral_speed = |p: [f64; 3]| [p[0], p[2]];
    cell.errors.add_pred(
        baseline_pred(c, b).into_iter().map(lateral_speed),
        &c.truth_pred,
    );
    if let Some(tr) = &c.truth_ref {
        // The reference keeps its lane: the lane-change baseline holds its lateral position.
        let r = baselines::predict(b, &start_of(&c.lab.reference), None, c.steps, DT);
        cell.errors.add_ref(r.into_iter().map(lateral_speed), tr);
    }
    cell
}

/// What a planner gets: the service asked for K samples over the case's horizon (every area,
/// N_s split by SIMP's weights, full-horizon roll-outs), scored against the truth, beside
/// constant velocity and constant acceleration on the same cases.
fn served_scores(
    predictors: &Predictors,
    cases: &[Case],
    case_fold: &[Option<usize>],
    opts: &EvalOptions,
) -> Result<BTreeMap<String, Vec<Option<ServedCell>>>> {
    let mut cells: BTreeMap<(Row, usize), ServedCell> = BTreeMap::new();
    for (i, c) in cases.iter().enumerate() {
        let req = ValidRequest {
            scene: c.lab.scene.clone(),
            targets: vec![c.lab.pred.id],
            samples: opts.k,
            horizon_steps: c.steps,
            seed: sampler::task_seed(opts.seed, i, N_AREAS),
            sampler: opts.sampler,
            output: OutputOptions {
                samples_per_area: None,
                fields: vec![Field::X, Field::Y],
                include_reference: false,
                summaries: false,
                decimals: None,
            },
        };
        let resp = predictors.of(case_fold[i]).predict(&req)?;
        let mut cell = ServedCell {
            cases: 1,
            ..Default::default()
        };
        let truth: Vec<[f64; 2]> = c.truth_pred.iter().map(|p| [p[0], p[1]]).collect();
        let mut paths: Vec<Vec<[f64; 2]>> = Vec::new();
        let true_number = c.lab.area.number();
        for t in &resp.predictions {
            let best = t
                .areas
                .iter()
                .max_by(|a, b| a.weight.total_cmp(&b.weight))
                .map(|a| a.area);
            cell.top_area_hits += (best == Some(true_number)) as u64;
            for a in &t.areas {
                for smp in a.samples.iter().flatten() {
                    cell.samples += 1;
                    cell.true_area_samples += (a.area == true_number) as u64;
                    if let (Some(x), Some(y)) = (&smp.pred.x, &smp.pred.y) {
                        paths.push(
                            x.iter()
                                .zip(y)
                                .map(|(&x, &y)| [x as f64, y as f64])
                                .collect(),
                        );
                    }
                }
            }
        }
        // Each sample against the truth (every sample covers the whole horizon).
        let scored: Vec<(f64, f64)> = paths
            .iter()
            .filter(|p| !p.is_empty())
            .map(|p| metrics::ade_fde(p, &truth[..p.len().min(truth.len())]))
            .collect();
        let xy =
            |b| -> Vec<[f64; 2]> { baseline_pred(c, b).iter().map(|p| [p[0], p[1]]).collect() };
        (cell.cv_ade_sum, cell.cv_fde_sum) =
            metrics::ade_fde(&xy(Baseline::ConstantVelocity), &truth);
        (cell.ca_ade_sum, cell.ca_fde_sum) =
            metrics::ade_fde(&xy(Baseline::ConstantAcceleration), &truth);
        if let (Some(ade), Some(fde)) = (
            scored.iter().map(|s| s.0).reduce(f64::min),
            scored.iter().map(|s| s.1).reduce(f64::min),
        ) {
            cell.min_ade_sum = ade;
            cell.min_fde_sum = fde;
            cell.misses = (fde > opts.miss_threshold_m) as u64;
        }
        cells.entry((c.row, c.horizon)).or_default().merge(&cell);
    }
    Ok([Row::Keep, Row::Yield, Row::Pass]
        .iter()
        .map(|&r| {
            (
                row_key(r).to_string(),
                (0..HORIZONS.len())
                    .map(|h| cells.get(&(r, h)).copied())
                    .collect(),
            )
        })
        .collect())
}

/// Fig. 3-like scenes: the served prediction (every area, the served sampler) at 4, 3, 2 and
/// 1 s before the crossing of a few held-out lane changes, with the truth.
fn scene_plots(
    predictors: &Predictors,
    cases: &[Case],
    case_event: &[usize],
    case_fold: &[Option<usize>],
    opts: &EvalOptions,
) -> Result<Vec<(String, Vec<ScenePlot>)>> {
    // Events with a 4 s case and a real reference, alternating yield and pass.
    let mut chosen: Vec<usize> = Vec::new();
    for want in [Row::Yield, Row::Pass]
        .iter()
        .cycle()
        .take(opts.plot_events * 2)
    {
        if chosen.len() >= opts.plot_events {
            break;
        }
        let pick = (0..cases.len()).find(|&i| {
            let c = &cases[i];
            c.row == *want
                && c.horizon == 0
                && c.truth_ref.is_some()
                && !chosen
                    .iter()
                    .any(|&j| cases[j].lab.pred.id == c.lab.pred.id)
        });
        chosen.extend(pick);
    }
    let mut out = Vec::new();
    for &i in &chosen {
        let ev = case_event[i];
        let mut panels = Vec::new();
        for hi in [0usize, 1, 2, 4] {
            let Some(j) = (0..cases.len()).find(|&j| case_event[j] == ev && cases[j].horizon == hi)
            else {
                continue;
            };
            panels.push(scene_plot(predictors.of(case_fold[j]), &cases[j], opts)?);
        }
        let c = &cases[i];
        out.push((
            format!(
                "vehicle {} ({} area {})",
                c.lab.pred.id,
                row_key(c.row),
                c.lab.area.number()
            ),
            panels,
        ));
    }
    Ok(out)
}

fn scene_plot(predictor: &Predictor, c: &Case, opts: &EvalOptions) -> Result<ScenePlot> {
    let horizon_steps = 40;
    let req = ValidRequest {
        scene: c.lab.scene.clone(),
        targets: vec![c.lab.pred.id],
        samples: opts.samples,
        horizon_steps,
        seed: opts.seed,
        sampler: opts.sampler,
        output: OutputOptions::default(),
    };
    let resp = predictor.predict(&req)?;
    let mut samples = Vec::new();
    let mut weights = [0.0; N_AREAS];
    for t in &resp.predictions {
        for a in &t.areas {
            if let Some(w) = weights.get_mut(a.area as usize - 1) {
                *w = a.weight;
            }
            for s in a.samples.iter().flatten() {
                let xy = |tr: &crate::api::Track| -> Vec<(f64, f64)> {
                    match (&tr.x, &tr.y) {
                        (Some(x), Some(y)) => x
                            .iter()
                            .zip(y)
                            .map(|(&x, &y)| (x as f64, y as f64))
                            .collect(),
                        _ => vec![],
                    }
                };
                let r = s.reference.as_ref().map(xy).unwrap_or_default();
                samples.push(PlottedSample {
                    area: a.area,
                    pred: xy(&s.pred),
                    reference: r,
                });
            }
        }
    }
    let reference_id = c.lab.reference.id;
    let vehicles = c
        .lab
        .scene
        .vehicles
        .iter()
        .filter(|v| (v.y - c.lab.pred.y).abs() < 80.0)
        .map(|v| {
            let role = if v.id == c.lab.pred.id {
                Role::Pred
            } else if Some(v.id) == reference_id {
                Role::Reference
            } else {
                Role::Other
            };
            (v.x, v.y, v.length, v.width, role)
        })
        .collect();
    Ok(ScenePlot {
        title: format!("{:.1} s before the crossing", c.steps as f64 * DT),
        markings: c.lab.scene.road.markings().to_vec(),
        vehicles,
        samples,
        weights,
        truth_pred: c.truth_pred.iter().map(|p| (p[0], p[1])).collect(),
        truth_ref: c.truth_ref.iter().flatten().map(|p| (p[0], p[1])).collect(),
    })
}
