//! The state transition s_{t+1} = f(a_t, s_t) (linear, paper Section III-C) and the feasibility
//! check of Algorithm 1.
//!
//! Besides the limits on speeds and accelerations, a step must keep both vehicles on the road:
//! a vehicle whose body would end past an outer edge, or that could no longer stop its lateral
//! motion before one at `max_lateral_accel`, is refused (unless it moves back towards the road).
//!
//! An action is a = {lateral move of P, dv_pred, lateral move of the reference, dv_ref} over one
//! step of `dt` seconds, in the road frame. The lateral move is read as the decoder's layout
//! says ([`ActionKind`]): a displacement (the paper) or a change of lateral velocity, the
//! position then advancing with the mean of the old and new lateral velocity. Longitudinal
//! positions advance with the mean of the old and new speed (exact for constant acceleration
//! within the step).

use crate::features::{ActionKind, JointState, VehicleState};

/// Data sampling rate f_s of NGSIM and of every model here (Hz).
pub const SAMPLING_RATE_HZ: f64 = 10.0;
/// Step length (s).
pub const DT: f64 = 1.0 / SAMPLING_RATE_HZ;
use serde::{Deserialize, Serialize};

/// Moves one vehicle by its lateral move `lat` and speed change `dv`.
fn advance(s: &VehicleState, lat: f64, dv: f64, kind: ActionKind, dt: f64) -> VehicleState {
    let v = s.v + dv;
    let (x, vx) = match kind {
        ActionKind::Displacement => (s.x + lat, lat / dt),
        ActionKind::LateralVelocityChange => {
            let vx = s.vx + lat;
            (s.x + 0.5 * (s.vx + vx) * dt, vx)
        }
    };
    VehicleState {
        x,
        y: s.y + 0.5 * (s.v + v) * dt,
        v,
        vx,
    }
}

/// Applies a road-frame action to a joint state.
pub fn step(s: &JointState, a: &[f32; 4], kind: ActionKind, dt: f64) -> JointState {
    JointState {
        pred: advance(&s.pred, a[0] as f64, a[1] as f64, kind, dt),
        reference: advance(&s.reference, a[2] as f64, a[3] as f64, kind, dt),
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
    /// Largest change of lateral speed per second (m/s^2), for decoders whose action is one
    /// (a displacement action has no lateral velocity of its own to change).
    pub max_lateral_accel: f64,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_accel: 4.0,
            max_decel: 8.0,
            max_lateral_speed: 3.0,
            max_lateral_accel: 4.0,
        }
    }
}

/// Why an action was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Infeasible {
    /// Acceleration or deceleration past the limits.
    Acceleration,
    /// Lateral speed (or its change) past the limit.
    LateralSpeed,
    /// A speed would become negative.
    NegativeSpeed,
    /// The two vehicles would overlap.
    Overlap,
    /// A vehicle would leave the road, or could no longer stop before its edge.
    OffRoad,
}

/// Footprint of the two vehicles and the road they drive on, for the overlap and road tests.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Footprints {
    /// P's length and width (m).
    pub pred: (f64, f64),
    /// Reference's length and width (m).
    pub reference: (f64, f64),
    /// The road's outer edges (lateral, m), left then right.
    pub road: (f64, f64),
}

/// How far (m) the body of a vehicle of width `w` centred at `x` sticks out past the road's
/// edges (0 on the road). On a road narrower than the vehicle, past its middle.
pub fn off_road(x: f64, w: f64, (left, right): (f64, f64)) -> f64 {
    let half = (0.5 * w).min(0.5 * (right - left));
    (left + half - x).max(x - (right - half)).max(0.0)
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

/// Whether the two vehicles of a joint state overlap.
pub fn overlaps(s: &JointState, fp: &Footprints) -> bool {
    overlap(
        s.pred.x,
        s.pred.y,
        fp.pred,
        s.reference.x,
        s.reference.y,
        fp.reference,
    )
}

impl Limits {
    /// Checks the kinematic limits of a road-frame action on both vehicles, then that both stay
    /// on the road, then the overlap of the resulting state. Returns the first violation found.
    pub fn check(
        &self,
        s: &JointState,
        a: &[f32; 4],
        kind: ActionKind,
        dt: f64,
        fp: &Footprints,
    ) -> Result<JointState, Infeasible> {
        self.check_with(s, a, kind, dt, fp, None)
    }

    /// [`Limits::check`], with the reference's next state fixed when `reference` is given (the
    /// ego following its plan): then only P's part of the action is read and checked.
    pub fn check_with(
        &self,
        s: &JointState,
        a: &[f32; 4],
        kind: ActionKind,
        dt: f64,
        fp: &Footprints,
        reference: Option<&VehicleState>,
    ) -> Result<JointState, Infeasible> {
        let mut next = step(s, a, kind, dt);
        self.check_vehicle(&s.pred, &next.pred, a[1] as f64, a[0] as f64, kind, dt)?;
        match reference {
            Some(r) => next.reference = *r,
            None => self.check_vehicle(
                &s.reference,
                &next.reference,
                a[3] as f64,
                a[2] as f64,
                kind,
                dt,
            )?,
        }
        if next.pred.v < 0.0 || next.reference.v < 0.0 {
            return Err(Infeasible::NegativeSpeed);
        }
        let leaves = |now: &VehicleState, then: &VehicleState, (_, w): (f64, f64)| {
            self.leaves_road(now, then, w, fp.road, kind)
        };
        if leaves(&s.pred, &next.pred, fp.pred)
            || (reference.is_none() && leaves(&s.reference, &next.reference, fp.reference))
        {
            return Err(Infeasible::OffRoad);
        }
        if overlaps(&next, fp) {
            return Err(Infeasible::Overlap);
        }
        Ok(next)
    }

    /// Where a vehicle's centre comes to rest laterally if it brakes its lateral speed at
    /// `max_lateral_accel` from state `s`; a displacement action can stop at once.
    fn lateral_stop(&self, s: &VehicleState, kind: ActionKind) -> f64 {
        match kind {
            ActionKind::Displacement => s.x,
            ActionKind::LateralVelocityChange => {
                s.x + s.vx * s.vx.abs() / (2.0 * self.max_lateral_accel)
            }
        }
    }

    /// Whether the move from `now` to `then` takes a vehicle of width `w` (further) off the
    /// road: where it could stop afterwards sticks out more than where it could stop before.
    /// Measuring at the stopping point refuses a sideways drift while it can still be braked,
    /// not only once the body is over the edge.
    pub fn leaves_road(
        &self,
        now: &VehicleState,
        then: &VehicleState,
        w: f64,
        road: (f64, f64),
        kind: ActionKind,
    ) -> bool {
        let out = |s| off_road(self.lateral_stop(s, kind), w, road);
        out(then) > out(now) + 1e-9
    }

    /// One vehicle's move from `now` to `then` by speed change `dv` and lateral move `lat`.
    fn check_vehicle(
        &self,
        now: &VehicleState,
        then: &VehicleState,
        dv: f64,
        lat: f64,
        kind: ActionKind,
        dt: f64,
    ) -> Result<(), Infeasible> {
        let acc = dv / dt;
        if acc.is_nan() || acc > self.max_accel || acc < -self.max_decel {
            return Err(Infeasible::Acceleration);
        }
        if lat.is_nan() || then.vx.abs() > self.max_lateral_speed {
            return Err(Infeasible::LateralSpeed);
        }
        if kind == ActionKind::LateralVelocityChange
            && ((then.vx - now.vx) / dt).abs() > self.max_lateral_accel
        {
            return Err(Infeasible::LateralSpeed);
        }
        Ok(())
    }

    /// Clamps a road-frame action into the kinematic limits and onto the road (used once
    /// redraws are exhausted); overlap cannot be clamped away and is left to the
    /// whole-trajectory redraw.
    pub fn clamp(
        &self,
        s: &JointState,
        a: &[f32; 4],
        kind: ActionKind,
        dt: f64,
        fp: &Footprints,
    ) -> [f32; 4] {
        let vmax = self.max_lateral_speed;
        // The largest change of lateral speed in one step.
        let d = self.max_lateral_accel * dt;
        let lat = |now: &VehicleState, l: f64, w: f64| {
            let l = match kind {
                ActionKind::Displacement => l.clamp(-vmax * dt, vmax * dt),
                ActionKind::LateralVelocityChange => {
                    let vx = (now.vx + l)
                        .clamp(now.vx - d, now.vx + d)
                        .clamp(-vmax, vmax);
                    vx - now.vx
                }
            };
            if !self.leaves_road(now, &advance(now, l, 0.0, kind, dt), w, fp.road, kind) {
                return l;
            }
            // Off the road otherwise: stay put (displacement), or brake the lateral speed as
            // hard as the limit allows, which keeps the stopping point where it was.
            match kind {
                ActionKind::Displacement => 0.0,
                ActionKind::LateralVelocityChange => -now.vx.clamp(-d, d),
            }
        };
        let dv = |v: f64, dv: f64| dv.clamp(-self.max_decel * dt, self.max_accel * dt).max(-v);
        [
            lat(&s.pred, a[0] as f64, fp.pred.1) as f32,
            dv(s.pred.v, a[1] as f64) as f32,
            lat(&s.reference, a[2] as f64, fp.reference.1) as f32,
            dv(s.reference.v, a[3] as f64) as f32,
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s0() -> JointState {
        JointState {
            pred: VehicleState {
                x: 5.25,
                y: 100.0,
                v: 20.0,
                vx: 0.0,
            },
            reference: VehicleState {
                x: 1.75,
                y: 80.0,
                v: 10.0,
                vx: 0.5,
            },
        }
    }
    /// Three lanes of 3.5 m: the road spans [0, 10.5].
    const FP: Footprints = Footprints {
        pred: (4.5, 1.8),
        reference: (4.5, 1.8),
        road: (0.0, 10.5),
    };
    const D: ActionKind = ActionKind::Displacement;
    const V: ActionKind = ActionKind::LateralVelocityChange;

    #[test]
    fn step_by_hand() {
        // +0.2 m/s over 0.1 s: y advances (20 + 20.2) / 2 * 0.1 = 2.01 m.
        let n = step(&s0(), &[0.1, 0.2, -0.05, -0.1], D, 0.1);
        assert!((n.pred.x - 5.35).abs() < 1e-6);
        assert!((n.pred.vx - 1.0).abs() < 1e-6);
        assert!((n.pred.y - 102.01).abs() < 1e-6);
        assert!((n.pred.v - 20.2).abs() < 1e-6);
        assert!((n.reference.x - 1.70).abs() < 1e-6);
        assert!((n.reference.y - 80.995).abs() < 1e-6);
        assert!((n.reference.v - 9.9).abs() < 1e-6);
        // Lateral velocity changes: P 0 -> 0.2 m/s moves (0 + 0.2) / 2 * 0.1 = 0.01 m; the
        // reference 0.5 -> 0.4 m/s moves 0.045 m.
        let n = step(&s0(), &[0.2, 0.0, -0.1, 0.0], V, 0.1);
        assert!((n.pred.x - 5.26).abs() < 1e-6 && (n.pred.vx - 0.2).abs() < 1e-6);
        assert!((n.reference.x - 1.795).abs() < 1e-6 && (n.reference.vx - 0.4).abs() < 1e-6);
    }

    #[test]
    fn feasibility_limits() {
        let l = Limits::default();
        assert!(l.check(&s0(), &[0.1, 0.3, 0.0, 0.0], D, 0.1, &FP).is_ok()); // 3 m/s^2
        let err = |a: [f32; 4], k| l.check(&s0(), &a, k, 0.1, &FP).err();
        assert_eq!(err([0.0, 0.5, 0.0, 0.0], D), Some(Infeasible::Acceleration)); // 5 m/s^2
        assert_eq!(
            err([0.0, 0.0, 0.0, -0.9], D),
            Some(Infeasible::Acceleration)
        ); // -9 m/s^2
        assert_eq!(
            err([0.31, 0.0, 0.0, 0.0], D),
            Some(Infeasible::LateralSpeed)
        );
        assert_eq!(
            err([f32::NAN, 0.0, 0.0, 0.0], D),
            Some(Infeasible::LateralSpeed)
        );
        assert_eq!(
            err([0.0, f32::NAN, 0.0, 0.0], D),
            Some(Infeasible::Acceleration)
        );
        // Velocity changes: 0.3 m/s in 0.1 s is 3 m/s^2 (fine), 0.5 is 5 m/s^2 (not).
        assert_eq!(err([0.3, 0.0, 0.0, 0.0], V), None);
        assert_eq!(err([0.5, 0.0, 0.0, 0.0], V), Some(Infeasible::LateralSpeed));
        let fast = JointState {
            pred: VehicleState {
                vx: 2.9,
                ..s0().pred
            },
            ..s0()
        };
        assert_eq!(
            l.check(&fast, &[0.2, 0.0, 0.0, 0.0], V, 0.1, &FP).err(),
            Some(Infeasible::LateralSpeed)
        ); // 3.1 m/s
        let slow = JointState {
            pred: VehicleState {
                v: 0.05,
                ..s0().pred
            },
            ..s0()
        };
        assert_eq!(
            l.check(&slow, &[0.0, -0.1, 0.0, 0.0], D, 0.1, &FP).err(),
            Some(Infeasible::NegativeSpeed)
        );
        // Reference right beside P: overlap.
        let beside = JointState {
            reference: VehicleState {
                x: 5.0,
                y: 100.5,
                ..s0().reference
            },
            ..s0()
        };
        assert_eq!(
            l.check(&beside, &[0.0; 4], D, 0.1, &FP).err(),
            Some(Infeasible::Overlap)
        );
        let c = l.clamp(&slow, &[0.5, -0.9, -0.5, 0.9], D, 0.1, &FP);
        assert_eq!(c, [0.3, -0.05, -0.3, 0.4]);
        // Velocity changes clamp to 0.4 m/s per step, then to the speed limit.
        let c = l.clamp(&fast, &[0.9, 0.0, -0.9, 0.0], V, 0.1, &FP);
        assert!(
            (c[0] - 0.1).abs() < 1e-6 && (c[2] + 0.4).abs() < 1e-6,
            "{c:?}"
        );
    }

    #[test]
    fn a_fixed_reference_is_placed_not_checked() {
        let l = Limits::default();
        // The reference's own action (-9 m/s^2) is ignored; its next state is the one given.
        let fixed = VehicleState {
            x: 1.75,
            y: 81.0,
            v: 10.0,
            vx: 0.0,
        };
        let next = l
            .check_with(&s0(), &[0.0, 0.1, 0.0, -0.9], D, 0.1, &FP, Some(&fixed))
            .unwrap();
        assert_eq!(next.reference, fixed);
        assert_eq!(next.pred, step(&s0(), &[0.0, 0.1, 0.0, 0.0], D, 0.1).pred);
        // P's part is still checked, and so is the overlap with the placed reference.
        let err =
            |a: [f32; 4], r: &VehicleState| l.check_with(&s0(), &a, D, 0.1, &FP, Some(r)).err();
        assert_eq!(
            err([0.0, 0.5, 0.0, 0.0], &fixed),
            Some(Infeasible::Acceleration)
        );
        let on_p = VehicleState {
            x: 5.25,
            y: 101.0,
            ..fixed
        };
        assert_eq!(err([0.0; 4], &on_p), Some(Infeasible::Overlap));
    }

    #[test]
    fn road_edges_by_hand() {
        // A 1.8 m wide body stays on [0, 10.5] while its centre is in [0.9, 9.6].
        assert_eq!(off_road(5.0, 1.8, FP.road), 0.0);
        assert!((off_road(0.5, 1.8, FP.road) - 0.4).abs() < 1e-12);
        assert!((off_road(10.0, 1.8, FP.road) - 0.4).abs() < 1e-12);
        // Narrower than the body: measured from the road's middle.
        assert!((off_road(1.0, 1.8, (0.0, 1.0)) - 0.5).abs() < 1e-12);
        let l = Limits::default();
        let near = |x: f64, vx: f64| JointState {
            pred: VehicleState { x, vx, ..s0().pred },
            ..s0()
        };
        // Displacement: P at 9.5 m moving 0.2 m right would put its body 0.1 m over the edge.
        let err = |s: &JointState, a: [f32; 4], k| l.check(s, &a, k, 0.1, &FP).err();
        assert_eq!(
            err(&near(9.5, 0.0), [0.2, 0.0, 0.0, 0.0], D),
            Some(Infeasible::OffRoad)
        );
        assert_eq!(err(&near(9.5, 0.0), [0.05, 0.0, 0.0, 0.0], D), None);
        // Velocity changes: at 9.0 m, 2 m/s to the right, holding its speed it moves to 9.2 m,
        // from where braking at 4 m/s^2 takes 4 / 8 = 0.5 m: it stops at 9.7, past 9.6.
        assert_eq!(err(&near(9.0, 2.0), [0.0; 4], V), Some(Infeasible::OffRoad));
        // Braking by 0.39 m/s (3.9 m/s^2): it moves to 9.1805 at 1.61 m/s and stops at 9.50.
        assert_eq!(err(&near(9.0, 2.0), [-0.39, 0.0, 0.0, 0.0], V), None);
        // Already over the edge: moving back is allowed, moving further is not.
        assert_eq!(err(&near(0.5, 0.0), [0.1, 0.0, 0.0, 0.0], V), None);
        assert_eq!(
            err(&near(0.5, 0.0), [-0.1, 0.0, 0.0, 0.0], V),
            Some(Infeasible::OffRoad)
        );
        // The reference is checked too: from 1.0 m, 0.2 m left puts its body 0.1 m over.
        let r_near = JointState {
            reference: VehicleState {
                x: 1.0,
                ..s0().reference
            },
            ..s0()
        };
        assert_eq!(
            err(&r_near, [0.0, 0.0, -0.2, 0.0], D),
            Some(Infeasible::OffRoad)
        );
        // The clamp brakes instead: P's 2 m/s drops by the limit's 0.4 m/s.
        let c = l.clamp(&near(9.0, 2.0), &[0.3, 0.0, 0.0, 0.0], V, 0.1, &FP);
        assert!((c[0] + 0.4).abs() < 1e-6, "{c:?}");
        let c = l.clamp(&near(9.5, 0.0), &[0.2, 0.0, 0.0, 0.0], D, 0.1, &FP);
        assert_eq!(c[0], 0.0);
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
