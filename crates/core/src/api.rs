//! Wire types of `POST /predict` (and the `predict` CLI): the request, its validation into
//! trusted values, and the response. `openapi.yaml` describes the same shapes.

use crate::error::{Error, Result};
use crate::out_of_distribution::OutOfRange;
use crate::sampler::{Redraws, SamplerOptions, StepSummary};
use crate::scene::{Scene, SceneInput, SceneLimits};
use serde::{Deserialize, Serialize};

/// Default of [`RequestLimits::max_targets`].
pub const DEFAULT_MAX_TARGETS: usize = 32;
/// Default of [`RequestLimits::max_samples`].
pub const DEFAULT_MAX_SAMPLES: usize = 1024;
/// Default of [`RequestLimits::max_horizon`] (s).
pub const DEFAULT_MAX_HORIZON_S: f64 = 8.0;

/// Limits on what one request may ask for; configurable on the command line (whose defaults
/// are these constants, so `RequestLimits::default()` is the served default).
#[derive(Debug, Clone, Copy)]
pub struct RequestLimits {
    /// Scene limits (vehicles, lanes).
    pub scene: SceneLimits,
    /// Most targets per request.
    pub max_targets: usize,
    /// Most samples N_s per target.
    pub max_samples: usize,
    /// Longest horizon (s).
    pub max_horizon: f64,
    /// Most decoder rows a request may cost in the worst case ([`ValidRequest::worst_case_rows`]).
    pub max_request_rows: u64,
    /// Largest response body a request may ask for ([`ValidRequest::estimated_response_bytes`]).
    pub max_response_bytes: u64,
    /// Most candidate plans of the ego per request.
    pub max_plans: usize,
}

impl Default for RequestLimits {
    fn default() -> Self {
        RequestLimits {
            scene: SceneLimits::default(),
            max_targets: DEFAULT_MAX_TARGETS,
            max_samples: DEFAULT_MAX_SAMPLES,
            max_horizon: DEFAULT_MAX_HORIZON_S,
            max_request_rows: DEFAULT_MAX_REQUEST_ROWS,
            max_response_bytes: DEFAULT_MAX_RESPONSE_BYTES,
            max_plans: DEFAULT_MAX_PLANS,
        }
    }
}

/// Default of [`RequestLimits::max_plans`]: a planner's candidate set of one cycle.
pub const DEFAULT_MAX_PLANS: usize = 8;

/// Default of [`RequestLimits::max_request_rows`]: 32 targets x 256 samples x 4 s with the
/// default redraw bounds fit (43 M); 32 x 1,024 x 8 s do not (346 M). Actual cost is a small
/// fraction of the bound (redraws are rare), docs/reliability.md.
pub const DEFAULT_MAX_REQUEST_ROWS: u64 = 50_000_000;

/// Default of [`RequestLimits::max_response_bytes`] (32 MiB): 16 targets x 1,024 samples x 4 s
/// with every field fit, 32 targets x 1,024 x 8 s (about 124 MB) do not.
pub const DEFAULT_MAX_RESPONSE_BYTES: u64 = 32 << 20;

/// Seeds the server draws stay below 2^53, so a client that reads JSON numbers as doubles
/// (JavaScript) can send them back unchanged.
pub const MAX_SERVER_SEED: u64 = (1 << 53) - 1;

/// Which per-step fields a returned trajectory carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Field {
    /// Lateral position.
    X,
    /// Longitudinal position.
    Y,
    /// Speed.
    Speed,
}

/// Most decimal places `output.decimals` may ask for; an f32 position carries no more.
pub const MAX_DECIMALS: u32 = 6;

/// What comes back, so a caller pays only for what it reads.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OutputOptions {
    /// Trajectories returned per area (the first ones drawn); `null` returns all, 0 none.
    pub samples_per_area: Option<usize>,
    /// Per-step fields of returned trajectories.
    pub fields: Vec<Field>,
    /// Whether trajectories include the reference vehicle.
    pub include_reference: bool,
    /// Whether each area carries the per-step mean and covariance of P's position.
    pub summaries: bool,
    /// Decimal places kept in returned trajectory points (`None`: every digit of the f32).
    /// Two places (cm, cm/s) make the default 16-target response about a third smaller.
    pub decimals: Option<u32>,
}

impl Default for OutputOptions {
    fn default() -> Self {
        OutputOptions {
            samples_per_area: None,
            fields: vec![Field::X, Field::Y, Field::Speed],
            include_reference: true,
            summaries: true,
            decimals: None,
        }
    }
}

/// Body of `POST /predict`.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct PredictRequest {
    /// The scene snapshot.
    pub scene: SceneInput,
    /// Vehicles to predict; every vehicle when absent.
    #[serde(default)]
    pub targets: Option<Vec<u64>>,
    /// Samples N_s per target.
    #[serde(default = "default_samples")]
    pub samples: usize,
    /// Prediction horizon (s).
    #[serde(default = "default_horizon")]
    pub horizon: f64,
    /// Seed; the same seed gives the same response. Drawn at random when absent (and reported).
    #[serde(default)]
    pub seed: Option<u64>,
    /// Algorithm 1 options.
    #[serde(default)]
    pub sampler: SamplerOptions,
    /// Response shaping.
    #[serde(default)]
    pub output: OutputOptions,
    /// The autonomous car and its candidate plans: one more prediction set per plan.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ego: Option<crate::ego_plan::EgoInput>,
    /// Per-target what-if options (the paper's Section IV-C tests).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub what_if: Vec<crate::what_if::WhatIfInput>,
}

fn default_samples() -> usize {
    128
}
fn default_horizon() -> f64 {
    4.0
}

/// A request after validation.
#[derive(Debug, Clone)]
pub struct ValidRequest {
    /// The scene.
    pub scene: Scene,
    /// Target ids, in request order.
    pub targets: Vec<u64>,
    /// N_s.
    pub samples: usize,
    /// Horizon in steps of 0.1 s.
    pub horizon_steps: usize,
    /// Seed used.
    pub seed: u64,
    /// Sampler options.
    pub sampler: SamplerOptions,
    /// Output options.
    pub output: OutputOptions,
    /// The ego and its plans, when given.
    pub ego: Option<crate::ego_plan::EgoPlans>,
    /// What-if options per target, in target order; a target past its end has none.
    pub what_if: Vec<crate::what_if::WhatIf>,
}

impl PredictRequest {
    /// Parses a JSON body, naming the offending field on failure.
    pub fn from_json(body: &[u8]) -> Result<PredictRequest> {
        let de = &mut serde_json::Deserializer::from_slice(body);
        let req: PredictRequest = serde_path_to_error::deserialize(&mut *de).map_err(|e| {
            let path = e.path().to_string();
            let inner = e.into_inner();
            match inner.classify() {
                serde_json::error::Category::Data => Error::field(
                    if path == "." {
                        "body".to_string()
                    } else {
                        path
                    },
                    strip_position(&inner.to_string()),
                ),
                _ if path != "." && non_finite_at(body, inner.line(), inner.column()) => {
                    Error::field(
                        path,
                        "must be a finite number (NaN and Infinity are not JSON numbers)",
                    )
                }
                _ => Error::MalformedJson {
                    line: inner.line(),
                    column: inner.column(),
                    reason: strip_position(&inner.to_string()),
                },
            }
        })?;
        // One JSON value and nothing after it but whitespace: a second object, text or NUL
        // padding after the body is a malformed body, not ignored.
        de.end().map_err(|e| Error::MalformedJson {
            line: e.line(),
            column: e.column(),
            reason: "bytes after the JSON body".into(),
        })?;
        Ok(req)
    }

    /// Checks everything against the limits and the scene, in this order: the scene, the
    /// targets, the sizes (samples, horizon), the sampler's and the output's options, and what
    /// the whole request may cost.
    pub fn validate(self, limits: &RequestLimits) -> Result<ValidRequest> {
        let scene = Scene::validate(self.scene, &limits.scene)?;
        let ego_id = self.ego.as_ref().map(|e| e.id);
        let targets = check_targets(&scene, self.targets, ego_id, limits)?;
        check_sizes(self.samples, self.horizon, limits)?;
        self.sampler.check()?;
        self.output.check()?;
        let horizon_steps = (self.horizon * crate::sampler::SAMPLING_RATE_HZ).round() as usize;
        let ego = self
            .ego
            .map(|e| {
                e.validate(
                    &scene,
                    &targets,
                    horizon_steps,
                    limits.max_plans,
                    limits.max_horizon,
                )
            })
            .transpose()?;
        let what_if = crate::what_if::validate(&scene, &targets, self.what_if, &self.sampler)?;
        let valid = ValidRequest {
            scene,
            targets,
            samples: self.samples,
            horizon_steps,
            seed: self
                .seed
                .unwrap_or_else(|| rand::random::<u64>() & MAX_SERVER_SEED),
            sampler: self.sampler,
            output: self.output,
            ego,
            what_if,
        };
        valid.check_cost(limits)?;
        Ok(valid)
    }
}

/// The targets: every vehicle but the ego when none are named; else each named once, present
/// in the scene, not the ego (which follows its plans), and no more than the limit.
fn check_targets(
    scene: &Scene,
    targets: Option<Vec<u64>>,
    ego: Option<u64>,
    limits: &RequestLimits,
) -> Result<Vec<u64>> {
    let targets = match targets {
        None => scene
            .vehicles
            .iter()
            .map(|v| v.id)
            .filter(|&id| Some(id) != ego)
            .collect::<Vec<_>>(),
        Some(t) => {
            if t.is_empty() {
                return Err(Error::field(
                    "targets",
                    "must name at least one vehicle (omit it to predict every vehicle)",
                ));
            }
            let mut seen = std::collections::HashSet::new();
            for (i, id) in t.iter().enumerate() {
                if scene.get(*id).is_none() {
                    return Err(Error::field(
                        format!("targets[{i}]"),
                        format!("no vehicle with id {id} in the scene"),
                    ));
                }
                if Some(*id) == ego {
                    return Err(Error::field(
                        format!("targets[{i}]"),
                        format!(
                            "vehicle {id} is the ego (ego.id): it follows its plans and is not predicted"
                        ),
                    ));
                }
                if !seen.insert(*id) {
                    return Err(Error::field(
                        format!("targets[{i}]"),
                        format!("vehicle {id} is listed twice"),
                    ));
                }
            }
            t
        }
    };
    if targets.len() > limits.max_targets {
        return Err(Error::limit(
            "targets",
            format!(
                "at most {} targets per request, got {}",
                limits.max_targets,
                targets.len()
            ),
        ));
    }
    Ok(targets)
}

/// N_s and the horizon within the limits.
fn check_sizes(samples: usize, horizon: f64, limits: &RequestLimits) -> Result<()> {
    if samples == 0 || samples > limits.max_samples {
        return Err(Error::limit(
            "samples",
            format!(
                "must be between 1 and {}, got {}",
                limits.max_samples, samples
            ),
        ));
    }
    if !horizon.is_finite() || horizon < 0.1 || horizon > limits.max_horizon {
        return Err(Error::limit(
            "horizon",
            format!(
                "must be between 0.1 and {} s, got {}",
                limits.max_horizon, horizon
            ),
        ));
    }
    Ok(())
}

impl SamplerOptions {
    /// Every option within its documented bounds (openapi.yaml), naming the first that is not.
    pub fn check(&self) -> Result<()> {
        let s = self;
        let in_range = |v: f64, lo: f64, hi: f64| v.is_finite() && v > lo && v <= hi;
        let checks: [(&str, bool, &str); 10] = [
            (
                "sampler.min_weight",
                (0.0..1.0).contains(&s.min_weight),
                "must be in [0, 1)",
            ),
            (
                "sampler.final_density_epsilon",
                s.final_density_epsilon.is_finite() && s.final_density_epsilon >= 0.0,
                "must be a finite number >= 0",
            ),
            (
                "sampler.max_step_redraws",
                s.max_step_redraws <= 100,
                "must be at most 100",
            ),
            (
                "sampler.max_sample_redraws",
                s.max_sample_redraws <= 20,
                "must be at most 20",
            ),
            (
                "sampler.max_ttlc_redraws",
                s.max_ttlc_redraws <= 100,
                "must be at most 100",
            ),
            (
                "sampler.max_ttlc",
                s.max_ttlc.is_finite() && s.max_ttlc >= 0.1 && s.max_ttlc <= 30.0,
                "must be between 0.1 and 30 s",
            ),
            (
                "sampler.limits.max_accel",
                in_range(s.limits.max_accel, 0.0, 20.0),
                "must be in (0, 20] m/s^2",
            ),
            (
                "sampler.limits.max_decel",
                in_range(s.limits.max_decel, 0.0, 20.0),
                "must be in (0, 20] m/s^2",
            ),
            (
                "sampler.limits.max_lateral_accel",
                in_range(s.limits.max_lateral_accel, 0.0, 20.0),
                "must be in (0, 20] m/s^2",
            ),
            (
                "sampler.limits.max_lateral_speed",
                in_range(s.limits.max_lateral_speed, 0.0, 10.0),
                "must be in (0, 10] m/s",
            ),
        ];
        match checks.into_iter().find(|c| !c.1) {
            Some((field, _, reason)) => Err(Error::field(field, reason)),
            None => Ok(()),
        }
    }
}

impl OutputOptions {
    /// The output options within their bounds.
    pub fn check(&self) -> Result<()> {
        if self.decimals.is_some_and(|d| d > MAX_DECIMALS) {
            return Err(Error::field(
                "output.decimals",
                format!("must be between 0 and {MAX_DECIMALS}"),
            ));
        }
        Ok(())
    }
}

impl ValidRequest {
    /// What the request may cost within the limits: its worst-case decoder rows and its
    /// estimated response size.
    fn check_cost(&self, limits: &RequestLimits) -> Result<()> {
        let rows = self.worst_case_rows();
        if rows > limits.max_request_rows {
            return Err(Error::limit(
                "samples",
                format!(
                    "this request may cost up to {rows} decoder rows ((targets + plans x targets with the ego as a neighbour) x samples x horizon steps x 2 x (1 + sampler.max_sample_redraws) x (1 + sampler.max_step_redraws)), over the limit of {}: ask for fewer samples, targets, plans or seconds of horizon, or lower the redraw bounds",
                    limits.max_request_rows
                ),
            ));
        }
        let bytes = self.estimated_response_bytes();
        if bytes > limits.max_response_bytes {
            return Err(Error::limit(
                "output",
                format!(
                    "the response would be about {:.1} MB, over the limit of {:.1} MB: return fewer trajectories (output.samples_per_area), fewer fields (output.fields, output.include_reference), fewer digits (output.decimals), or ask for fewer samples, targets or seconds of horizon",
                    bytes as f64 / 1e6,
                    limits.max_response_bytes as f64 / 1e6
                ),
            ));
        }
        Ok(())
    }

    /// Decoder rows without any redraw: one per sample and step (a pass after its insertion
    /// costs two). What the workers really do, give or take the redraws.
    /// With plans, each plan adds the rows of the targets it can touch (those with the ego
    /// among their neighbours), all of whose samples may fall in areas with the ego.
    pub fn nominal_rows(&self) -> u64 {
        let per_target = self.samples as u64 * self.horizon_steps as u64;
        let plan_rows = self.ego.as_ref().map_or(0, |e| {
            e.plans.len() as u64 * e.touched_targets as u64 * per_target
        });
        self.targets.len() as u64 * per_target + plan_rows
    }

    /// Prediction sets the response carries: the one without a plan, then one per plan (only
    /// the areas the ego takes part in are sampled again, but every set is returned whole).
    pub fn prediction_sets(&self) -> u64 {
        1 + self.ego.as_ref().map_or(0, |e| e.plans.len() as u64)
    }

    /// An upper bound on the decoder rows this request can cost: every row of every step
    /// redrawn `max_step_redraws` times and every sample redrawn whole `max_sample_redraws`
    /// times, two rows per step (a pass after insertion). Checked at admission.
    pub fn worst_case_rows(&self) -> u64 {
        let per = 2
            * (1 + self.sampler.max_sample_redraws as u64)
            * (1 + self.sampler.max_step_redraws as u64);
        self.nominal_rows().saturating_mul(per)
    }

    /// A generous estimate of the encoded response's size (bytes), from what the output
    /// options ask for; checked at admission so that no work is spent on an answer too large
    /// to send.
    pub fn estimated_response_bytes(&self) -> u64 {
        let steps = self.horizon_steps as u64;
        let o = &self.output;
        // "-123.4567," with the asked-for decimals; the shortest f32 form otherwise.
        let per_number = o.decimals.map_or(12, |d| d as u64 + 6);
        let tracks = 1 + o.include_reference as u64;
        let per_sample = 80 + o.fields.len() as u64 * steps * per_number * tracks;
        let returned = match o.samples_per_area {
            None => self.samples as u64,
            Some(k) => (k as u64 * crate::areas::N_AREAS as u64).min(self.samples as u64),
        };
        // Reference, TTLC and destination mixtures, the 2-D GMM, redraw counters.
        let per_area = 1500 + if o.summaries { steps * 7 * 13 } else { 0 };
        let per_target = 300 + crate::areas::N_AREAS as u64 * per_area + returned * per_sample;
        // A plan's set also carries the ego's track.
        let per_plan = 100 + steps * 3 * per_number;
        let sets = self.prediction_sets();
        400 + sets * self.targets.len() as u64 * per_target + (sets - 1) * per_plan
    }
}

/// Whether the parser stopped at a non-finite number (`NaN`, `Infinity`, `-Infinity`, which
/// Python's and JavaScript's encoders write) or one too large for a double (`1e999`): a value
/// of a field, named with a 422 rather than refused as a malformed body.
fn non_finite_at(body: &[u8], line: usize, column: usize) -> bool {
    let line_start: usize = body
        .split(|&b| b == b'\n')
        .take(line.saturating_sub(1))
        .map(|l| l.len() + 1)
        .sum();
    let at = (line_start + column.saturating_sub(1)).min(body.len());
    // The parser reports a too-large number at its end, a bad token at its start: take the
    // whole token around the position.
    let in_token = |b: &u8| b.is_ascii_alphanumeric() || b"+-.".contains(b);
    let start = body[..at]
        .iter()
        .rposition(|b| !in_token(b))
        .map_or(0, |i| i + 1);
    let end = body[start..]
        .iter()
        .position(|b| !in_token(b))
        .map_or(body.len(), |i| start + i);
    // Rust reads `NaN`, `Infinity`, `-Infinity` and `1e999` as the non-finite doubles they are.
    std::str::from_utf8(&body[start..end])
        .is_ok_and(|t| t.parse::<f64>().is_ok_and(|v| !v.is_finite()))
}

/// serde_json appends " at line L column C" to its messages; the JSON error body carries the
/// position separately, so it is cut off here.
fn strip_position(msg: &str) -> String {
    match msg.rfind(" at line ") {
        Some(i) => msg[..i].to_string(),
        None => msg.to_string(),
    }
}

/// A vehicle's per-step track in a returned sample; absent fields were not asked for.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct Track {
    /// Lateral positions (m).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub x: Option<Vec<f32>>,
    /// Longitudinal front positions (m).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub y: Option<Vec<f32>>,
    /// Speeds (m/s).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub speed: Option<Vec<f32>>,
}

/// One returned joint trajectory; point k is at t = (k + 1) * dt.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Sample {
    /// Sampled time to lane change T (s).
    pub ttlc: f32,
    /// Whether T falls inside the horizon (the final-state check applied at step T).
    pub reached: bool,
    /// Index of the first point after the insertion into the target lane (the points before
    /// it come from the lane-change model); absent for keep and when the sample did not
    /// insert within the horizon.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub insertion_step: Option<u32>,
    /// The predicted vehicle.
    pub pred: Track,
    /// The reference vehicle.
    #[serde(rename = "ref", skip_serializing_if = "Option::is_none")]
    pub reference: Option<Track>,
}

/// Summary of a 1-D mixture.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Distribution1 {
    /// Mixture mean.
    pub mean: f64,
    /// Mixture standard deviation.
    pub std: f64,
    /// 10 %, 50 % and 90 % quantiles.
    pub quantiles: [f64; 3],
    /// Components (alpha, mu, sigma).
    pub components: Vec<crate::gmm::Component1>,
}

impl From<&crate::gmm::Gmm1> for Distribution1 {
    fn from(g: &crate::gmm::Gmm1) -> Self {
        Distribution1 {
            mean: g.mean(),
            std: g.std(),
            quantiles: [g.quantile(0.1), g.quantile(0.5), g.quantile(0.9)],
            components: g.components.clone(),
        }
    }
}

/// The reference vehicle of an area.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Reference {
    /// Its id; `null` for a virtual vehicle standing for an open gap.
    pub id: Option<u64>,
    /// Whether it is virtual.
    #[serde(rename = "virtual")]
    pub is_virtual: bool,
    /// Lateral centre (m).
    pub x: f64,
    /// Front position (m).
    pub y: f64,
    /// Speed (m/s).
    pub speed: f64,
}

/// Redraw counters as reported (see [`Redraws`]).
pub type RedrawCounts = Redraws;

/// One insertion area of one target.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct AreaPrediction {
    /// Paper's area number, 1..=5.
    pub area: u8,
    /// Area name.
    pub name: String,
    /// Motion model.
    pub model: String,
    /// Whether the area exists; a masked area has weight 0 and nothing else.
    pub exists: bool,
    /// Why a masked area does not exist.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    /// SIMP weight w_a.
    pub weight: f64,
    /// Samples drawn, n_a.
    pub n_samples: usize,
    /// The reference vehicle.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reference: Option<Reference>,
    /// TTLC distribution: marginal of y_t (s).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ttlc: Option<Distribution1>,
    /// Destination distribution: marginal of y_s, P's front relative to the reference's (m).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub destination: Option<Distribution1>,
    /// The full 2-D mixture over [y_s, y_t].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gmm: Option<Vec<crate::gmm::Component2>>,
    /// Redraws while sampling this area.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub redraws: Option<RedrawCounts>,
    /// Per-step mean and covariance of P's position.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub summary: Option<StepSummary>,
    /// Returned samples.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub samples: Option<Vec<Sample>>,
    /// What a what-if option changed here: "weight", "model" (then `model` is the forced one)
    /// or "ttlc".
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub overridden: Vec<String>,
    /// In a plan's prediction set: whether the ego takes part in this area, so that its samples
    /// follow the plan (otherwise they are the samples without a plan).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub conditioned_on_plan: bool,
}

/// Everything about one target.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TargetPrediction {
    /// Vehicle id.
    pub id: u64,
    /// Its lane.
    pub lane: u32,
    /// The five areas, in area order.
    pub areas: Vec<AreaPrediction>,
    /// Redraws over all areas.
    pub redraws: RedrawCounts,
    /// SIMP inputs far outside the models' training data (empty when all are inside, or when
    /// the models record no training ranges): trust this prediction less.
    #[serde(default)]
    pub out_of_distribution: Vec<OutOfRange>,
    /// How much of the real-road calibration of SIMP's weights applies here: 1 at the speeds it
    /// was fitted on, 0 beyond them (the weights are then the network's own), between in the
    /// fade. Absent when the models carry no calibration.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration_strength: Option<f64>,
    /// How much of the real-road calibration of the samples' spread applies here (1: in full;
    /// docs/spread-calibration.md). Absent when the models carry none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spread_calibration_strength: Option<f64>,
    /// The state the prediction starts from, when the tracker estimated it from a history.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub state: Option<TrackedState>,
}

/// A vehicle's state as the tracker estimated it from its history.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
pub struct TrackedState {
    /// Lateral centre (m).
    pub x: f64,
    /// Front position (m).
    pub y: f64,
    /// Speed (m/s).
    pub speed: f64,
    /// Lateral velocity (m/s).
    pub lateral_velocity: f64,
    /// Acceleration (m/s^2).
    pub acceleration: f64,
}

/// The predictions given one candidate plan of the ego.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PlanPrediction {
    /// The plan's name, if it had one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// The ego's track over the horizon: the plan, held at its last speed and lateral position
    /// past its end (the fields `output.fields` asks for).
    pub ego: Track,
    /// One entry per target, in request order.
    pub predictions: Vec<TargetPrediction>,
}

/// Body of a successful `POST /predict`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PredictResponse {
    /// Model version from the manifest.
    pub model_version: String,
    /// Feature schema version.
    pub schema_version: u32,
    /// Seed used.
    pub seed: u64,
    /// Step of every trajectory (s).
    pub dt: f64,
    /// Horizon (s).
    pub horizon: f64,
    /// Samples per target.
    pub samples: usize,
    /// One entry per target, in request order: the predictions without a plan.
    pub predictions: Vec<TargetPrediction>,
    /// With `ego` in the request: one prediction set per plan, in plan order.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub plans: Vec<PlanPrediction>,
    /// Redraws over the whole request.
    pub redraws: RedrawCounts,
    /// Time spent computing (ms), excluding JSON encoding.
    pub compute_ms: f64,
}
