//! scenecast-eval, `scenecast eval`: held-out events in, the paper's Table I and more out.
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
pub mod full_horizon;
pub mod metrics;
pub mod plots;
mod protocol;
pub mod report;
mod scoring;
pub mod spread_calibration;

use metrics::{BinnedError, Calibration, SquaredError};
use scenecast_core::api::{OutputOptions, ValidRequest};
use scenecast_core::areas::{Area, MotionModel, N_AREAS};
use scenecast_core::error::Result;
use scenecast_core::features::{N_SIMP_FEATURES, StateLayout};
use scenecast_core::models::ModelSet;
use scenecast_core::net::NetLoader;
use scenecast_core::predictor::Predictor;
use scenecast_core::sampler::{self, DT, SamplerOptions};
use scenecast_core::simp::SimpOutput;
use scenecast_core::simp_calibration::SimpCalibration;
use scenecast_data::prepare::Summary;
use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use protocol::{
    CalibrationUse, Case, DecoderUse, LabelledData, Predictors, ServiceKey, SimpRow, SpreadUse,
    count_out_of_distribution, label_prepared, predict_raw_chunked, trained_on, training_prior,
};
use scoring::{baseline_cells, model_cells, served_scores, simp_metrics, tables, verdict};

/// Prediction horizons of Table I (s).
pub const HORIZONS: [f64; 6] = [4.0, 3.0, 2.0, 1.5, 1.0, 0.5];

/// Steps of the horizon the full-horizon scores post (4 s), whatever the case's crossing.
pub const FULL_HORIZON_STEPS: usize = 40;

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
    /// Diagnostic (docs/motion-models.md, "What limits 4 s"): Table I's lane-change samples
    /// take T = the true time to the crossing plus this offset (s) instead of SIMP's draw. The
    /// served prediction's section is left as served.
    pub ttlc_from_truth: Option<f64>,
    /// Only the events of these sources (file stems): one fold of a k-fold run, whose models
    /// were trained without it (docs/motion-models.md, "Decoders trained on real rows").
    pub sources: Option<BTreeSet<String>>,
    /// Samples of each request the full-horizon scores post (a planner's default, 128).
    pub full_samples: usize,
    /// Where to write the full-horizon requests with their truths (JSON lines), to post them
    /// over HTTP (`scripts/eval-over-http`).
    pub requests_out: Option<std::path::PathBuf>,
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
            ttlc_from_truth: None,
            sources: None,
            full_samples: 128,
            requests_out: None,
        }
    }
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
    /// Per true area: the sum of the rows' Brier scores (for [`SimpMetrics::at_keep_share`]).
    pub brier_sum_per_area: [f64; N_AREAS],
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
    /// Accuracy and Brier score with the keep rows weighted to share `keep_share` of the rows
    /// and the lane-change rows the rest (each group keeping its own scores); `None` without
    /// rows of both kinds.
    pub fn at_keep_share(&self, keep_share: f64) -> Option<(f64, f64)> {
        let keep = Area::Keep.index();
        let n_keep = self.rows_per_area[keep] as f64;
        let n_change = (self.rows - self.rows_per_area[keep]) as f64;
        if n_keep == 0.0 || n_change == 0.0 {
            return None;
        }
        let hits_keep = self.confusion[keep][keep] as f64;
        let hits_change: f64 = (0..N_AREAS)
            .filter(|&a| a != keep)
            .map(|a| self.confusion[a][a] as f64)
            .sum();
        let brier_keep = self.brier_sum_per_area[keep];
        let brier_change = self.brier_sum_per_area.iter().sum::<f64>() - brier_keep;
        let mix = |k: f64, c: f64| keep_share * k / n_keep + (1.0 - keep_share) * c / n_change;
        Some((mix(hits_keep, hits_change), mix(brier_keep, brier_change)))
    }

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

/// The frame balance a planner meets on the evaluated traffic: it asks at every frame of every
/// vehicle, where the protocol takes one keep window per vehicle but every lane change, so the
/// events' own mix of keep and lane-change frames depends on how long the tracks are
/// (docs/simp-calibration.md, "What it costs on simulated traffic").
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PlannerBalance {
    /// Frames of every track of the evaluated sources.
    pub vehicle_frames: u64,
    /// Lane changes in those sources (every split).
    pub lane_changes: u64,
    /// Share of the vehicle-frames with no crossing within SIMP's window: 1 - lane changes x
    /// the window's frames / vehicle-frames, at least 0.
    pub keep_share: f64,
}

impl PlannerBalance {
    /// The balance of `lane_changes` crossings over `vehicle_frames` frames.
    pub fn new(vehicle_frames: u64, lane_changes: u64) -> PlannerBalance {
        let window = scenecast_data::events::LANE_CHANGE_WINDOW as f64;
        let changing = (lane_changes as f64 * window / vehicle_frames.max(1) as f64).min(1.0);
        PlannerBalance {
            vehicle_frames,
            lane_changes,
            keep_share: 1.0 - changing,
        }
    }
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
    /// Only these sources' events (one fold of a k-fold run), if set.
    pub sources: Option<BTreeSet<String>>,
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
    /// Table I's T: the true time to the crossing plus this offset (s), if set (a diagnostic).
    pub ttlc_from_truth: Option<f64>,
    /// Horizons (s).
    pub horizons: Vec<f64>,
    /// Per (row, horizon index).
    pub models: ModelTable,
    /// Per (baseline, event row: keep, yield, pass, lane_changes) and horizon index.
    pub baselines: BaselineTable,
    /// The served prediction with K samples, per (event row: keep, yield, pass) and horizon.
    pub served: BTreeMap<String, Vec<Option<ServedCell>>>,
    /// The served mixture scored as a distribution over the whole 4 s.
    pub full_horizon: full_horizon::FullHorizon,
    /// Per model row: every (vehicle, quantity, horizon) cell against the better of constant
    /// velocity and constant acceleration on the same cases.
    pub verdicts: BTreeMap<String, Verdict>,
    /// Upper module.
    pub simp: SimpMetrics,
    /// Which SIMP calibration the frames were evaluated with.
    pub simp_calibration: String,
    /// Which decoders the cases were rolled out with.
    pub decoders: String,
    /// The upper module without its calibration, on the same frames.
    pub simp_uncalibrated: SimpMetrics,
    /// Frames whose SIMP input the service would flag out of distribution, and how often each
    /// feature was flagged (None: the models record no training ranges).
    pub out_of_distribution: Option<(u64, BTreeMap<String, u64>)>,
    /// Frames beyond the speeds of their SIMP calibration: (weights' correction applied in
    /// part, not at all); None without a calibration.
    pub beyond_calibration: Option<(u64, u64)>,
    /// The frame balance a planner meets on this traffic, for SIMP's scores at it.
    pub planner_balance: PlannerBalance,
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

/// Runs the evaluation of the prepared data in `prepared` with `models` (`loader` reads the
/// per-fold decoders, where the manifest has them for this data).
pub fn evaluate(
    prepared: &Path,
    models: Arc<ModelSet>,
    loader: &dyn NetLoader,
    opts: &EvalOptions,
) -> Result<Report> {
    let started = Instant::now();
    let LabelledData {
        summary,
        event_counts,
        simp_rows,
        cases,
        case_row,
        case_event,
        planner_balance,
    } = label_prepared(prepared, opts.split, opts.sources.as_ref())?;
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
        beyond_calibration,
    } = simp_phase(&models, &summary, &simp_rows, opts)?;
    let case_fold: Vec<Option<usize>> = case_row.iter().map(|&r| calibration.row_fold[r]).collect();
    let decoders = DecoderUse::new(&models, &summary, &calibration, loader)?;
    let case_models: Vec<&ModelSet> = case_fold
        .iter()
        .map(|&k| decoders.of(&models, k).as_ref())
        .collect();
    let model_cells = model_cells(&case_models, &case_fold, &cases, &case_row, &simp_out, opts)?;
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
    let spread = SpreadUse::new(&models, &summary, &calibration)?;
    let case_key: Vec<ServiceKey> = cases
        .iter()
        .zip(&case_fold)
        .map(|(c, &fold)| Ok((fold, spread.fold_of(&c.source)?)))
        .collect::<Result<_>>()?;
    let predictors = Predictors::new(&models, &calibration, &decoders, &spread, &case_key)?;
    // The samples as drawn beside the calibrated ones, where a calibration applies.
    let raw_predictors = (spread.served.is_some())
        .then(|| {
            Predictors::new(
                &models,
                &calibration,
                &decoders,
                &SpreadUse::none(),
                &case_key,
            )
        })
        .transpose()?;
    let served = served_scores(&predictors, &cases, &case_key, opts)?;
    let full_horizon = full_horizon::full_horizon(
        &predictors,
        raw_predictors.as_ref(),
        &spread.description,
        &cases,
        &case_key,
        opts,
    )?;
    let scenes = scene_plots(&predictors, &cases, &case_event, &case_key, opts)?;
    Ok(Report {
        verdicts,
        title: opts.title.clone(),
        prepared: prepared.display().to_string(),
        data_sha256: summary.data_sha256,
        trained_on_this_data,
        trained_on_more,
        split: opts.split,
        sources: opts.sources.clone(),
        model_version: models.manifest.model_version.clone(),
        events: event_counts,
        samples: opts.samples,
        k: opts.k,
        miss_threshold_m: opts.miss_threshold_m,
        nll_regularisation: opts.nll_regularisation,
        seed: opts.seed,
        ttlc_from_truth: opts.ttlc_from_truth,
        horizons: HORIZONS.to_vec(),
        models: models_out,
        baselines: baselines_out,
        served,
        full_horizon,
        simp,
        simp_calibration: calibration.description,
        decoders: decoders.description,
        simp_uncalibrated,
        out_of_distribution,
        beyond_calibration,
        planner_balance,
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
    beyond_calibration: Option<(u64, u64)>,
}

/// SIMP once over every frame; the cases read their frame's output.
fn simp_phase(
    models: &ModelSet,
    summary: &Summary,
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
    // Frames whose calibration applied in part, and not at all (none without a calibration).
    let beyond_calibration = simp_out.iter().filter_map(|o| o.calibration_strength).fold(
        None,
        |n: Option<(u64, u64)>, s| {
            let (part, none) = n.unwrap_or_default();
            Some((part + (s < 1.0) as u64, none + (s == 0.0) as u64))
        },
    );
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
        beyond_calibration,
    })
}

/// Our cells by row key, one per horizon (the report's `models`).
pub type ModelTable = BTreeMap<String, Vec<Option<ModelCell>>>;
/// Each baseline's cells by row key, one per horizon (the report's `baselines`).
pub type BaselineTable = BTreeMap<String, BTreeMap<String, Vec<Option<BaselineCell>>>>;

/// Fig. 3-like scenes: the served prediction (every area, the served sampler) at 4, 3, 2 and
/// 1 s before the crossing of a few held-out lane changes, with the truth.
fn scene_plots(
    predictors: &Predictors,
    cases: &[Case],
    case_event: &[usize],
    case_key: &[ServiceKey],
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
            panels.push(scene_plot(predictors.of(case_key[j]), &cases[j], opts)?);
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
        ego: None,
        what_if: vec![],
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
                let xy = |tr: &scenecast_core::api::Track| -> Vec<(f64, f64)> {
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Metrics of four frames, by hand: two keep (one right, Brier 0.1 and 1.5), one
    /// left-behind (right, 0.2), one right-ahead (called keep, 1.8).
    fn four_frames() -> SimpMetrics {
        let keep = Area::Keep.index();
        let mut confusion = [[0; N_AREAS]; N_AREAS];
        confusion[keep][keep] = 1;
        confusion[keep][0] = 1;
        confusion[0][0] = 1;
        confusion[3][keep] = 1;
        let mut rows_per_area = [0; N_AREAS];
        rows_per_area[keep] = 2;
        rows_per_area[0] = 1;
        rows_per_area[3] = 1;
        let mut brier_sum_per_area = [0.0; N_AREAS];
        brier_sum_per_area[keep] = 1.6;
        brier_sum_per_area[0] = 0.2;
        brier_sum_per_area[3] = 1.8;
        SimpMetrics {
            rows: 4,
            rows_per_area,
            accuracy: 0.5,
            brier: 0.9,
            keep_accuracy: 0.5,
            keep_brier: 1.0,
            brier_sum_per_area,
            prior_accuracy: None,
            prior_brier: None,
            confusion,
            calibration: Calibration::new(10),
            ece: 0.0,
            ttlc_error: BinnedError::new(vec![0.0, 1.0]),
            truth_passes_final_check: [0; N_AREAS],
            final_density_epsilon: 0.0,
            late_rows: 0,
            late_top_hits: 0,
            late_true_sampled: 0,
            min_weight: 0.01,
            ttlc_recent: SquaredError::default(),
        }
    }

    #[test]
    fn scores_at_a_keep_share_by_hand() {
        let m = four_frames();
        // At the frames' own balance the weighted scores are the plain ones.
        let (acc, brier) = m.at_keep_share(0.5).unwrap();
        assert!((acc - 0.5).abs() < 1e-12 && (brier - 0.9).abs() < 1e-12);
        // Keep 0.9: accuracy 0.9 * 1/2 + 0.1 * 1/2; Brier 0.9 * 1.6/2 + 0.1 * 2.0/2.
        let (acc, brier) = m.at_keep_share(0.9).unwrap();
        assert!((acc - 0.5).abs() < 1e-12, "{acc}");
        assert!((brier - 0.82).abs() < 1e-12, "{brier}");
        // Keep 0.1: Brier 0.1 * 0.8 + 0.9 * 1.0.
        let (_, brier) = m.at_keep_share(0.1).unwrap();
        assert!((brier - 0.98).abs() < 1e-12, "{brier}");
        let mut only_keep = m.clone();
        only_keep.rows = 2;
        only_keep.rows_per_area = [0, 0, 0, 0, 2];
        assert_eq!(only_keep.at_keep_share(0.9), None);
    }

    #[test]
    fn planner_balance_by_hand() {
        // 5 crossings x 60 frames of 1000: 0.7 keep.
        assert!((PlannerBalance::new(1000, 5).keep_share - 0.7).abs() < 1e-12);
        // More crossing frames than frames: none keep; no frames at all: all keep.
        assert_eq!(PlannerBalance::new(100, 5).keep_share, 0.0);
        assert_eq!(PlannerBalance::new(0, 0).keep_share, 1.0);
    }
}
