//! The state transition s_{t+1} = f(a_t, s_t) (linear, paper Section III-C) and the feasibility
//! check of Algorithm 1.
//!
//! An action is a = {dx_pred, dv_pred, dx_ref, dv_ref} over one step of `dt` seconds: lateral
//! displacements and speed changes. Longitudinal positions advance with the mean of the old and
//! new speed (exact for constant acceleration within the step).

use crate::features::JointState;
use serde::{Deserialize, Serialize};

/// Applies an action to a joint state.
pub fn step(s: &JointState, a: &[f32; 4], dt: f64) -> JointState {
    let v_pred = s.v_pred + a[1] as f64;
    let v_ref = s.v_ref + a[3] as f64;
    JointState {
        x_pred: s.x_pred + a[0] as f64,
        y_pred: s.y_pred + 0.5 * (s.v_pred + v_pred) * dt,
        v_pred,
        x_ref: s.x_ref + a[2] as f64,
        y_ref: s.y_ref + 0.5 * (s.v_ref + v_ref) * dt,
        v_ref,
    }
}

/// Physical limits an action must respect. Defaults are firm but ordinary highway driving:
/// NGSIM accelerations are clipped at 3.4 m/s^2 and hard braking reaches about 8 m/s^2.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Limits {
    /// Largest acceleration (m/s^2).
    pub max_accel: f64,
    /// Largest deceleration, positive (m/s^2).
    pub max_decel: f64,
    /// Largest lateral speed (m/s).
    pub max_lateral_speed: f64,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_accel: 4.0,
            max_decel: 8.0,
            max_lateral_speed: 3.0,
        }
    }
}

/// Why an action was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Infeasible {
    /// Acceleration or deceleration past the limits.
    Acceleration,
    /// Lateral speed past the limit.
    LateralSpeed,
    /// A speed would become negative.
    NegativeSpeed,
    /// The two vehicles would overlap.
    Overlap,
}

/// Footprint of the two vehicles, for the overlap test.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Footprints {
    /// P's length and width (m).
    pub pred: (f64, f64),
    /// Reference's length and width (m).
    pub reference: (f64, f64),
}

/// Whether two vehicle rectangles (front position y, centre x) overlap.
pub fn overlap(
    x1: f64,
    y1: f64,
    (l1, w1): (f64, f64),
    x2: f64,
    y2: f64,
    (l2, w2): (f64, f64),
) -> bool {
    let lateral = (x1 - x2).abs() < 0.5 * (w1 + w2);
    let longitudinal = y1 - l1 < y2 && y2 - l2 < y1;
    lateral && longitudinal
}

impl Limits {
    /// Checks the kinematic limits of an action on both vehicles, then the overlap of the
    /// resulting state. Returns the first violation found.
    pub fn check(
        &self,
        s: &JointState,
        a: &[f32; 4],
        dt: f64,
        fp: &Footprints,
    ) -> Result<JointState, Infeasible> {
        for (dx, dv) in [(a[0] as f64, a[1] as f64), (a[2] as f64, a[3] as f64)] {
            let acc = dv / dt;
            if acc.is_nan() || acc > self.max_accel || acc < -self.max_decel {
                return Err(Infeasible::Acceleration);
            }
            if dx.is_nan() || (dx / dt).abs() > self.max_lateral_speed {
                return Err(Infeasible::LateralSpeed);
            }
        }
        let next = step(s, a, dt);
        if next.v_pred < 0.0 || next.v_ref < 0.0 {
            return Err(Infeasible::NegativeSpeed);
        }
        if overlap(
            next.x_pred,
            next.y_pred,
            fp.pred,
            next.x_ref,
            next.y_ref,
            fp.reference,
        ) {
            return Err(Infeasible::Overlap);
        }
        Ok(next)
    }

    /// Clamps an action into the kinematic limits (used once redraws are exhausted); overlap
    /// cannot be clamped away and is left to the whole-trajectory redraw.
    pub fn clamp(&self, s: &JointState, a: &[f32; 4], dt: f64) -> [f32; 4] {
        let lat = self.max_lateral_speed * dt;
        let dv = |v: f64, dv: f64| dv.clamp(-self.max_decel * dt, self.max_accel * dt).max(-v);
        [
            (a[0] as f64).clamp(-lat, lat) as f32,
            dv(s.v_pred, a[1] as f64) as f32,
            (a[2] as f64).clamp(-lat, lat) as f32,
            dv(s.v_ref, a[3] as f64) as f32,
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s0() -> JointState {
        JointState {
            x_pred: 5.25,
            y_pred: 100.0,
            v_pred: 20.0,
            x_ref: 1.75,
            y_ref: 80.0,
            v_ref: 10.0,
        }
    }
    const FP: Footprints = Footprints {
        pred: (4.5, 1.8),
        reference: (4.5, 1.8),
    };

    #[test]
    fn step_by_hand() {
        // +0.2 m/s over 0.1 s: y advances (20 + 20.2) / 2 * 0.1 = 2.01 m.
        let n = step(&s0(), &[0.1, 0.2, -0.05, -0.1], 0.1);
        assert!((n.x_pred - 5.35).abs() < 1e-6);
        assert!((n.y_pred - 102.01).abs() < 1e-6);
        assert!((n.v_pred - 20.2).abs() < 1e-6);
        assert!((n.x_ref - 1.70).abs() < 1e-6);
        assert!((n.y_ref - 80.995).abs() < 1e-6);
        assert!((n.v_ref - 9.9).abs() < 1e-6);
    }

    #[test]
    fn feasibility_limits() {
        let l = Limits::default();
        assert!(l.check(&s0(), &[0.1, 0.3, 0.0, 0.0], 0.1, &FP).is_ok()); // 3 m/s^2
        assert_eq!(
            l.check(&s0(), &[0.0, 0.5, 0.0, 0.0], 0.1, &FP),
            Err(Infeasible::Acceleration)
        ); // 5 m/s^2
        assert_eq!(
            l.check(&s0(), &[0.0, 0.0, 0.0, -0.9], 0.1, &FP),
            Err(Infeasible::Acceleration)
        ); // -9 m/s^2
        assert_eq!(
            l.check(&s0(), &[0.31, 0.0, 0.0, 0.0], 0.1, &FP),
            Err(Infeasible::LateralSpeed)
        );
        assert_eq!(
            l.check(&s0(), &[f32::NAN, 0.0, 0.0, 0.0], 0.1, &FP),
            Err(Infeasible::LateralSpeed)
        );
        assert_eq!(
            l.check(&s0(), &[0.0, f32::NAN, 0.0, 0.0], 0.1, &FP),
            Err(Infeasible::Acceleration)
        );
        let slow = JointState {
            v_pred: 0.05,
            ..s0()
        };
        assert_eq!(
            l.check(&slow, &[0.0, -0.1, 0.0, 0.0], 0.1, &FP),
            Err(Infeasible::NegativeSpeed)
        );
        // Reference right beside P: overlap.
        let beside = JointState {
            x_ref: 5.0,
            y_ref: 100.5,
            ..s0()
        };
        assert_eq!(
            l.check(&beside, &[0.0; 4], 0.1, &FP),
            Err(Infeasible::Overlap)
        );
        let c = l.clamp(&slow, &[0.5, -0.9, -0.5, 0.9], 0.1);
        assert_eq!(c, [0.3, -0.05, -0.3, 0.4]);
    }

    #[test]
    fn overlap_by_hand() {
        // fronts 4 m apart, each 4.5 m long: overlap; 5 m apart: not.
        assert!(overlap(0.0, 10.0, (4.5, 1.8), 0.0, 6.0, (4.5, 1.8)));
        assert!(!overlap(0.0, 10.0, (4.5, 1.8), 0.0, 5.0, (4.5, 1.8)));
        // side by side one lane apart: no overlap.
        assert!(!overlap(0.0, 10.0, (4.5, 1.8), 3.5, 10.0, (4.5, 1.8)));
    }
}
