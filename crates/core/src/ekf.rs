//! Extended Kalman filter with a Rauch-Tung-Striebel smoother for NGSIM tracks (paper
//! Section III-A: NGSIM speeds and accelerations are too noisy to use raw).
//!
//! State [x, y, theta, v, a, omega]: lateral and longitudinal position, heading relative to the
//! road, speed, acceleration and heading rate; a constant-acceleration, constant-turn-rate model
//! (nonlinear in theta, hence the EKF). Only positions are measured. Out come, per frame:
//! positions, longitudinal speed v cos(theta), lateral velocity v sin(theta), acceleration —
//! both the forward filter's estimate (causal: what a planner's tracker knows at that frame)
//! and the smoothed one (which has seen the whole track: the truths, and the training rows of
//! the motion models).

use nalgebra::{SMatrix, SVector};

type S = SVector<f64, 6>;
type P = SMatrix<f64, 6, 6>;
type H = SMatrix<f64, 2, 6>;

/// Noise settings of the filter.
#[derive(Debug, Clone, Copy)]
pub struct EkfParams {
    /// Lateral position measurement noise (m).
    pub sigma_x: f64,
    /// Longitudinal position measurement noise (m).
    pub sigma_y: f64,
    /// Jerk spectral density (m/s^3).
    pub sigma_jerk: f64,
    /// Heading-acceleration spectral density (rad/s^2).
    pub sigma_omega_dot: f64,
}

impl Default for EkfParams {
    fn default() -> Self {
        // NGSIM positions are video-extracted: a few decimetres of noise, more along the road.
        EkfParams {
            sigma_x: 0.15,
            sigma_y: 0.3,
            sigma_jerk: 2.0,
            sigma_omega_dot: 0.05,
        }
    }
}

impl EkfParams {
    /// The forward filter that stands for a planner's tracker: the smoother's noise, but a
    /// heading that may change faster (heading-acceleration density 0.3 rad/s^2 against 0.05),
    /// so that the start of a lane change shows in the lateral velocity within a few frames
    /// instead of lagging behind it. The smoother keeps the stiffer model: it sees the whole
    /// track and gives the truths.
    pub fn tracker() -> EkfParams {
        EkfParams {
            sigma_omega_dot: 0.3,
            ..EkfParams::default()
        }
    }
}

/// The two estimators of a track: the smoother (truths, motion-model training rows) and the
/// causal tracker (prediction inputs).
#[derive(Debug, Clone, Copy)]
pub struct Estimators {
    /// Settings of the filter behind the RTS smoother.
    pub smoother: EkfParams,
    /// Settings of the causal forward filter.
    pub tracker: EkfParams,
}

impl Default for Estimators {
    fn default() -> Self {
        Estimators {
            smoother: EkfParams::default(),
            tracker: EkfParams::tracker(),
        }
    }
}

/// Smoothed state of one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Smoothed {
    /// Lateral position (m).
    pub x: f64,
    /// Longitudinal position (m).
    pub y: f64,
    /// Longitudinal speed (m/s), never negative.
    pub speed: f64,
    /// Lateral velocity (m/s).
    pub lateral_velocity: f64,
    /// Acceleration along the path (m/s^2).
    pub acceleration: f64,
}

fn predict(s: &S, dt: f64) -> (S, P) {
    let (th, v, a, om) = (s[2], s[3], s[4], s[5]);
    let mut n = *s;
    n[0] += v * th.sin() * dt;
    n[1] += v * th.cos() * dt;
    n[2] += om * dt;
    n[3] += a * dt;
    let mut f = P::identity();
    f[(0, 2)] = v * th.cos() * dt;
    f[(0, 3)] = th.sin() * dt;
    f[(1, 2)] = -v * th.sin() * dt;
    f[(1, 3)] = th.cos() * dt;
    f[(2, 5)] = dt;
    f[(3, 4)] = dt;
    (n, f)
}

fn process_noise(p: &EkfParams, dt: f64) -> P {
    // White jerk drives (y, v, a) and white heading acceleration drives (theta, omega): the
    // standard discretised covariances of an integrated white noise.
    let mut q = P::zeros();
    let j = p.sigma_jerk * p.sigma_jerk;
    let (d2, d3, d4, d5) = (dt * dt, dt.powi(3), dt.powi(4), dt.powi(5));
    let idx = [1usize, 3, 4];
    let m = [
        [d5 / 20.0, d4 / 8.0, d3 / 6.0],
        [d4 / 8.0, d3 / 3.0, d2 / 2.0],
        [d3 / 6.0, d2 / 2.0, dt],
    ];
    for (r, &i) in idx.iter().enumerate() {
        for (c, &k) in idx.iter().enumerate() {
            q[(i, k)] = j * m[r][c];
        }
    }
    let w = p.sigma_omega_dot * p.sigma_omega_dot;
    q[(2, 2)] = w * d3 / 3.0;
    q[(2, 5)] = w * d2 / 2.0;
    q[(5, 2)] = w * d2 / 2.0;
    q[(5, 5)] = w * dt;
    // A little lateral position noise for lane-keeping wander not explained by heading.
    q[(0, 0)] = 1e-4 * dt;
    q
}

/// Smooths one track. `t` are times (s, increasing; gaps allowed), `xs`/`ys` measured positions.
/// `v0` is the first speed estimate (e.g. NGSIM's own `v_Vel`).
pub fn smooth(t: &[f64], xs: &[f64], ys: &[f64], v0: f64, params: &EkfParams) -> Vec<Smoothed> {
    let f = forward(t, xs, ys, v0, params);
    rts(&f).iter().map(output).collect()
}

/// Both estimates of one track, frame by frame.
#[derive(Debug, Clone, Default)]
pub struct Estimates {
    /// Forward filter: each frame from the measurements up to it.
    pub filtered: Vec<Smoothed>,
    /// RTS smoother: each frame from the whole track.
    pub smoothed: Vec<Smoothed>,
}

fn output(s: &S) -> Smoothed {
    Smoothed {
        x: s[0],
        y: s[1],
        speed: (s[3] * s[2].cos()).max(0.0),
        lateral_velocity: s[3] * s[2].sin(),
        acceleration: s[4],
    }
}

/// The causal tracker's and the smoother's estimates of one track (arguments as [`smooth`]).
pub fn filter_and_smooth(
    t: &[f64],
    xs: &[f64],
    ys: &[f64],
    v0: f64,
    est: &Estimators,
) -> Estimates {
    let smoother = forward(t, xs, ys, v0, &est.smoother);
    let tracker = forward(t, xs, ys, v0, &est.tracker);
    Estimates {
        filtered: tracker.filt_s.iter().map(output).collect(),
        smoothed: rts(&smoother).iter().map(output).collect(),
    }
}

/// Longest stretch (s) at the start of a track over which [`current_state`] takes the first
/// speed as a finite difference: long enough to average the position noise, short enough to
/// be one speed.
const INITIAL_SPEED_WINDOW_S: f64 = 0.5;

/// The causal tracker's estimate at the last point of a track (`t` increasing, positions
/// measured): how the server turns a vehicle's history into its state, with the filter that
/// gives the prediction inputs of the data path. The first speed, which NGSIM's `v_Vel` gives
/// the data path, is the finite difference over the track's first half second. `None` for an
/// empty track.
pub fn current_state(t: &[f64], xs: &[f64], ys: &[f64]) -> Option<Smoothed> {
    let first = *t.first()?;
    // The last point within the window, and at least the second one.
    let k = t
        .iter()
        .rposition(|&ti| ti - first <= INITIAL_SPEED_WINDOW_S + 1e-9)
        .unwrap_or(0)
        .max(1);
    let v0 = if k < t.len() {
        (ys[k] - ys[0]) / (t[k] - t[0])
    } else {
        0.0
    };
    forward(t, xs, ys, v0, &EkfParams::tracker())
        .filt_s
        .last()
        .map(output)
}

/// What the forward pass keeps for the backward one.
struct Forward {
    filt_s: Vec<S>,
    filt_p: Vec<P>,
    pred_s: Vec<S>,
    pred_p: Vec<P>,
    jac: Vec<P>,
}

/// The EKF forward pass over one track.
fn forward(t: &[f64], xs: &[f64], ys: &[f64], v0: f64, params: &EkfParams) -> Forward {
    let n = t.len();
    if n == 0 {
        return Forward {
            filt_s: vec![],
            filt_p: vec![],
            pred_s: vec![],
            pred_p: vec![],
            jac: vec![],
        };
    }
    let mut h = H::zeros();
    h[(0, 0)] = 1.0;
    h[(1, 1)] = 1.0;
    let r = SMatrix::<f64, 2, 2>::new(params.sigma_x.powi(2), 0.0, 0.0, params.sigma_y.powi(2));
    let mut s = S::from([xs[0], ys[0], 0.0, v0.max(0.0), 0.0, 0.0]);
    let mut p = P::from_diagonal(&S::from([
        r[(0, 0)],
        r[(1, 1)],
        0.02f64.powi(2),
        4.0,
        4.0,
        0.01f64.powi(2),
    ]));
    let mut filt_s = Vec::with_capacity(n);
    let mut filt_p = Vec::with_capacity(n);
    let mut pred_s = Vec::with_capacity(n);
    let mut pred_p = Vec::with_capacity(n);
    let mut jac = Vec::with_capacity(n);
    for k in 0..n {
        if k > 0 {
            let dt = (t[k] - t[k - 1]).max(1e-3);
            let (sp, f) = predict(&s, dt);
            let pp = f * p * f.transpose() + process_noise(params, dt);
            s = sp;
            p = pp;
            jac.push(f);
        }
        pred_s.push(s);
        pred_p.push(p);
        let innov = SVector::<f64, 2>::new(xs[k] - s[0], ys[k] - s[1]);
        let sk = h * p * h.transpose() + r;
        if let Some(si) = sk.try_inverse() {
            let gain = p * h.transpose() * si;
            s += gain * innov;
            p = (P::identity() - gain * h) * p;
            p = 0.5 * (p + p.transpose());
        }
        filt_s.push(s);
        filt_p.push(p);
    }
    Forward {
        filt_s,
        filt_p,
        pred_s,
        pred_p,
        jac,
    }
}

/// The Rauch-Tung-Striebel backward pass.
fn rts(f: &Forward) -> Vec<S> {
    let Forward {
        filt_s,
        filt_p,
        pred_s,
        pred_p,
        jac,
    } = f;
    let n = filt_s.len();
    if n == 0 {
        return vec![];
    }
    let mut out_s = filt_s.clone();
    let mut next_s = filt_s[n - 1];
    let mut next_p = filt_p[n - 1];
    for k in (0..n - 1).rev() {
        let f = jac[k];
        let Some(inv) = pred_p[k + 1].try_inverse() else {
            next_s = filt_s[k];
            next_p = filt_p[k];
            continue;
        };
        let c = filt_p[k] * f.transpose() * inv;
        let sk = filt_s[k] + c * (next_s - pred_s[k + 1]);
        let pk = filt_p[k] + c * (next_p - pred_p[k + 1]) * c.transpose();
        out_s[k] = sk;
        next_s = sk;
        next_p = pk;
    }
    out_s
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    /// A 12 s track: speed 15 -> ~20 m/s with a smooth acceleration, a 3.6 m lane change in the
    /// middle (cosine profile over 4 s).
    fn truth() -> (Vec<f64>, Vec<Smoothed>) {
        let dt = 0.1;
        let (mut y, mut v) = (0.0, 15.0);
        let mut ts = vec![];
        let mut out = vec![];
        for k in 0..120 {
            let t = k as f64 * dt;
            let a = 0.8 * (std::f64::consts::PI * t / 12.0).sin();
            let (x, vx) = if (4.0..8.0).contains(&t) {
                let u = (t - 4.0) / 4.0;
                (
                    1.8 + 1.8 * (1.0 - (std::f64::consts::PI * u).cos()),
                    1.8 * std::f64::consts::PI / 4.0 * (std::f64::consts::PI * u).sin(),
                )
            } else if t >= 8.0 {
                (5.4, 0.0)
            } else {
                (1.8, 0.0)
            };
            ts.push(t);
            out.push(Smoothed {
                x,
                y,
                speed: v,
                lateral_velocity: vx,
                acceleration: a,
            });
            y += v * dt + 0.5 * a * dt * dt;
            v += a * dt;
        }
        (ts, out)
    }

    fn rmse(a: impl Iterator<Item = f64>) -> f64 {
        let v: Vec<f64> = a.collect();
        (v.iter().map(|e| e * e).sum::<f64>() / v.len() as f64).sqrt()
    }

    #[test]
    fn smoothing_beats_raw_measurements_and_finite_differences() {
        let (t, truth) = truth();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let nx = Normal::new(0.0, 0.15).unwrap();
        let ny = Normal::new(0.0, 0.3).unwrap();
        let xs: Vec<f64> = truth.iter().map(|s| s.x + nx.sample(&mut rng)).collect();
        let ys: Vec<f64> = truth.iter().map(|s| s.y + ny.sample(&mut rng)).collect();
        let est = smooth(&t, &xs, &ys, 15.0, &EkfParams::default());
        // Finite differences of the noisy positions: what NGSIM's own speeds look like.
        let fd_v: Vec<f64> = (1..ys.len()).map(|k| (ys[k] - ys[k - 1]) / 0.1).collect();
        let fd_vx: Vec<f64> = (1..xs.len()).map(|k| (xs[k] - xs[k - 1]) / 0.1).collect();
        let raw_x = rmse(xs.iter().zip(&truth).map(|(m, s)| m - s.x));
        let ekf_x = rmse(est.iter().zip(&truth).map(|(e, s)| e.x - s.x));
        let raw_v = rmse(fd_v.iter().zip(&truth[1..]).map(|(m, s)| m - s.speed));
        let ekf_v = rmse(est.iter().zip(&truth).map(|(e, s)| e.speed - s.speed));
        let raw_vx = rmse(
            fd_vx
                .iter()
                .zip(&truth[1..])
                .map(|(m, s)| m - s.lateral_velocity),
        );
        let ekf_vx = rmse(
            est.iter()
                .zip(&truth)
                .map(|(e, s)| e.lateral_velocity - s.lateral_velocity),
        );
        let ekf_a = rmse(
            est.iter()
                .zip(&truth)
                .map(|(e, s)| e.acceleration - s.acceleration),
        );
        assert!(ekf_x < 0.6 * raw_x, "x: ekf {ekf_x:.3} raw {raw_x:.3}");
        assert!(ekf_v < 0.15 * raw_v, "v: ekf {ekf_v:.3} raw {raw_v:.3}");
        assert!(
            ekf_vx < 0.25 * raw_vx,
            "vx: ekf {ekf_vx:.3} raw {raw_vx:.3}"
        );
        assert!(ekf_a < 0.5, "a: {ekf_a:.3}");
        // The lane change's peak lateral speed (1.41 m/s) survives smoothing.
        let peak = est.iter().map(|e| e.lateral_velocity).fold(0.0, f64::max);
        assert!((peak - 1.414).abs() < 0.3, "peak {peak}");
    }

    #[test]
    fn the_filter_does_not_see_the_future() {
        // Changing the measurements after frame 60 leaves the filter's first 61 estimates
        // unchanged and moves the smoother's.
        let (t, truth) = truth();
        let xs: Vec<f64> = truth.iter().map(|s| s.x).collect();
        let ys: Vec<f64> = truth.iter().map(|s| s.y).collect();
        let mut xs2 = xs.clone();
        for x in &mut xs2[61..] {
            *x += 1.0;
        }
        let p = Estimators::default();
        let a = filter_and_smooth(&t, &xs, &ys, 15.0, &p);
        let b = filter_and_smooth(&t, &xs2, &ys, 15.0, &p);
        assert_eq!(a.filtered[..61], b.filtered[..61]);
        assert_ne!(a.filtered[61], b.filtered[61]);
        assert_ne!(a.smoothed[55], b.smoothed[55]);
        // The filter lags a lane change the smoother sees coming: at its start (4 s) the
        // smoother already knows the lateral speed is rising.
        assert!(a.smoothed[45].lateral_velocity > a.filtered[45].lateral_velocity);
    }

    #[test]
    fn the_current_state_is_the_trackers_last_estimate() {
        // 2 s of the lane change's middle, measured with noise: the estimate is the forward
        // filter's last one (first speed from the first half second), and near the truth.
        let (t, truth) = truth();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let noise = Normal::new(0.0, 0.1).unwrap();
        let span = 40..61;
        let ts: Vec<f64> = t[span.clone()].to_vec();
        let xs: Vec<f64> = truth[span.clone()]
            .iter()
            .map(|s| s.x + noise.sample(&mut rng))
            .collect();
        let ys: Vec<f64> = truth[span.clone()]
            .iter()
            .map(|s| s.y + noise.sample(&mut rng))
            .collect();
        let got = current_state(&ts, &xs, &ys).unwrap();
        let v0 = (ys[5] - ys[0]) / (ts[5] - ts[0]);
        let want = *forward(&ts, &xs, &ys, v0, &EkfParams::tracker())
            .filt_s
            .last()
            .unwrap();
        assert_eq!(got, output(&want));
        let last = &truth[60];
        assert!(
            (got.speed - last.speed).abs() < 1.0,
            "{got:?} against {last:?}"
        );
        assert!(
            (got.lateral_velocity - last.lateral_velocity).abs() < 0.4,
            "{got:?} against {last:?}"
        );
        assert!(current_state(&[], &[], &[]).is_none());
        assert_eq!(current_state(&[0.0], &[1.0], &[2.0]).unwrap().x, 1.0);
    }

    #[test]
    fn gaps_and_single_points() {
        let est = smooth(&[0.0], &[1.0], &[2.0], 10.0, &EkfParams::default());
        assert_eq!(est.len(), 1);
        assert_eq!((est[0].x, est[0].y), (1.0, 2.0));
        // Constant speed with a missing stretch: speed is recovered across the gap.
        let t: Vec<f64> = (0..50)
            .filter(|k| !(20..30).contains(k))
            .map(|k| k as f64 * 0.1)
            .collect();
        let ys: Vec<f64> = t.iter().map(|t| 12.0 * t).collect();
        let xs = vec![3.0; t.len()];
        let est = smooth(&t, &xs, &ys, 12.0, &EkfParams::default());
        assert!(est.iter().all(|e| (e.speed - 12.0).abs() < 0.05));
    }
}
