//! The served mixture judged as a distribution over the whole horizon. Each case is posted as
//! a planner posts it (the causal scene, one target, [`EvalOptions::full_samples`] samples, a
//! 4 s horizon, the request validated as the server validates it) and every area's samples,
//! allocated by SIMP's weights, are scored against the recorded truth at [`TIMES_S`] after the
//! start, past the lane crossing too: a planner uses all 4 s.
//!
//! Per group (a lane change h before its crossing for each h of Table I, keep, all) and per
//! axis (lateral x, longitudinal y): the CRPS of the samples' empirical distribution, the
//! coverage and width of its central 90 % interval, and the MAE of the samples' mean; beside
//! them the MAE of four point forecasts from the same causal state (constant velocity, the same
//! with no lateral speed, constant acceleration, an IDM follower of the observed leader). A
//! point forecast's CRPS is its MAE, so skill = CRPS / the best of them: below 1 the mixture is
//! worth more than the best one-line extrapolation.

use crate::baselines::{self, Baseline, Idm, Leader};
use crate::metrics::{crps_sorted, quantile_sorted};
use crate::protocol::{Case, Predictors, ServiceKey};
use crate::scoring::{positions_only, start_of};
use crate::{EvalOptions, HORIZONS, Row};
use scenecast_core::api::{PredictRequest, PredictResponse, RequestLimits};
use scenecast_core::areas::{Agent, N_AREAS};
use scenecast_core::error::{Error, Result};
use scenecast_core::sampler::{self, DT};
use scenecast_data::progress::Progress;
use serde::Serialize;
use std::collections::BTreeMap;
use std::io::Write;

/// Times after the prediction start that are scored (s).
pub const TIMES_S: [f64; 5] = [0.5, 1.0, 2.0, 3.0, 4.0];
/// Steps of the posted horizon (4 s).
pub const STEPS: usize = crate::FULL_HORIZON_STEPS;
/// Central probability of the interval whose coverage is reported.
pub const INTERVAL: f64 = 0.9;

/// The point forecasts set beside the mixture, all from P's causal state at the start.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PointForecast {
    /// Lateral and longitudinal speed held.
    ConstantVelocity,
    /// Longitudinal speed held, no lateral motion.
    ConstantVelocityInLane,
    /// Lateral speed and longitudinal acceleration held.
    ConstantAcceleration,
    /// An IDM follower of the observed leader, in its lane.
    IdmFollower,
}

impl PointForecast {
    /// Table order.
    pub const ALL: [PointForecast; 4] = [
        PointForecast::ConstantVelocity,
        PointForecast::ConstantVelocityInLane,
        PointForecast::ConstantAcceleration,
        PointForecast::IdmFollower,
    ];

    /// Name in tables.
    pub fn label(self) -> &'static str {
        match self {
            PointForecast::ConstantVelocity => "constant velocity",
            PointForecast::ConstantVelocityInLane => "constant velocity, no lateral speed",
            PointForecast::ConstantAcceleration => "constant acceleration",
            PointForecast::IdmFollower => "IDM follower",
        }
    }

    /// Short name in narrow tables.
    pub fn short(self) -> &'static str {
        match self {
            PointForecast::ConstantVelocity => "CV",
            PointForecast::ConstantVelocityInLane => "CV lat 0",
            PointForecast::ConstantAcceleration => "CA",
            PointForecast::IdmFollower => "IDM",
        }
    }

    /// Its (x, y, speed) at steps 1..=n of case `c`.
    fn predict(self, c: &Case, n: usize) -> Vec<[f64; 3]> {
        let start = start_of(&Agent::of(&c.lab.pred));
        match self {
            PointForecast::ConstantVelocity => {
                baselines::predict(Baseline::ConstantVelocity, &start, None, n, DT)
            }
            PointForecast::ConstantVelocityInLane => {
                // Constant velocity with the lateral speed zeroed is the in-lane CV.
                let in_lane = baselines::Start {
                    lateral_velocity: 0.0,
                    ..start
                };
                baselines::predict(Baseline::ConstantVelocity, &in_lane, None, n, DT)
            }
            PointForecast::ConstantAcceleration => {
                baselines::predict(Baseline::ConstantAcceleration, &start, None, n, DT)
            }
            PointForecast::IdmFollower => {
                let leader = c.lab.neighbours.car4.map(|l| Leader {
                    rear: l.y - l.length,
                    speed: l.speed,
                });
                baselines::idm_follower(&start, leader.as_ref(), &Idm::default(), n, DT)
            }
        }
    }
}

/// The scores of one axis at one time, summed over a group's cases.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct AxisScores {
    /// Cases with a truth at this time.
    pub n: u64,
    /// Sum of the mixture's CRPS (m).
    pub crps_sum: f64,
    /// Cases whose truth lies in the mixture's central [`INTERVAL`] interval.
    pub covered: u64,
    /// Sum of that interval's width (m).
    pub width_sum: f64,
    /// Sum of |samples' mean - truth| (m).
    pub mean_abs_sum: f64,
    /// Per point forecast in [`PointForecast::ALL`] order: sum of |forecast - truth| (m).
    pub forecast_abs_sum: [f64; 4],
}

impl AxisScores {
    fn merge(&mut self, o: &AxisScores) {
        self.n += o.n;
        self.crps_sum += o.crps_sum;
        self.covered += o.covered;
        self.width_sum += o.width_sum;
        self.mean_abs_sum += o.mean_abs_sum;
        for (a, b) in self.forecast_abs_sum.iter_mut().zip(o.forecast_abs_sum) {
            *a += b;
        }
    }

    fn mean(&self, sum: f64) -> Option<f64> {
        (self.n > 0).then(|| sum / self.n as f64)
    }

    /// Mean CRPS of the mixture.
    pub fn crps(&self) -> Option<f64> {
        self.mean(self.crps_sum)
    }

    /// Share of truths inside the interval.
    pub fn coverage(&self) -> Option<f64> {
        self.mean(self.covered as f64)
    }

    /// Mean interval width.
    pub fn width(&self) -> Option<f64> {
        self.mean(self.width_sum)
    }

    /// MAE of the samples' mean.
    pub fn mean_mae(&self) -> Option<f64> {
        self.mean(self.mean_abs_sum)
    }

    /// A point forecast's MAE (its CRPS).
    pub fn forecast_mae(&self, f: PointForecast) -> Option<f64> {
        let i = PointForecast::ALL.iter().position(|&g| g == f)?;
        self.mean(self.forecast_abs_sum[i])
    }

    /// The best point forecast and its MAE.
    pub fn best_forecast(&self) -> Option<(PointForecast, f64)> {
        PointForecast::ALL
            .into_iter()
            .filter_map(|f| Some((f, self.forecast_mae(f)?)))
            .min_by(|a, b| a.1.total_cmp(&b.1))
    }

    /// CRPS / the best point forecast's MAE.
    pub fn skill(&self) -> Option<f64> {
        let (_, best) = self.best_forecast()?;
        (best > 0.0)
            .then(|| self.crps().map(|c| c / best))
            .flatten()
    }

    /// One case's scores at one time: the mixture's samples, the truth, the forecasts' values.
    fn of_case(samples: &mut [f64], truth: f64, forecasts: [f64; 4]) -> AxisScores {
        samples.sort_by(f64::total_cmp);
        let tail = 0.5 * (1.0 - INTERVAL);
        let (lo, hi) = (
            quantile_sorted(samples, tail),
            quantile_sorted(samples, 1.0 - tail),
        );
        let mean = samples.iter().sum::<f64>() / samples.len() as f64;
        AxisScores {
            n: 1,
            crps_sum: crps_sorted(samples, truth),
            covered: (lo <= truth && truth <= hi) as u64,
            width_sum: hi - lo,
            mean_abs_sum: (mean - truth).abs(),
            forecast_abs_sum: forecasts.map(|f| (f - truth).abs()),
        }
    }
}

/// A group of cases and its scores at every time of [`TIMES_S`]: [lateral, longitudinal].
#[derive(Debug, Clone, Serialize)]
pub struct GroupScores {
    /// Key in the JSON report (`lane_change_4s`, ..., `keep`, `all`).
    pub key: String,
    /// Name in tables.
    pub label: String,
    /// Cases scored.
    pub cases: u64,
    /// Per time: lateral, longitudinal.
    pub times: Vec<[AxisScores; 2]>,
}

/// The full-horizon section of a report.
#[derive(Debug, Clone, Serialize)]
pub struct FullHorizon {
    /// Samples per posted request.
    pub samples: usize,
    /// Scored times (s).
    pub times_s: Vec<f64>,
    /// The interval's central probability.
    pub interval: f64,
    /// The groups, in table order.
    pub groups: Vec<GroupScores>,
    /// Cases the service refused (a 4xx), by the error's message, with their count; they are
    /// in no group.
    pub refused: BTreeMap<String, u64>,
    /// What the spread calibration applied to the samples (`none` without one).
    pub spread_calibration: String,
    /// The same groups with the samples as drawn, when a spread calibration applied.
    pub uncalibrated: Option<Vec<GroupScores>>,
}

/// Key and label of a case's lane-change or keep group.
fn group_of(c: &Case) -> (String, String) {
    match c.row {
        Row::Keep => ("keep".into(), "keep".into()),
        _ => {
            let h = HORIZONS[c.horizon];
            (
                format!("lane_change_{}s", h.to_string().replace('.', "_")),
                format!("lane change, {h} s before the crossing"),
            )
        }
    }
}

/// The request a planner would post for case `c`: its scene, P as the one target, `samples`
/// samples over 4 s, positions only.
pub(crate) fn request_of(
    c: &Case,
    samples: usize,
    seed: u64,
    opts: &EvalOptions,
) -> PredictRequest {
    PredictRequest {
        scene: c.lab.scene.to_input(),
        targets: Some(vec![c.lab.pred.id]),
        samples,
        horizon: STEPS as f64 * DT,
        seed: Some(seed),
        sampler: opts.sampler,
        output: positions_only(),
        ego: None,
        what_if: vec![],
    }
}

/// An error message with each number as `#`, so that refusals of one kind count together.
fn without_numbers(message: &str) -> String {
    let mut out = String::with_capacity(message.len());
    let mut in_number = false;
    for ch in message.chars() {
        let numeric = ch.is_ascii_digit() || (in_number && matches!(ch, '.' | 'e' | '-'));
        if numeric && !in_number {
            // A sign directly before the number belongs to it.
            if out.ends_with('-') {
                out.pop();
            }
            out.push('#');
        } else if !numeric {
            out.push(ch);
        }
        in_number = numeric;
    }
    out
}

/// One case's scores at every time (`None` where its truth is missing).
fn score_case(c: &Case, paths: &[(Vec<f32>, Vec<f32>)]) -> Vec<Option<[AxisScores; 2]>> {
    let forecasts: Vec<Vec<[f64; 3]>> = PointForecast::ALL
        .iter()
        .map(|f| f.predict(c, STEPS))
        .collect();
    TIMES_S
        .iter()
        .map(|&t| {
            let k = (t / DT).round() as usize - 1;
            let truth = c.truth_full.get(k).copied().flatten()?;
            let mut axes = [AxisScores::default(); 2];
            for (axis, score) in axes.iter_mut().enumerate() {
                let mut at: Vec<f64> = paths
                    .iter()
                    .filter_map(|p| if axis == 0 { &p.0 } else { &p.1 }.get(k))
                    .map(|&v| v as f64)
                    .collect();
                if at.is_empty() {
                    return None;
                }
                let f: [f64; 4] = std::array::from_fn(|i| forecasts[i][k][axis]);
                *score = AxisScores::of_case(&mut at, truth[axis], f);
            }
            Some(axes)
        })
        .collect()
}

/// Per group key: (label, cases, per time [lateral, longitudinal]).
type Accumulated = BTreeMap<String, (String, u64, Vec<[AxisScores; 2]>)>;

/// Adds one case's scores to its group and to `all`.
fn accumulate(
    groups: &mut Accumulated,
    key: &str,
    label: &str,
    scores: &[Option<[AxisScores; 2]>],
) {
    for k in [key, "all"] {
        let label = if k == "all" { "all" } else { label };
        let g = groups.entry(k.to_string()).or_insert_with(|| {
            (
                label.to_string(),
                0,
                vec![[AxisScores::default(); 2]; TIMES_S.len()],
            )
        });
        g.1 += 1;
        for (acc, s) in g.2.iter_mut().zip(scores) {
            if let Some(s) = s {
                acc[0].merge(&s[0]);
                acc[1].merge(&s[1]);
            }
        }
    }
}

/// The groups in table order: the lane changes by horizon (longest first), keep, all.
fn in_order(mut groups: Accumulated) -> Vec<GroupScores> {
    let mut order: Vec<String> = HORIZONS
        .iter()
        .map(|h| format!("lane_change_{}s", h.to_string().replace('.', "_")))
        .collect();
    order.extend(["keep".to_string(), "all".to_string()]);
    order
        .into_iter()
        .filter_map(|k| {
            let (label, cases, times) = groups.remove(&k)?;
            Some(GroupScores {
                key: k,
                label,
                cases,
                times,
            })
        })
        .collect()
}

/// Samples of P: per sample its x and y per step.
pub(crate) type Paths = Vec<(Vec<f32>, Vec<f32>)>;

/// Every area's samples of the one target of a response: (area index, its samples).
pub(crate) fn area_samples(resp: &PredictResponse) -> Vec<(usize, Paths)> {
    resp.predictions
        .iter()
        .flat_map(|t| &t.areas)
        .filter_map(|a| {
            let paths: Paths = a
                .samples
                .iter()
                .flatten()
                .filter_map(|s| Some((s.pred.x.clone()?, s.pred.y.clone()?)))
                .collect();
            (!paths.is_empty()).then(|| (a.area as usize - 1, paths))
        })
        .collect()
}

/// Posts every case to the service (each with the predictor of its fold) and scores the
/// mixture, and with `uncalibrated` the same cases with the samples as drawn; with
/// [`EvalOptions::requests_out`], writes one JSON line per case (its body, group, fold and
/// truth) for posting the same cases over HTTP (`scripts/eval-over-http`).
pub(crate) fn full_horizon(
    predictors: &Predictors,
    uncalibrated: Option<&Predictors>,
    spread_calibration: &str,
    cases: &[Case],
    case_key: &[ServiceKey],
    opts: &EvalOptions,
) -> Result<FullHorizon> {
    let mut requests = match &opts.requests_out {
        Some(path) => Some((
            path,
            std::io::BufWriter::new(std::fs::File::create(path).map_err(|e| Error::io(path, e))?),
        )),
        None => None,
    };
    let limits = RequestLimits::default();
    let mut groups = Accumulated::new();
    let mut raw_groups = Accumulated::new();
    let mut refused: BTreeMap<String, u64> = BTreeMap::new();
    let progress = Progress::new("full horizon", cases.len() as u64);
    for (i, c) in cases.iter().enumerate() {
        progress.inc(1);
        let seed = sampler::task_seed(opts.seed, i, N_AREAS + 1);
        let body = request_of(c, opts.full_samples, seed, opts);
        let (key, label) = group_of(c);
        if let Some((path, w)) = requests.as_mut() {
            let line = serde_json::json!({
                "case": i,
                "source": c.source,
                "group": key,
                "fold": case_key[i].0,
                "spread_fold": case_key[i].1,
                "body": body,
                "truth": c.truth_full,
            });
            writeln!(w, "{line}").map_err(|e| Error::io(path, e))?;
        }
        let valid = match body.validate(&limits) {
            Ok(v) => v,
            Err(e) => {
                *refused.entry(without_numbers(&e.to_string())).or_default() += 1;
                continue;
            }
        };
        let paths = |p: &Predictors| -> Result<Paths> {
            let resp = p.of(case_key[i]).predict(&valid)?;
            Ok(area_samples(&resp).into_iter().flat_map(|a| a.1).collect())
        };
        accumulate(
            &mut groups,
            &key,
            &label,
            &score_case(c, &paths(predictors)?),
        );
        if let Some(raw) = uncalibrated {
            accumulate(&mut raw_groups, &key, &label, &score_case(c, &paths(raw)?));
        }
    }
    progress.finish();
    if let Some((path, mut w)) = requests {
        w.flush().map_err(|e| Error::io(path, e))?;
    }
    Ok(FullHorizon {
        samples: opts.full_samples,
        times_s: TIMES_S.to_vec(),
        interval: INTERVAL,
        groups: in_order(groups),
        refused,
        spread_calibration: spread_calibration.to_string(),
        uncalibrated: uncalibrated.map(|_| in_order(raw_groups)),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refusals_count_by_kind() {
        assert_eq!(
            without_numbers("vehicle 10496 at x = -1.13 m is outside the road [1e-15, 11.4] m"),
            "vehicle # at x = # m is outside the road [#, #] m"
        );
        assert_eq!(
            without_numbers("`scene.vehicles[3].x`"),
            "`scene.vehicles[#].x`"
        );
    }

    #[test]
    fn one_case_by_hand() {
        // Samples 0 .. 9 and the truth at 9.5: outside the 90 % interval [0.45, 8.55], mean
        // 4.5, forecasts off by 1, 2, 3 and 4.
        let mut xs: Vec<f64> = (0..10).rev().map(|v| v as f64).collect();
        let s = AxisScores::of_case(&mut xs, 9.5, [8.5, 7.5, 6.5, 5.5]);
        assert_eq!((s.n, s.covered), (1, 0));
        assert!((s.width_sum - 8.1).abs() < 1e-12);
        assert!((s.mean_abs_sum - 5.0).abs() < 1e-12);
        assert_eq!(s.forecast_abs_sum, [1.0, 2.0, 3.0, 4.0]);
        // CRPS: E|X - 9.5| = 5, E|X - X'| / 2 = (1 / 100) sum (2 i - 11) x_(i) = 1.65; the
        // integral of (F - 1[x >= 9.5])^2 says the same: (1 + 4 + ... + 81) / 100 + 0.5.
        assert!((s.crps_sum - 3.35).abs() < 1e-12, "{}", s.crps_sum);
        assert_eq!(
            s.best_forecast(),
            Some((PointForecast::ConstantVelocity, 1.0))
        );
        assert!((s.skill().unwrap() - 3.35).abs() < 1e-12);
        // A second case inside the interval: coverage 1/2, means over both.
        let mut ys = vec![0.0, 10.0];
        let mut both = s;
        both.merge(&AxisScores::of_case(&mut ys, 5.0, [5.0, 5.0, 5.0, 5.0]));
        assert_eq!(both.coverage(), Some(0.5));
        assert_eq!(
            both.forecast_mae(PointForecast::ConstantVelocity),
            Some(0.5)
        );
        assert!((both.crps().unwrap() - (3.35 + 2.5) / 2.0).abs() < 1e-12);
    }
}
