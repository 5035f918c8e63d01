//! Post-hoc calibration of the samples' spread, fitted on real traffic (`scenecast calibrate`,
//! k-fold over disjoint window groups, docs/spread-calibration.md). The decoders learned their
//! spread from simulated drivers, and on real roads their 90 % intervals held the truth a
//! quarter of the time: too sure of themselves. At time t of the horizon each area's samples of
//! P are spread around the area's mean at t by a factor, and each sample is moved by one
//! standard normal draw per axis times a width that grows with t (a trajectory moved as a whole,
//! so it stays smooth):
//!
//! `x' = m(t) + scale(t) (x - m(t)) + z sigma(t)`, laterally and longitudinally,
//!
//! with `scale` and `sigma` fitted at [`KNOTS_S`] (CRPS of the held-out mixture) and linear in
//! between, from (0 s: scale 1, sigma 0). P's speed moves with its longitudinal position, and
//! each sample's reference track along the road with it, so that which gap P takes stays the
//! sampler's. The reference's lateral track, the insertion step and the redraw counters are the
//! sampler's; the predictor leaves what-if and ego-plan areas (conditional questions) as drawn.

use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

/// Times of the horizon the calibration is fitted at (s); past the last it is held.
pub const KNOTS_S: [f64; 5] = [0.5, 1.0, 2.0, 3.0, 4.0];

/// The calibration of one axis at one knot.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Knot {
    /// Factor on each sample's deviation from its area's mean.
    pub scale: f64,
    /// Standard deviation of the whole-trajectory offset (m).
    pub sigma: f64,
}

impl Knot {
    /// No change.
    pub const IDENTITY: Knot = Knot {
        scale: 1.0,
        sigma: 0.0,
    };
}

/// The served spread calibration: per axis, one [`Knot`] per time of [`KNOTS_S`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SpreadCalibration {
    /// Lateral (x).
    pub lateral: Vec<Knot>,
    /// Longitudinal (y).
    pub longitudinal: Vec<Knot>,
}

impl Default for SpreadCalibration {
    fn default() -> Self {
        SpreadCalibration {
            lateral: vec![Knot::IDENTITY; KNOTS_S.len()],
            longitudinal: vec![Knot::IDENTITY; KNOTS_S.len()],
        }
    }
}

/// The domain of the offsets' random stream, apart from the sampler's streams of the same seed.
const STREAM: u64 = 0x5052_4541_4400_0001;

impl SpreadCalibration {
    /// Every knot finite, scales at least 1 and widths not negative, one per time.
    pub fn check(&self) -> Result<(), String> {
        for (name, axis) in [
            ("lateral", &self.lateral),
            ("longitudinal", &self.longitudinal),
        ] {
            if axis.len() != KNOTS_S.len() {
                return Err(format!(
                    "{name}: {} knots, expected {}",
                    axis.len(),
                    KNOTS_S.len()
                ));
            }
            if axis.iter().any(|k| {
                !(k.scale.is_finite() && k.scale >= 1.0 && k.sigma.is_finite() && k.sigma >= 0.0)
            }) {
                return Err(format!("{name}: scales must be >= 1 and widths >= 0"));
            }
        }
        Ok(())
    }

    /// The knot of `axis` (0 lateral, 1 longitudinal) at time `t` (s): linear between knots,
    /// from the identity at 0, held past the last.
    pub fn at(&self, axis: usize, t: f64) -> Knot {
        let knots = if axis == 0 {
            &self.lateral
        } else {
            &self.longitudinal
        };
        let mut prev = (0.0, Knot::IDENTITY);
        for (&tk, &k) in KNOTS_S.iter().zip(knots) {
            if t <= tk {
                let u = (t - prev.0) / (tk - prev.0);
                return Knot {
                    scale: prev.1.scale + u * (k.scale - prev.1.scale),
                    sigma: prev.1.sigma + u * (k.sigma - prev.1.sigma),
                };
            }
            prev = (tk, k);
        }
        prev.1
    }

    /// The per-sample offsets' standard normal draws (lateral, longitudinal) of one area's
    /// samples: a stream of their own from `seed`, the same whatever the worker.
    pub fn draws(seed: u64, n: usize) -> Vec<[f64; 2]> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ STREAM);
        (0..n)
            .map(|_| {
                [
                    StandardNormal.sample(&mut rng),
                    StandardNormal.sample(&mut rng),
                ]
            })
            .collect()
    }

    /// Calibrates one area's samples in place: P's tracks (x, y, speed per step of `dt` s)
    /// with the draws of `seed`; each reference track, where given, moves along the road with
    /// its sample's P, so that where P ends against its reference (ahead for a pass, behind for
    /// a yield) is the sampler's. The reference's lateral track stays as drawn.
    pub fn apply(
        &self,
        pred: &mut [&mut [[f32; 3]]],
        reference: &mut [&mut [[f32; 3]]],
        seed: u64,
        dt: f64,
    ) {
        let z = SpreadCalibration::draws(seed, pred.len());
        let steps = pred.iter().map(|s| s.len()).max().unwrap_or(0);
        // What each sample's longitudinal position moved by at the previous step, to move its
        // speed with it.
        let mut moved_before = vec![0.0f64; pred.len()];
        for k in 0..steps {
            let t = (k + 1) as f64 * dt;
            let knots = [self.at(0, t), self.at(1, t)];
            let running: Vec<usize> = (0..pred.len()).filter(|&i| k < pred[i].len()).collect();
            if running.is_empty() {
                continue;
            }
            let mean = |axis: usize| {
                running
                    .iter()
                    .map(|&i| pred[i][k][axis] as f64)
                    .sum::<f64>()
                    / running.len() as f64
            };
            let means = [mean(0), mean(1)];
            for &i in &running {
                let p = &mut pred[i][k];
                let mut moved = [0.0; 2];
                for axis in 0..2 {
                    let v = p[axis] as f64;
                    let new = means[axis]
                        + knots[axis].scale * (v - means[axis])
                        + z[i][axis] * knots[axis].sigma;
                    moved[axis] = new - v;
                    p[axis] = new as f32;
                }
                let speed_change = (moved[1] - moved_before[i]) / dt;
                p[2] = (p[2] as f64 + speed_change).max(0.0) as f32;
                if let Some(r) = reference.get_mut(i).and_then(|r| r.get_mut(k)) {
                    r[1] = (r[1] as f64 + moved[1]) as f32;
                    r[2] = (r[2] as f64 + speed_change).max(0.0) as f32;
                }
                moved_before[i] = moved[1];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn traj(points: &[[f32; 3]]) -> Vec<[f32; 3]> {
        points.to_vec()
    }

    fn apply(c: &SpreadCalibration, s: &mut [Vec<[f32; 3]>], seed: u64) {
        let mut tracks: Vec<&mut [[f32; 3]]> = s.iter_mut().map(|t| t.as_mut_slice()).collect();
        c.apply(&mut tracks, &mut [], seed, 0.1);
    }

    fn cal(scale: f64, sigma: f64) -> SpreadCalibration {
        let k = Knot { scale, sigma };
        SpreadCalibration {
            lateral: vec![k; 5],
            longitudinal: vec![k; 5],
        }
    }

    #[test]
    fn knots_interpolate_from_the_identity() {
        let mut c = cal(3.0, 0.4);
        c.lateral[1] = Knot {
            scale: 5.0,
            sigma: 0.8,
        };
        // Halfway to the first knot: halfway from the identity.
        let k = c.at(0, 0.25);
        assert!((k.scale - 2.0).abs() < 1e-12 && (k.sigma - 0.2).abs() < 1e-12);
        // Halfway between 0.5 s and 1 s.
        let k = c.at(0, 0.75);
        assert!((k.scale - 4.0).abs() < 1e-12 && (k.sigma - 0.6).abs() < 1e-12);
        assert_eq!(
            c.at(1, 4.0),
            Knot {
                scale: 3.0,
                sigma: 0.4
            }
        );
        assert_eq!(
            c.at(1, 8.0),
            Knot {
                scale: 3.0,
                sigma: 0.4
            }
        );
        assert_eq!(c.at(1, 0.0), Knot::IDENTITY);
        assert!(c.check().is_ok());
        assert!(cal(0.5, 0.0).check().is_err());
    }

    #[test]
    fn scale_spreads_around_the_mean_and_moves_the_speed_with_the_position() {
        // Two samples 2 m apart laterally and longitudinally at every step, scale 3, no offset:
        // 6 m apart around the same mean once the knots are reached (from 0.5 s).
        let a: Vec<[f32; 3]> = (1..=10)
            .map(|k| [1.0, 10.0 * k as f32 * 0.1, 10.0])
            .collect();
        let b: Vec<[f32; 3]> = (1..=10)
            .map(|k| [3.0, 10.0 * k as f32 * 0.1 + 2.0, 10.0])
            .collect();
        let mut s = vec![traj(&a), traj(&b)];
        apply(&cal(3.0, 0.0), &mut s, 7);
        for (k, (p, q)) in s[0].iter().zip(&s[1]).enumerate().skip(4) {
            assert!((q[0] - p[0] - 6.0).abs() < 1e-5);
            let mid = 0.5 * (p[1] + q[1]);
            assert!((mid - (10.0 * (k + 1) as f32 * 0.1 + 1.0)).abs() < 1e-4);
        }
        // Before 0.5 s the factor ramps from 1: at 0.1 s it is 1.4, so 2.8 m apart.
        assert!((s[1][0][0] - s[0][0][0] - 2.8).abs() < 1e-5);
        // The first sample's position moved back by 0.4 m at step 0 and 0.8 m at step 1, so its
        // speed drops by 4 m/s at both; once the factor is constant the speed is its own again.
        assert!((s[0][0][2] - 6.0).abs() < 1e-4, "{:?}", s[0][0]);
        assert!((s[0][1][2] - 6.0).abs() < 1e-4, "{:?}", s[0][1]);
        assert!((s[0][6][2] - 10.0).abs() < 1e-4, "{:?}", s[0][6]);
    }

    #[test]
    fn the_reference_moves_with_p_along_the_road_only() {
        // P 10 m ahead of its reference in every sample; a width of 3 m on both axes: the
        // reference moves along the road with its sample's P, so P stays 10 m ahead, and it
        // keeps its lateral track.
        let p: Vec<[f32; 3]> = (1..=40).map(|k| [5.0, 20.0 + k as f32, 10.0]).collect();
        let r: Vec<[f32; 3]> = (1..=40).map(|k| [2.0, 10.0 + k as f32, 10.0]).collect();
        let mut ps: Vec<Vec<[f32; 3]>> = (0..50).map(|_| p.clone()).collect();
        let mut rs: Vec<Vec<[f32; 3]>> = (0..50).map(|_| r.clone()).collect();
        let mut pt: Vec<&mut [[f32; 3]]> = ps.iter_mut().map(|t| t.as_mut_slice()).collect();
        let mut rt: Vec<&mut [[f32; 3]]> = rs.iter_mut().map(|t| t.as_mut_slice()).collect();
        cal(1.0, 3.0).apply(&mut pt, &mut rt, 9, 0.1);
        let moved = ps
            .iter()
            .filter(|t| (t[30][1] - p[30][1]).abs() > 0.1)
            .count();
        assert!(moved > 40, "{moved}");
        for (a, b) in ps.iter().zip(&rs) {
            for k in 0..40 {
                assert!((a[k][1] - b[k][1] - 10.0).abs() < 1e-4);
                assert_eq!(b[k][0], 2.0);
            }
        }
    }

    #[test]
    fn offsets_move_whole_samples_and_repeat_for_a_seed() {
        let a: Vec<[f32; 3]> = (1..=40).map(|k| [2.0, k as f32, 10.0]).collect();
        let mut s: Vec<Vec<[f32; 3]>> = (0..400).map(|_| traj(&a)).collect();
        let mut again = s.clone();
        apply(&cal(1.0, 0.5), &mut s, 3);
        apply(&cal(1.0, 0.5), &mut again, 3);
        assert_eq!(s, again);
        // Identical samples: each is moved by its draw times the width, the same draw at every
        // step (0.25 of it at 0.1 s, all of it from 0.5 s).
        let z = SpreadCalibration::draws(3, 400);
        for (i, t) in s.iter().enumerate() {
            assert!((t[20][0] as f64 - (2.0 + 0.5 * z[i][0])).abs() < 1e-5);
            assert!((t[0][0] as f64 - (2.0 + 0.1 * z[i][0])).abs() < 1e-5);
        }
        // The draws are standard normal: mean ~0, variance ~1 over 400.
        let xs: Vec<f64> = z.iter().map(|d| d[1]).collect();
        let m = xs.iter().sum::<f64>() / 400.0;
        let v = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / 400.0;
        assert!(m.abs() < 0.15 && (v - 1.0).abs() < 0.2, "{m} {v}");
    }
}
