//! Post-hoc calibration of SIMP's output, fitted on real traffic (docs/simp-calibration.md).
//!
//! SIMP is trained on simulation, whose class balance and spreads are not a real road's: on
//! the real US-101 windows it called a lane change for most vehicles that kept their lane. A
//! handful of parameters, fitted on real data with k-fold over disjoint window groups, map the
//! raw output to calibrated weights and distributions:
//! - area weights: softmax(logit / temperature + bias + w_a . standardised features) over the
//!   areas that exist: a multinomial logistic correction of SIMP on real driving, which a
//!   temperature and biases alone cannot make (they only trade lane changes for keeps);
//! - lane-change areas (1-4): TTLC y_t' = shift + gain * y_t (an affine map of each component,
//!   which keeps its correlation), and every component's sigma_s widened by a factor. The TTLC
//!   spread is left as the map gives it: widened to its likelihood optimum (x3.2 on US-101) the
//!   sampled T spread out and the 4 s lateral error of yield grew from 1.00 to 1.17 m.
//!
//! The keep area's distribution is left as trained (its y_t is a window length, not a time to a
//! crossing, and the real keep outcomes already pass the final-state check).
//!
//! The weights' correction applies in full only at the speeds of the rows it was fitted on
//! ([`SpeedSupport`]) and fades to none beyond them: fitted on congested US-101 traffic, it
//! carries that road's balance of lane changes and its drivers' wander, which say nothing
//! about free flow, where SIMP's own training (simulated freeways) is the better guide. Its
//! temperature, biases and linear term fade together: they were fitted jointly, and a
//! temperature without its biases is a correction fitted on nothing. The TTLC map corrects
//! SIMP itself (fitted on US-101, it also cuts the TTLC error on simulated free-flow freeways
//! it never saw from 0.95 to 0.67 s) and applies at every speed.
//!
//! The manifest carries the served calibration (fitted on every fold) and one held-out
//! calibration per fold, which the evaluation applies to that fold's windows only.
//!
//! The served answer ([`SimpOutput`]) and the masked softmax that forms its weights live here,
//! where raw outputs become served ones, so `simp` depends on this module and not both ways.

use crate::areas::{Area, N_AREAS};
use crate::features::{EGO_SPEED, N_SIMP_FEATURES};
use crate::gmm::{Gmm2, MIN_SIGMA};
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

/// SIMP's answer for one target.
#[derive(Debug, Clone)]
pub struct SimpOutput {
    /// Area weights, zero where masked, summing to 1 over the areas that exist.
    pub weights: [f64; N_AREAS],
    /// Per-area GMM over [y_s, y_t].
    pub gmms: Vec<Gmm2>,
    /// How much of the weights' calibration applied (0 to 1); none when the calibration is
    /// the identity (the models carry none).
    pub calibration_strength: Option<f64>,
}

/// Softmax over the entries whose mask is true; masked entries get exactly 0.
pub fn masked_softmax(logits: &[f64; N_AREAS], mask: &[bool; N_AREAS]) -> [f64; N_AREAS] {
    let m = logits
        .iter()
        .zip(mask)
        .filter(|(_, k)| **k)
        .map(|(l, _)| *l)
        .fold(f64::NEG_INFINITY, f64::max);
    let mut out = [0.0; N_AREAS];
    if m == f64::NEG_INFINITY {
        return out;
    }
    let mut total = 0.0;
    for a in 0..N_AREAS {
        if mask[a] {
            out[a] = (logits[a] - m).exp();
            total += out[a];
        }
    }
    out.iter_mut().for_each(|w| *w /= total);
    out
}

/// The calibration parameters; [`SimpCalibration::default`] is the identity.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimpCalibration {
    /// Weight logits are divided by this (> 0).
    pub temperature: f64,
    /// Added to each area's scaled logit (the keep area's is 0: softmax is shift-invariant).
    pub area_bias: [f64; N_AREAS],
    /// Linear term of the logits in the SIMP features standardised by `feature_mean` and
    /// `feature_std` (those of the rows it was fitted on): one row of per-area weights per
    /// feature, the keep area's 0. Empty: no linear term.
    #[serde(default)]
    pub feature_weights: Vec<[f64; N_AREAS]>,
    /// See `feature_weights`.
    #[serde(default)]
    pub feature_mean: Vec<f64>,
    /// See `feature_weights` (floored like the training normalisation).
    #[serde(default)]
    pub feature_std: Vec<f64>,
    /// TTLC of the lane-change areas: y_t' = ttlc_shift + ttlc_gain * y_t (s).
    pub ttlc_shift: f64,
    /// See `ttlc_shift` (> 0).
    pub ttlc_gain: f64,
    /// Factor on every lane-change component's sigma_s.
    pub destination_spread: f64,
    /// The speeds the fit rows covered, where the weights' correction applies; none: at every
    /// speed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub speed_support: Option<SpeedSupport>,
}

/// The predicted vehicle's speeds (m/s) where a weight correction holds: in full between the
/// 1st and 99th percentile of its fit rows' speeds, fading linearly to nothing at their slowest
/// and fastest row, and nothing beyond (docs/simp-calibration.md, "Where it applies").
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SpeedSupport {
    /// Slowest fit row: no calibration below.
    pub min: f64,
    /// 1st percentile: full calibration from here ...
    pub full_from: f64,
    /// ... to the 99th percentile.
    pub full_to: f64,
    /// Fastest fit row: no calibration above.
    pub max: f64,
}

/// Lower and upper quantile of the fit rows' speeds between which a calibration applies in full.
const FULL_SUPPORT_QUANTILES: (f64, f64) = (0.01, 0.99);

impl SpeedSupport {
    /// The support of the speeds in `speeds` (any order; none: `None`).
    pub fn of(speeds: &[f64]) -> Option<SpeedSupport> {
        let mut v: Vec<f64> = speeds.iter().copied().filter(|s| s.is_finite()).collect();
        if v.is_empty() {
            return None;
        }
        v.sort_by(f64::total_cmp);
        // Nearest rank on the sorted speeds.
        let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
        Some(SpeedSupport {
            min: v[0],
            full_from: q(FULL_SUPPORT_QUANTILES.0),
            full_to: q(FULL_SUPPORT_QUANTILES.1),
            max: v[v.len() - 1],
        })
    }

    /// How much of the calibration applies at `speed`: 1 inside the full range, 0 outside the
    /// fit rows' range, linear between.
    pub fn strength(&self, speed: f64) -> f64 {
        // Across a fade of `width`, `inside` from its outer end: 0 there, 1 at the full range
        // (no fade: 0 at once).
        let ramp = |inside: f64, width: f64| {
            if width > 0.0 {
                (inside / width).max(0.0)
            } else {
                0.0
            }
        };
        if speed < self.full_from {
            ramp(speed - self.min, self.full_from - self.min)
        } else if speed > self.full_to {
            ramp(self.max - speed, self.max - self.full_to)
        } else {
            1.0
        }
    }

    fn check(&self) -> bool {
        [self.min, self.full_from, self.full_to, self.max]
            .iter()
            .all(|v| v.is_finite())
            && self.min <= self.full_from
            && self.full_from <= self.full_to
            && self.full_to <= self.max
    }
}

impl Default for SimpCalibration {
    fn default() -> Self {
        SimpCalibration {
            temperature: 1.0,
            area_bias: [0.0; N_AREAS],
            feature_weights: vec![],
            feature_mean: vec![],
            feature_std: vec![],
            ttlc_shift: 0.0,
            ttlc_gain: 1.0,
            destination_spread: 1.0,
            speed_support: None,
        }
    }
}

/// SIMP's output for one target before calibration: its input, the weight logits and
/// per-area GMMs.
#[derive(Debug, Clone)]
pub struct RawSimp {
    /// The SIMP features it was computed from (the linear term reads them).
    pub features: [f32; N_SIMP_FEATURES],
    /// Area weight logits.
    pub logits: [f64; N_AREAS],
    /// Per-area GMM over [y_s, y_t], as the network gives it.
    pub gmms: Vec<Gmm2>,
}

impl SimpCalibration {
    /// True when every parameter is the identity's.
    pub fn is_identity(&self) -> bool {
        *self == SimpCalibration::default()
    }

    /// Checks every parameter is finite and every factor positive.
    pub fn check(&self) -> std::result::Result<(), String> {
        let finite = [self.ttlc_shift, self.ttlc_gain, self.temperature]
            .iter()
            .chain(&self.area_bias)
            .chain(std::iter::once(&self.destination_spread))
            .all(|v| v.is_finite());
        let positive = [self.temperature, self.ttlc_gain, self.destination_spread]
            .iter()
            .all(|&v| v > 0.0);
        let n = self.feature_weights.len();
        let linear_ok = (n == 0 || n == N_SIMP_FEATURES)
            && self.feature_mean.len() == n
            && self.feature_std.len() == n
            && self.feature_std.iter().all(|&v| v > 0.0 && v.is_finite())
            && self.feature_mean.iter().all(|v| v.is_finite())
            && self.feature_weights.iter().flatten().all(|v| v.is_finite());
        if self.speed_support.is_some_and(|s| !s.check()) {
            return Err(
                "speed_support needs finite speeds, min <= full_from <= full_to <= max".into(),
            );
        }
        if !linear_ok {
            return Err(format!(
                "the linear term needs {N_SIMP_FEATURES} finite weights, means and positive \
                 standard deviations (or none)"
            ));
        }
        if finite && positive {
            Ok(())
        } else {
            Err(format!(
                "parameters must be finite, factors positive: {self:?}"
            ))
        }
    }

    /// How much of the weights' correction applies to a target with these SIMP features (0 to 1).
    pub fn strength(&self, features: &[f32; N_SIMP_FEATURES]) -> f64 {
        self.speed_support
            .map_or(1.0, |s| s.strength(features[EGO_SPEED] as f64))
    }

    /// Calibrated area weights of one raw output with the correction at strength `lambda`:
    /// the calibrated logits at 1, the raw ones at 0, interpolated between.
    fn weights(&self, raw: &RawSimp, mask: &[bool; N_AREAS], lambda: f64) -> [f64; N_AREAS] {
        // The linear term in the standardised features (empty vectors: none).
        let mut linear = [0.0; N_AREAS];
        for (((w, m), sd), &x) in self
            .feature_weights
            .iter()
            .zip(&self.feature_mean)
            .zip(&self.feature_std)
            .zip(&raw.features)
        {
            let phi = (x as f64 - m) / sd;
            for a in 0..N_AREAS {
                linear[a] += phi * w[a];
            }
        }
        let z: [f64; N_AREAS] = std::array::from_fn(|a| {
            let calibrated = raw.logits[a] / self.temperature + self.area_bias[a] + linear[a];
            lambda * calibrated + (1.0 - lambda) * raw.logits[a]
        });
        masked_softmax(&z, mask)
    }

    /// Calibrates the GMM of area index `area` in place.
    fn calibrate_gmm(&self, area: usize, g: &mut Gmm2) {
        if area == Area::Keep.index() {
            return;
        }
        for c in &mut g.components {
            c.mu[1] = self.ttlc_shift + self.ttlc_gain * c.mu[1];
            c.sigma[1] = (c.sigma[1] * self.ttlc_gain).max(MIN_SIGMA);
            c.sigma[0] = (c.sigma[0] * self.destination_spread).max(MIN_SIGMA);
        }
    }

    /// The calibrated GMM of area index `area`.
    pub fn gmm(&self, area: usize, g: &Gmm2) -> Gmm2 {
        let mut out = g.clone();
        self.calibrate_gmm(area, &mut out);
        out
    }

    /// Applies the calibration to one raw output, reusing its GMMs.
    pub fn apply(&self, raw: RawSimp, mask: &[bool; N_AREAS]) -> SimpOutput {
        let strength = self.strength(&raw.features);
        let weights = self.weights(&raw, mask, strength);
        let mut gmms = raw.gmms;
        for (a, g) in gmms.iter_mut().enumerate() {
            self.calibrate_gmm(a, g);
        }
        SimpOutput {
            weights,
            gmms,
            calibration_strength: (!self.is_identity()).then_some(strength),
        }
    }
}

/// One labelled frame to fit on: SIMP's raw output and what happened.
#[derive(Debug, Clone)]
pub struct FitRow {
    /// SIMP's raw output at the frame.
    pub raw: RawSimp,
    /// The areas that exist.
    pub mask: [bool; N_AREAS],
    /// Index of the area the vehicle entered.
    pub area: usize,
    /// Its y_s (m) and y_t (s).
    pub y_s: f64,
    /// See `y_s`.
    pub y_t: f64,
}

/// Strength of the pull of every weight parameter towards the identity (0.5 * prior * squared
/// distance added to the mean negative log-likelihood): keeps the fit finite where an area is
/// never seen, and the linear term small where the data do not ask for it. Chosen on the
/// US-101 folds (docs/simp-calibration.md): 10x weaker lost late lane changes' sampling, 10x
/// stronger their top-area accuracy.
pub const WEIGHT_PRIOR: f64 = 2e-3;

/// Floor on the standard deviations of the linear term: as the training normalisation's.
fn std_floor(mean: f64) -> f64 {
    0.01 + 0.05 * mean.abs()
}

/// Range of the TTLC gain the fit may choose.
const GAIN_RANGE: (f64, f64) = (0.25, 4.0);

/// Fits every parameter on `rows`: the weights (with the linear term if `linear`) by maximum
/// likelihood of the true area, the TTLC map by least squares of the true area's mean TTLC on
/// lane-change frames, the destination spread by maximum likelihood of the true y_s given the
/// true y_t on those frames; and the speeds they cover. Every parameter is fitted as if applied
/// in full (inside the support's full range, where 98 % of the rows are, it is).
pub fn fit(rows: &[&FitRow], linear: bool) -> SimpCalibration {
    let mut cal = fit_weights(rows, linear);
    let speeds: Vec<f64> = rows
        .iter()
        .map(|r| r.raw.features[EGO_SPEED] as f64)
        .collect();
    let lane_changes: Vec<&FitRow> = rows
        .iter()
        .copied()
        .filter(|r| r.area != Area::Keep.index())
        .collect();
    (cal.ttlc_shift, cal.ttlc_gain) = fit_ttlc(&lane_changes);
    cal.destination_spread = fit_destination_spread(&lane_changes, &cal);
    cal.speed_support = SpeedSupport::of(&speeds);
    cal
}

/// Newton's method on the mean negative log-likelihood of the true area, which is convex in
/// (1 / temperature, biases, linear weights): the corrected logits are linear in them.
/// Parameters: 1 / temperature, then per area but keep its bias and feature weights.
fn fit_weights(rows: &[&FitRow], linear: bool) -> SimpCalibration {
    let (mean, std) = if linear {
        standardisation(rows)
    } else {
        (vec![], vec![])
    };
    let problem = WeightProblem::new(rows, &mean, &std);
    let theta = problem.minimise();
    let mut cal = SimpCalibration {
        temperature: 1.0 / theta[0],
        ..SimpCalibration::default()
    };
    for (j, &a) in problem.free.iter().enumerate() {
        cal.area_bias[a] = theta[problem.block(j)];
    }
    if linear {
        cal.feature_weights = (0..mean.len())
            .map(|i| {
                let mut w = [0.0; N_AREAS];
                for (j, &a) in problem.free.iter().enumerate() {
                    w[a] = theta[problem.block(j) + 1 + i];
                }
                w
            })
            .collect();
        cal.feature_mean = mean;
        cal.feature_std = std;
    }
    cal
}

/// Per SIMP feature, the mean and the standard deviation (floored) over the rows.
fn standardisation(rows: &[&FitRow]) -> (Vec<f64>, Vec<f64>) {
    let n_rows = rows.len().max(1) as f64;
    (0..N_SIMP_FEATURES)
        .map(|i| {
            let m = rows.iter().map(|r| r.raw.features[i] as f64).sum::<f64>() / n_rows;
            let v = rows
                .iter()
                .map(|r| (r.raw.features[i] as f64 - m).powi(2))
                .sum::<f64>()
                / n_rows;
            (m, v.sqrt().max(std_floor(m)))
        })
        .unzip()
}

/// The weight fit's objective over its rows, with its gradient and Hessian.
struct WeightProblem<'a> {
    rows: &'a [&'a FitRow],
    /// Per row the extended features u = [1, standardised features].
    us: Vec<Vec<f64>>,
    /// The areas with parameters (all but keep).
    free: Vec<usize>,
    /// Parameters per free area: a bias and one weight per feature.
    nu: usize,
    n_rows: f64,
    /// The parameters of the identity calibration, which the prior pulls towards.
    identity: DVector<f64>,
}

impl<'a> WeightProblem<'a> {
    fn new(rows: &'a [&'a FitRow], mean: &[f64], std: &[f64]) -> WeightProblem<'a> {
        let keep = Area::Keep.index();
        let free: Vec<usize> = (0..N_AREAS).filter(|&a| a != keep).collect();
        let us = rows
            .iter()
            .map(|r| {
                std::iter::once(1.0)
                    .chain((0..mean.len()).map(|i| (r.raw.features[i] as f64 - mean[i]) / std[i]))
                    .collect()
            })
            .collect();
        let nu = mean.len() + 1;
        let n_params = 1 + free.len() * nu;
        WeightProblem {
            rows,
            us,
            free,
            nu,
            n_rows: rows.len().max(1) as f64,
            identity: DVector::from_fn(n_params, |i, _| if i == 0 { 1.0 } else { 0.0 }),
        }
    }

    fn n_params(&self) -> usize {
        self.identity.len()
    }

    /// Start of free area j's parameters.
    fn block(&self, j: usize) -> usize {
        1 + j * self.nu
    }

    /// The corrected logits of one row.
    fn logits(&self, theta: &DVector<f64>, r: &FitRow, u: &[f64]) -> [f64; N_AREAS] {
        let mut z: [f64; N_AREAS] = std::array::from_fn(|a| theta[0] * r.raw.logits[a]);
        for (j, &a) in self.free.iter().enumerate() {
            z[a] += (0..self.nu)
                .map(|i| theta[self.block(j) + i] * u[i])
                .sum::<f64>();
        }
        z
    }

    /// Mean NLL of the true areas plus the prior.
    fn objective(&self, theta: &DVector<f64>) -> f64 {
        let nll: f64 = self
            .rows
            .iter()
            .zip(&self.us)
            .map(|(r, u)| {
                -masked_softmax(&self.logits(theta, r, u), &r.mask)[r.area]
                    .max(1e-300)
                    .ln()
            })
            .sum();
        nll / self.n_rows + 0.5 * WEIGHT_PRIOR * (theta - &self.identity).norm_squared()
    }

    /// Gradient and Hessian of [`WeightProblem::objective`] at `theta`.
    fn gradient_hessian(&self, theta: &DVector<f64>) -> (DVector<f64>, DMatrix<f64>) {
        let (n_params, nu) = (self.n_params(), self.nu);
        let mut grad = DVector::zeros(n_params);
        let mut hess = DMatrix::zeros(n_params, n_params);
        for (r, u) in self.rows.iter().zip(&self.us) {
            let p = masked_softmax(&self.logits(theta, r, u), &r.mask);
            let l = &r.raw.logits;
            let resid: [f64; N_AREAS] = std::array::from_fn(|a| p[a] - (a == r.area) as u8 as f64);
            // C = diag(p) - p p^T, the Hessian of the log-sum-exp in the logits.
            let c = |a: usize, b: usize| (a == b) as u8 as f64 * p[a] - p[a] * p[b];
            grad[0] += (0..N_AREAS).map(|a| resid[a] * l[a]).sum::<f64>();
            hess[(0, 0)] += (0..N_AREAS)
                .flat_map(|a| (0..N_AREAS).map(move |b| (a, b)))
                .map(|(a, b)| l[a] * c(a, b) * l[b])
                .sum::<f64>();
            for (j, &a) in self.free.iter().enumerate() {
                let cl: f64 = (0..N_AREAS).map(|b| c(a, b) * l[b]).sum();
                for i in 0..nu {
                    grad[self.block(j) + i] += resid[a] * u[i];
                    hess[(0, self.block(j) + i)] += cl * u[i];
                }
                for (k, &b) in self.free.iter().enumerate().skip(j) {
                    let cab = c(a, b);
                    if cab == 0.0 {
                        continue;
                    }
                    for i in 0..nu {
                        let ci = cab * u[i];
                        for (m, um) in u.iter().enumerate() {
                            hess[(self.block(j) + i, self.block(k) + m)] += ci * um;
                        }
                    }
                }
            }
        }
        // Mirror the upper triangle (blocks j <= k, and the first row).
        for i in 0..n_params {
            for m in 0..i {
                hess[(i, m)] = hess[(m, i)];
            }
        }
        let grad = grad / self.n_rows + WEIGHT_PRIOR * (theta - &self.identity);
        let hess = hess / self.n_rows + DMatrix::identity(n_params, n_params) * WEIGHT_PRIOR;
        (grad, hess)
    }

    /// Damped Newton from the identity until no step improves the objective.
    fn minimise(&self) -> DVector<f64> {
        let mut theta = self.identity.clone();
        let mut value = self.objective(&theta);
        for _ in 0..50 {
            let (grad, hess) = self.gradient_hessian(&theta);
            let Some(step) = hess.lu().solve(&grad) else {
                break;
            };
            // Backtracking keeps every step a descent, and 1/T above zero.
            let mut t = 1.0;
            let mut improved = false;
            while t > 1e-6 {
                let cand = &theta - &step * t;
                if cand[0] > 1e-3 {
                    let v = self.objective(&cand);
                    if v < value {
                        theta = cand;
                        improved = value - v > 1e-10;
                        value = v;
                        break;
                    }
                }
                t *= 0.5;
            }
            if !improved {
                break;
            }
        }
        theta
    }
}

/// Least squares of the true y_t on the true area's mean TTLC: (shift, gain).
fn fit_ttlc(rows: &[&FitRow]) -> (f64, f64) {
    if rows.len() < 2 {
        return (0.0, 1.0);
    }
    let pts: Vec<(f64, f64)> = rows
        .iter()
        .map(|r| (r.raw.gmms[r.area].marginal_t().mean(), r.y_t))
        .collect();
    let n = pts.len() as f64;
    let mx = pts.iter().map(|p| p.0).sum::<f64>() / n;
    let my = pts.iter().map(|p| p.1).sum::<f64>() / n;
    let sxx: f64 = pts.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let sxy: f64 = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    if sxx <= 1e-9 {
        return (my - mx, 1.0);
    }
    let gain = (sxy / sxx).clamp(GAIN_RANGE.0, GAIN_RANGE.1);
    (my - gain * mx, gain)
}

/// Spread factors tried: 0.5 to 4, evenly in the logarithm.
fn spread_grid() -> impl Iterator<Item = f64> + Clone {
    (0..=30).map(|k| 2f64.powf(-1.0 + 3.0 * k as f64 / 30.0))
}

/// Grid search of the destination spread maximising p(y_s | y_t) of the true outcome under the
/// true area's calibrated GMM: the density the sampler's final-state check reads.
fn fit_destination_spread(rows: &[&FitRow], base: &SimpCalibration) -> f64 {
    let mut best = (1.0, f64::NEG_INFINITY);
    let mut cal = base.clone();
    for ss in spread_grid() {
        cal.destination_spread = ss;
        let ll: f64 = rows
            .iter()
            .map(|r| {
                cal.gmm(r.area, &r.raw.gmms[r.area])
                    .conditional_density_s_given_t(r.y_s, r.y_t)
                    .max(1e-300)
                    .ln()
            })
            .sum();
        if ll > best.1 {
            best = (ss, ll);
        }
    }
    best.0
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gmm::Component2;

    #[test]
    fn masked_softmax_by_hand() {
        let w = masked_softmax(
            &[0.0, (3.0f64).ln(), 5.0, 0.0, 9.0],
            &[true, true, false, false, false],
        );
        assert!((w[0] - 0.25).abs() < 1e-12 && (w[1] - 0.75).abs() < 1e-12);
        assert_eq!(&w[2..], &[0.0, 0.0, 0.0]);
        assert_eq!(masked_softmax(&[1.0; 5], &[false; 5]), [0.0; 5]);
    }

    fn gmm(mu_t: f64) -> Gmm2 {
        Gmm2 {
            components: vec![Component2 {
                alpha: 1.0,
                mu: [0.0, mu_t],
                sigma: [1.0, 0.5],
                rho: 0.3,
            }],
        }
    }

    fn row(logits: [f64; N_AREAS], area: usize, mu_t: f64, y_t: f64) -> FitRow {
        FitRow {
            raw: RawSimp {
                features: [0.0; N_SIMP_FEATURES],
                logits,
                gmms: (0..N_AREAS).map(|_| gmm(mu_t)).collect(),
            },
            mask: [true; N_AREAS],
            area,
            y_s: 0.0,
            y_t,
        }
    }

    #[test]
    fn identity_changes_nothing() {
        let r = row([0.3, -1.0, 2.0, 0.0, 1.0], 4, 2.0, 2.0);
        let out = SimpCalibration::default().apply(r.raw.clone(), &r.mask);
        assert!(SimpCalibration::default().is_identity());
        let plain = masked_softmax(&r.raw.logits, &r.mask);
        assert_eq!(out.weights, plain);
        assert_eq!(out.gmms, r.raw.gmms);
    }

    #[test]
    fn affine_ttlc_by_hand() {
        let cal = SimpCalibration {
            ttlc_shift: 0.5,
            ttlc_gain: 2.0,
            destination_spread: 3.0,
            ..Default::default()
        };
        let c = cal.gmm(0, &gmm(2.0)).components[0];
        // mu_t 0.5 + 2 * 2 = 4.5; sigma_t 0.5 * 2 = 1; sigma_s 1 * 3; rho kept.
        assert_eq!((c.mu, c.sigma, c.rho), ([0.0, 4.5], [3.0, 1.0], 0.3));
        // The keep area is left as trained.
        assert_eq!(cal.gmm(Area::Keep.index(), &gmm(2.0)), gmm(2.0));
    }

    /// Logits that favour area 0, while the truth is area 0 one time in four and keep otherwise:
    /// the likelihood optimum gives weights of 1/4 and 3/4, which one bias (no temperature
    /// change needed, the logits being equal across rows) reaches exactly.
    #[test]
    fn weight_fit_recovers_the_observed_frequencies() {
        let logits = [2.0, -5.0, -5.0, -5.0, 0.0];
        let mut rows = Vec::new();
        for i in 0..400 {
            rows.push(row(logits, if i % 4 == 0 { 0 } else { 4 }, 2.0, 2.0));
        }
        let cal = fit(&rows.iter().collect::<Vec<_>>(), false);
        let w = cal.apply(rows[0].raw.clone(), &[true; N_AREAS]).weights;
        assert!((w[0] - 0.25).abs() < 0.01, "{w:?}");
        assert!((w[4] - 0.75).abs() < 0.01, "{w:?}");
    }

    /// The same logits everywhere, but the truth follows one feature: area 0 where feature 2
    /// is 1, keep where it is 0. No temperature or bias can tell the rows apart; the linear
    /// term must, and the feature's weight must carry it.
    #[test]
    fn linear_term_learns_what_the_logits_miss() {
        let logits = [0.0, -5.0, -5.0, -5.0, 0.0];
        let rows: Vec<FitRow> = (0..200)
            .map(|i| {
                let on = i % 2 == 0;
                let mut r = row(logits, if on { 0 } else { 4 }, 2.0, 2.0);
                r.raw.features[2] = on as u8 as f32;
                r
            })
            .collect();
        let refs: Vec<&FitRow> = rows.iter().collect();
        let plain = fit(&refs, false);
        let lin = fit(&refs, true);
        let w_plain = plain.apply(rows[0].raw.clone(), &rows[0].mask).weights[0];
        let (w_on, w_off) = (
            lin.apply(rows[0].raw.clone(), &rows[0].mask).weights[0],
            lin.apply(rows[1].raw.clone(), &rows[1].mask).weights[0],
        );
        assert!((w_plain - 0.5).abs() < 0.02, "{w_plain}");
        assert!(w_on > 0.9 && w_off < 0.1, "{w_on} {w_off}");
        assert!(lin.feature_weights[2][0] > 1.0 && lin.feature_weights[2][4] == 0.0);
        assert!(lin.check().is_ok());
    }

    /// A TTLC that regresses to the mean: truth = 2 * (predicted - 1.5) + 1.5.
    #[test]
    fn ttlc_fit_undoes_a_linear_distortion() {
        let rows: Vec<FitRow> = (0..40)
            .map(|i| {
                let m = 1.0 + i as f64 * 0.025;
                row([0.0; N_AREAS], 0, m, 2.0 * (m - 1.5) + 1.5)
            })
            .collect();
        let cal = fit(&rows.iter().collect::<Vec<_>>(), false);
        assert!((cal.ttlc_gain - 2.0).abs() < 1e-9 && (cal.ttlc_shift + 1.5).abs() < 1e-9);
        // Every truth is then at its component's mean, so y_s = 0 is at its conditional mean:
        // the narrowest destination spread wins.
        assert_eq!(cal.destination_spread, 0.5);
    }

    /// Percentiles of 0, 1, ..., 100 m/s by nearest rank (101 speeds: rank = p * 100), and the
    /// strength at a few speeds worked out by hand.
    #[test]
    fn speed_support_by_hand() {
        let speeds: Vec<f64> = (0..=100).rev().map(f64::from).collect();
        let s = SpeedSupport::of(&speeds).unwrap();
        assert_eq!(
            (s.min, s.full_from, s.full_to, s.max),
            (0.0, 1.0, 99.0, 100.0)
        );
        for (v, want) in [
            (-1.0, 0.0),
            (0.0, 0.0),
            (0.25, 0.25),
            (1.0, 1.0),
            (50.0, 1.0),
            (99.0, 1.0),
            (99.75, 0.25),
            (100.0, 0.0),
            (130.0, 0.0),
        ] {
            assert!(
                (s.strength(v) - want).abs() < 1e-12,
                "{v}: {}",
                s.strength(v)
            );
        }
        // Where the slowest rows are at the 1st percentile already, those speeds are inside.
        let stopped = SpeedSupport::of(&[0.0, 0.0, 0.0, 5.0, 10.0]).unwrap();
        assert_eq!(stopped.strength(0.0), 1.0);
        assert_eq!(SpeedSupport::of(&[f64::NAN]), None);
    }

    /// Outside the support the weights are the raw ones; half-way into the fade every weight
    /// parameter counts half. The TTLC map applies at every speed.
    #[test]
    fn weight_calibration_fades_outside_its_speeds() {
        let cal = SimpCalibration {
            temperature: 2.0,
            area_bias: [1.0, 0.0, 0.0, 0.0, 0.0],
            ttlc_shift: 0.5,
            ttlc_gain: 2.0,
            speed_support: Some(SpeedSupport {
                min: 0.0,
                full_from: 0.0,
                full_to: 20.0,
                max: 24.0,
            }),
            ..Default::default()
        };
        assert!(cal.check().is_ok());
        let mut r = row([0.4, -1.0, 2.0, 0.0, 1.0], 4, 2.0, 2.0);
        let at = |speed: f32, r: &mut FitRow| {
            r.raw.features[EGO_SPEED] = speed;
            cal.apply(r.raw.clone(), &r.mask)
        };
        let beyond = at(30.0, &mut r);
        assert_eq!(beyond.weights, masked_softmax(&r.raw.logits, &r.mask));
        let full = at(10.0, &mut r);
        let z_full: [f64; N_AREAS] =
            std::array::from_fn(|a| r.raw.logits[a] / 2.0 + cal.area_bias[a]);
        assert_eq!(full.weights, masked_softmax(&z_full, &r.mask));
        // 22 m/s: strength 0.5. Logit 0.4 -> 0.5 * (0.4 / 2 + 1) + 0.5 * 0.4 = 0.8, keep's
        // 1 -> 0.5 * 0.5 + 0.5 * 1 = 0.75, and so on.
        let half = at(22.0, &mut r);
        let z_half = [0.8, -0.75, 1.5, 0.0, 0.75];
        let want = masked_softmax(&z_half, &r.mask);
        assert!(
            half.weights
                .iter()
                .zip(want)
                .all(|(a, b)| (a - b).abs() < 1e-12)
        );
        // mu_t 0.5 + 2 * 2 at every speed; the keep area as trained.
        for out in [&beyond, &full, &half] {
            assert_eq!(out.gmms[0].components[0].mu[1], 4.5);
            assert_eq!(out.gmms[4], r.raw.gmms[4]);
        }
    }

    /// The fit records the speeds of the rows it was fitted on.
    #[test]
    fn fit_records_its_speed_support() {
        let rows: Vec<FitRow> = (0..=100)
            .map(|i| {
                let mut r = row([0.0; N_AREAS], 4, 2.0, 2.0);
                r.raw.features[EGO_SPEED] = 0.2 * i as f32;
                r
            })
            .collect();
        let cal = fit(&rows.iter().collect::<Vec<_>>(), false);
        let s = cal.speed_support.unwrap();
        assert!(s.min == 0.0 && (s.max - 20.0).abs() < 1e-5, "{s:?}");
        assert!(
            (s.full_from - 0.2).abs() < 1e-6 && (s.full_to - 19.8).abs() < 1e-5,
            "{s:?}"
        );
    }
}
