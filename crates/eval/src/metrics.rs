//! The metric arithmetic of the evaluation, kept free of models so it can be checked by hand.

use serde::Serialize;

/// Running mean of squared errors, for an RMSE pooled over cases, samples and steps (paper
/// eq. 5 summed over every test case).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct SquaredError {
    /// Sum of squared errors.
    pub sum: f64,
    /// Number of terms.
    pub n: u64,
}

impl SquaredError {
    /// Adds one error.
    pub fn add(&mut self, e: f64) {
        self.sum += e * e;
        self.n += 1;
    }

    /// Adds another accumulator.
    pub fn merge(&mut self, o: &SquaredError) {
        self.sum += o.sum;
        self.n += o.n;
    }

    /// The RMSE, if anything was added.
    pub fn rmse(&self) -> Option<f64> {
        (self.n > 0).then(|| (self.sum / self.n as f64).sqrt())
    }
}

/// Average and final displacement error of one 2-D trajectory against the truth (same steps).
pub fn ade_fde(sample: &[[f64; 2]], truth: &[[f64; 2]]) -> (f64, f64) {
    let d: Vec<f64> = sample
        .iter()
        .zip(truth)
        .map(|(s, t)| ((s[0] - t[0]).powi(2) + (s[1] - t[1]).powi(2)).sqrt())
        .collect();
    if d.is_empty() {
        return (0.0, 0.0);
    }
    (d.iter().sum::<f64>() / d.len() as f64, d[d.len() - 1])
}

/// minADE and minFDE over samples, each minimised on its own (the common definition).
pub fn min_ade_fde(samples: &[Vec<[f64; 2]>], truth: &[[f64; 2]]) -> Option<(f64, f64)> {
    samples
        .iter()
        .map(|s| ade_fde(s, truth))
        .fold(None, |acc, (a, f)| match acc {
            None => Some((a, f)),
            Some((ma, mf)) => Some((ma.min(a), mf.min(f))),
        })
}

/// Negative log-likelihood (nats) of `truth` under a 2-D Gaussian fitted to `points` (sample
/// mean, population covariance plus `reg` on the diagonal so a tight cloud stays finite).
pub fn gaussian_nll(points: &[[f64; 2]], truth: [f64; 2], reg: f64) -> f64 {
    let n = points.len().max(1) as f64;
    let mx = points.iter().map(|p| p[0]).sum::<f64>() / n;
    let my = points.iter().map(|p| p[1]).sum::<f64>() / n;
    let (mut xx, mut xy, mut yy) = (reg, 0.0, reg);
    for p in points {
        xx += (p[0] - mx).powi(2) / n;
        xy += (p[0] - mx) * (p[1] - my) / n;
        yy += (p[1] - my).powi(2) / n;
    }
    let det = xx * yy - xy * xy;
    let (dx, dy) = (truth[0] - mx, truth[1] - my);
    // d^T S^-1 d with S^-1 = [yy, -xy; -xy, xx] / det.
    let m = (yy * dx * dx - 2.0 * xy * dx * dy + xx * dy * dy) / det;
    0.5 * m + 0.5 * det.ln() + (2.0 * std::f64::consts::PI).ln()
}

/// CRPS of the empirical distribution of `sorted` (ascending samples) at the outcome `y`:
/// E|X - y| - E|X - X'| / 2 over the samples, with E|X - X'| from the order statistics
/// (2 / n^2) sum_i (2 i - n - 1) x_(i). For one sample it is the absolute error, so a point
/// forecast's CRPS is its MAE.
pub fn crps_sorted(sorted: &[f64], y: f64) -> f64 {
    let n = sorted.len() as f64;
    if sorted.is_empty() {
        return f64::NAN;
    }
    let to_truth = sorted.iter().map(|x| (x - y).abs()).sum::<f64>() / n;
    let spread = sorted
        .iter()
        .enumerate()
        .map(|(i, x)| (2.0 * (i + 1) as f64 - n - 1.0) * x)
        .sum::<f64>()
        / (n * n);
    to_truth - spread
}

/// The `p` quantile of ascending samples, interpolating linearly between order statistics
/// (NumPy's default, Hyndman and Fan's type 7).
pub fn quantile_sorted(sorted: &[f64], p: f64) -> f64 {
    let Some(last) = sorted.len().checked_sub(1) else {
        return f64::NAN;
    };
    let h = last as f64 * p.clamp(0.0, 1.0);
    let lo = h.floor() as usize;
    let hi = (lo + 1).min(last);
    sorted[lo] + (h - lo as f64) * (sorted[hi] - sorted[lo])
}

/// Multi-class Brier score of one prediction: sum over classes of (w - 1[true])^2.
pub fn brier(w: &[f64], truth: usize) -> f64 {
    w.iter()
        .enumerate()
        .map(|(a, &p)| (p - if a == truth { 1.0 } else { 0.0 }).powi(2))
        .sum()
}

/// Index of the largest weight (lowest index on ties).
pub fn argmax(w: &[f64]) -> usize {
    let mut best = 0;
    for (a, &p) in w.iter().enumerate() {
        if p > w[best] {
            best = a;
        }
    }
    best
}

/// One bin of a reliability table.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct CalibrationBin {
    /// Lower edge of predicted weight.
    pub lo: f64,
    /// Upper edge.
    pub hi: f64,
    /// Predictions in the bin.
    pub n: u64,
    /// Sum of predicted weights.
    pub sum_w: f64,
    /// Predictions whose area was the true one.
    pub hits: u64,
}

impl CalibrationBin {
    /// Mean predicted weight.
    pub fn mean_w(&self) -> Option<f64> {
        (self.n > 0).then(|| self.sum_w / self.n as f64)
    }
    /// Observed frequency of the area being the true one.
    pub fn frequency(&self) -> Option<f64> {
        (self.n > 0).then(|| self.hits as f64 / self.n as f64)
    }
}

/// Reliability table of predicted weights in equal-width bins over [0, 1].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Calibration {
    /// The bins.
    pub bins: Vec<CalibrationBin>,
}

impl Calibration {
    /// `n` equal bins.
    pub fn new(n: usize) -> Calibration {
        Calibration {
            bins: (0..n)
                .map(|i| CalibrationBin {
                    lo: i as f64 / n as f64,
                    hi: (i + 1) as f64 / n as f64,
                    ..Default::default()
                })
                .collect(),
        }
    }

    /// Adds one predicted weight and whether its area was the true one.
    pub fn add(&mut self, w: f64, hit: bool) {
        let n = self.bins.len();
        let i = ((w * n as f64) as usize).min(n - 1);
        let b = &mut self.bins[i];
        b.n += 1;
        b.sum_w += w;
        b.hits += hit as u64;
    }

    /// Expected calibration error: the n-weighted mean |mean w - frequency|.
    pub fn ece(&self) -> f64 {
        let total: u64 = self.bins.iter().map(|b| b.n).sum();
        if total == 0 {
            return 0.0;
        }
        self.bins
            .iter()
            .filter(|b| b.n > 0)
            .map(|b| b.n as f64 * (b.sum_w - b.hits as f64).abs() / b.n as f64)
            .sum::<f64>()
            / total as f64
    }
}

/// Errors binned by a key (e.g. TTLC error by the true time before the crossing).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BinnedError {
    /// Bin edges; bin i is [edges[i], edges[i + 1]).
    pub edges: Vec<f64>,
    /// Count per bin.
    pub n: Vec<u64>,
    /// Sum of |error| per bin.
    pub sum_abs: Vec<f64>,
    /// Sum of error per bin (bias).
    pub sum: Vec<f64>,
}

impl BinnedError {
    /// Bins between consecutive `edges`; a key on the last edge goes to the last bin.
    pub fn new(edges: Vec<f64>) -> BinnedError {
        let k = edges.len().saturating_sub(1);
        BinnedError {
            edges,
            n: vec![0; k],
            sum_abs: vec![0.0; k],
            sum: vec![0.0; k],
        }
    }

    /// Adds an error at `key`; keys outside the edges are dropped.
    pub fn add(&mut self, key: f64, err: f64) {
        let k = self.n.len();
        let Some(i) = (0..k).find(|&i| {
            key >= self.edges[i]
                && (key < self.edges[i + 1] || (i + 1 == k && key <= self.edges[k]))
        }) else {
            return;
        };
        self.n[i] += 1;
        self.sum_abs[i] += err.abs();
        self.sum[i] += err;
    }

    /// Mean absolute error of bin `i`.
    pub fn mae(&self, i: usize) -> Option<f64> {
        (self.n[i] > 0).then(|| self.sum_abs[i] / self.n[i] as f64)
    }

    /// Mean error of bin `i`.
    pub fn bias(&self, i: usize) -> Option<f64> {
        (self.n[i] > 0).then(|| self.sum[i] / self.n[i] as f64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rmse_by_hand() {
        let mut e = SquaredError::default();
        assert_eq!(e.rmse(), None);
        for x in [3.0, -4.0] {
            e.add(x);
        }
        // sqrt((9 + 16) / 2)
        assert!((e.rmse().unwrap() - 12.5f64.sqrt()).abs() < 1e-12);
        let mut f = SquaredError::default();
        f.add(0.0);
        e.merge(&f);
        assert!((e.rmse().unwrap() - (25.0f64 / 3.0).sqrt()).abs() < 1e-12);
    }

    #[test]
    fn displacement_errors_by_hand() {
        let truth = [[0.0, 0.0], [0.0, 1.0], [0.0, 2.0]];
        // Off by (3, 4) at every step: 5 m everywhere.
        let a = vec![[3.0, 4.0], [3.0, 5.0], [3.0, 6.0]];
        assert_eq!(ade_fde(&a, &truth), (5.0, 5.0));
        // Exact until the last step, 1 m off there: ADE 1/3, FDE 1.
        let b = vec![[0.0, 0.0], [0.0, 1.0], [1.0, 2.0]];
        let (ade, fde) = ade_fde(&b, &truth);
        assert!((ade - 1.0 / 3.0).abs() < 1e-12 && fde == 1.0);
        // A sample that is bad on average but exact at the end: the two minima pick different
        // samples.
        let c = vec![[2.0, 0.0], [2.0, 1.0], [0.0, 2.0]];
        let (made, mfde) = min_ade_fde(&[a, b, c], &truth).unwrap();
        assert!((made - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(mfde, 0.0);
        assert_eq!(min_ade_fde(&[], &truth), None);
    }

    #[test]
    fn gaussian_nll_against_the_closed_form() {
        // Four points at (+-1, +-2): mean 0, var x 1, var y 4, no correlation.
        let pts = [[1.0, 2.0], [-1.0, -2.0], [1.0, -2.0], [-1.0, 2.0]];
        let nll = gaussian_nll(&pts, [1.0, 2.0], 0.0);
        // -log N((1, 2); 0, diag(1, 4)) = 0.5 (1 + 1) + 0.5 ln 4 + ln 2 pi
        let want = 1.0 + 0.5 * 4f64.ln() + (2.0 * std::f64::consts::PI).ln();
        assert!((nll - want).abs() < 1e-12);
        // Correlated: points on a tilted cloud, compared with an explicit inverse.
        let pts = [[0.0, 0.0], [1.0, 1.5], [2.0, 1.0], [3.0, 3.5]];
        let reg = 0.1;
        let nll = gaussian_nll(&pts, [0.5, 2.0], reg);
        let n = 4.0;
        let mx = 6.0 / n;
        let my = 6.0 / n;
        let s = nalgebra::Matrix2::new(
            pts.iter().map(|p| (p[0] - mx) * (p[0] - mx)).sum::<f64>() / n + reg,
            pts.iter().map(|p| (p[0] - mx) * (p[1] - my)).sum::<f64>() / n,
            pts.iter().map(|p| (p[0] - mx) * (p[1] - my)).sum::<f64>() / n,
            pts.iter().map(|p| (p[1] - my) * (p[1] - my)).sum::<f64>() / n + reg,
        );
        let d = nalgebra::Vector2::new(0.5 - mx, 2.0 - my);
        let want = 0.5 * (d.transpose() * s.try_inverse().unwrap() * d)[0]
            + 0.5 * s.determinant().ln()
            + (2.0 * std::f64::consts::PI).ln();
        assert!((nll - want).abs() < 1e-12);
    }

    #[test]
    fn brier_and_argmax_by_hand() {
        assert!((brier(&[0.7, 0.2, 0.1], 0) - (0.09 + 0.04 + 0.01)).abs() < 1e-12);
        assert!((brier(&[0.7, 0.2, 0.1], 2) - (0.49 + 0.04 + 0.81)).abs() < 1e-12);
        assert_eq!(brier(&[0.0, 1.0], 1), 0.0);
        assert_eq!(argmax(&[0.1, 0.5, 0.5, 0.2]), 1);
    }

    #[test]
    fn calibration_bins_by_hand() {
        let mut c = Calibration::new(2);
        c.add(0.2, false);
        c.add(0.4, true);
        c.add(0.9, true);
        c.add(1.0, true);
        assert_eq!(c.bins[0].n, 2);
        assert!((c.bins[0].mean_w().unwrap() - 0.3).abs() < 1e-12);
        assert_eq!(c.bins[0].frequency(), Some(0.5));
        assert_eq!(c.bins[1].n, 2);
        assert_eq!(c.bins[1].frequency(), Some(1.0));
        // ECE = (2 |0.3 - 0.5| + 2 |0.95 - 1|) / 4
        assert!((c.ece() - (0.4 + 0.1) / 4.0).abs() < 1e-12);
    }

    #[test]
    fn binned_errors_by_hand() {
        let mut b = BinnedError::new(vec![0.0, 1.0, 2.0]);
        b.add(0.5, 1.0);
        b.add(0.9, -3.0);
        b.add(2.0, 0.5); // on the last edge: last bin
        b.add(2.5, 9.0); // outside: dropped
        assert_eq!(b.n, vec![2, 1]);
        assert_eq!(b.mae(0), Some(2.0));
        assert_eq!(b.bias(0), Some(-1.0));
        assert_eq!(b.mae(1), Some(0.5));
    }

    #[test]
    fn crps_by_hand_and_against_the_gaussian_closed_form() {
        // One sample: the absolute error.
        assert_eq!(crps_sorted(&[2.0], 5.0), 3.0);
        // Two samples at 0 and 1, outcome 0: the step CDF is 1/2 on [0, 1), so the integral of
        // (F - 1[x >= 0])^2 is 1/4.
        assert!((crps_sorted(&[0.0, 1.0], 0.0) - 0.25).abs() < 1e-12);
        // Outcome in the middle: integral of (1/2)^2 over [0, 1] = 1/4 as well.
        assert!((crps_sorted(&[0.0, 1.0], 0.5) - 0.25).abs() < 1e-12);
        // N(mu, s) at many quantiles against the closed form
        // s (z (2 Phi(z) - 1) + 2 phi(z) - 1 / sqrt(pi)) at z = (y - mu) / s.
        let n = 20_000;
        let (mu, sd) = (1.0, 2.0);
        let normal_quantile = |p: f64| {
            // Bisection on the CDF (erf from libm), enough for 1e-9.
            let (mut a, mut b) = (-10.0f64, 10.0f64);
            for _ in 0..80 {
                let m = 0.5 * (a + b);
                if 0.5 * (1.0 + libm::erf(m / 2f64.sqrt())) < p {
                    a = m
                } else {
                    b = m
                }
            }
            0.5 * (a + b)
        };
        let xs: Vec<f64> = (0..n)
            .map(|i| mu + sd * normal_quantile((i as f64 + 0.5) / n as f64))
            .collect();
        for y in [1.0, 2.5, -3.0] {
            let z = (y - mu) / sd;
            let phi = (-0.5 * z * z).exp() / (2.0 * std::f64::consts::PI).sqrt();
            let cdf = 0.5 * (1.0 + libm::erf(z / 2f64.sqrt()));
            let want = sd * (z * (2.0 * cdf - 1.0) + 2.0 * phi - 1.0 / std::f64::consts::PI.sqrt());
            let got = crps_sorted(&xs, y);
            assert!((got - want).abs() < 1e-3, "y {y}: {got} vs {want}");
        }
    }

    #[test]
    fn quantiles_by_hand() {
        let xs = [1.0, 2.0, 3.0, 4.0, 5.0];
        assert_eq!(quantile_sorted(&xs, 0.5), 3.0);
        // h = 4 * 0.05 = 0.2: 1 + 0.2 * (2 - 1).
        assert!((quantile_sorted(&xs, 0.05) - 1.2).abs() < 1e-12);
        assert!((quantile_sorted(&xs, 0.95) - 4.8).abs() < 1e-12);
        assert_eq!(quantile_sorted(&[7.0], 0.9), 7.0);
        assert!(quantile_sorted(&[], 0.5).is_nan());
    }
}
