//! The ego's candidate plans: what a planner asks as "what will they do if I do this?".
//!
//! The request names one vehicle of the scene as the ego and gives plans for it, each a
//! sequence of future states at 0.1 s. For every area in which the ego takes part (as the
//! reference, an observed vehicle of the condition, or the leader after a pass), the ego's part
//! of every roll-out follows the plan ([`EgoPath`]) instead of the decoder's reference action;
//! the predicted vehicle's actions are decoded from conditions that hold the planned ego state
//! at every step. docs/planner-queries.md has the rules and why SIMP is not re-weighted.

use crate::areas::Neighbours;
use crate::error::{Error, Result};
use crate::features::VehicleState;
use crate::kinematics::{DT, SAMPLING_RATE_HZ};
use crate::scene::{MAX_IMPLIED_SPEED, Scene, jump};
use serde::{Deserialize, Serialize};

/// Longest plan name (characters).
pub const MAX_PLAN_NAME: usize = 64;

/// The ego and its candidate plans, as they arrive.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EgoInput {
    /// Id of the ego vehicle in the scene.
    pub id: u64,
    /// Candidate plans; the response answers each with its own prediction set, in this order.
    pub plans: Vec<PlanInput>,
}

/// One candidate plan: the ego's states at t = 0.1, 0.2, ... s (point k at (k + 1) * 0.1 s, as
/// the points of a returned track). A plan shorter than the horizon is held at its last speed
/// and lateral position.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanInput {
    /// A name echoed in the response.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// Lateral positions (m).
    pub x: Vec<f64>,
    /// Longitudinal front positions (m).
    pub y: Vec<f64>,
    /// Speeds (m/s).
    pub speed: Vec<f64>,
}

/// The validated ego plans.
#[derive(Debug, Clone)]
pub struct EgoPlans {
    /// The ego's id.
    pub id: u64,
    /// The plans, in request order.
    pub plans: Vec<Plan>,
    /// Targets that have the ego among their neighbours car1..car7: the only ones whose areas
    /// a plan can touch (for the request's cost bound).
    pub touched_targets: usize,
}

/// One validated plan.
#[derive(Debug, Clone)]
pub struct Plan {
    /// Its name, if given.
    pub name: Option<String>,
    /// The ego's states over the horizon.
    pub path: EgoPath,
}

/// The ego's state at every step of the horizon: index k at t = k * dt (0 is the scene's
/// state), then held at the last speed and lateral position.
#[derive(Debug, Clone, PartialEq)]
pub struct EgoPath {
    /// The ego's id.
    pub id: u64,
    states: Vec<VehicleState>,
}

impl EgoPath {
    /// A path from the current state and the planned points (x, y, speed), extended to
    /// `horizon_steps` steps. The lateral velocity of a point is its lateral move over the step.
    pub fn new(id: u64, now: VehicleState, points: &[[f64; 3]], horizon_steps: usize) -> EgoPath {
        let mut states = Vec::with_capacity(horizon_steps + 1);
        states.push(now);
        for p in points.iter().take(horizon_steps) {
            let last = states[states.len() - 1];
            states.push(VehicleState {
                x: p[0],
                y: p[1],
                v: p[2],
                vx: (p[0] - last.x) / DT,
            });
        }
        while states.len() <= horizon_steps {
            let last = states[states.len() - 1];
            states.push(VehicleState {
                y: last.y + last.v * DT,
                vx: 0.0,
                ..last
            });
        }
        EgoPath { id, states }
    }

    /// The ego's state at step `k` (t = k * dt); past the horizon, the last one.
    pub fn at(&self, k: usize) -> VehicleState {
        self.states[k.min(self.states.len() - 1)]
    }

    /// The states of steps 1..=horizon, as (x, y, speed) points of a returned track.
    pub fn points(&self) -> Vec<[f32; 3]> {
        self.states[1..]
            .iter()
            .map(|s| [s.x as f32, s.y as f32, s.v as f32])
            .collect()
    }
}

impl EgoInput {
    /// Checks the ego and every plan: the ego in the scene, between one and `max_plans` plans,
    /// each of one to `max_horizon` seconds (the request limit) of finite points with speeds in [0, 90] m/s and no
    /// jump (a point more than 0.1 s x 90 m/s from the one before, the first from the ego).
    pub fn validate(
        self,
        scene: &Scene,
        targets: &[u64],
        horizon_steps: usize,
        max_plans: usize,
        max_horizon: f64,
    ) -> Result<EgoPlans> {
        let ego = scene.get(self.id).ok_or_else(|| {
            Error::field(
                "ego.id",
                format!("no vehicle with id {} in the scene", self.id),
            )
        })?;
        if self.plans.is_empty() || self.plans.len() > max_plans {
            return Err(Error::limit(
                "ego.plans",
                format!(
                    "must hold between 1 and {} plans, got {}",
                    max_plans,
                    self.plans.len()
                ),
            ));
        }
        let now = VehicleState {
            x: ego.x,
            y: ego.y,
            v: ego.speed,
            vx: ego.lateral_velocity,
        };
        let max_points = (max_horizon * SAMPLING_RATE_HZ).round() as usize;
        let plans = self
            .plans
            .into_iter()
            .enumerate()
            .map(|(k, p)| {
                let points = p.check(k, &now, max_points)?;
                Ok(Plan {
                    name: p.name,
                    path: EgoPath::new(self.id, now, &points, horizon_steps),
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let touched_targets = targets
            .iter()
            .filter_map(|&id| scene.get(id))
            .filter(|p| {
                Neighbours::find(scene, p)
                    .slots()
                    .iter()
                    .flatten()
                    .any(|a| a.is(self.id))
            })
            .count();
        Ok(EgoPlans {
            id: self.id,
            plans,
            touched_targets,
        })
    }
}

impl PlanInput {
    /// Plan `k`'s points, checked (see [`EgoInput::validate`]).
    fn check(&self, k: usize, now: &VehicleState, max_points: usize) -> Result<Vec<[f64; 3]>> {
        let field = |name: &str| format!("ego.plans[{k}].{name}");
        if self
            .name
            .as_ref()
            .is_some_and(|n| n.chars().count() > MAX_PLAN_NAME)
        {
            return Err(Error::field(
                field("name"),
                format!("must be at most {MAX_PLAN_NAME} characters"),
            ));
        }
        let n = self.x.len();
        if n == 0 || n > max_points {
            return Err(Error::field(
                field("x"),
                format!("must hold between 1 and {max_points} points (0.1 s apart), got {n}"),
            ));
        }
        for (name, len) in [("y", self.y.len()), ("speed", self.speed.len())] {
            if len != n {
                return Err(Error::field(
                    field(name),
                    format!("must hold one value per point of x ({n}), got {len}"),
                ));
            }
        }
        let mut last = (now.x, now.y);
        let mut points = Vec::with_capacity(n);
        for i in 0..n {
            let p = [self.x[i], self.y[i], self.speed[i]];
            for (name, v) in ["x", "y", "speed"].iter().zip(p) {
                if !v.is_finite() {
                    return Err(Error::field(
                        field(&format!("{name}[{i}]")),
                        "must be a finite number",
                    ));
                }
            }
            if !(0.0..=MAX_IMPLIED_SPEED).contains(&p[2]) {
                return Err(Error::field(
                    field(&format!("speed[{i}]")),
                    format!("must be between 0 and {MAX_IMPLIED_SPEED} m/s"),
                ));
            }
            if let Some(j) = jump(last, (p[0], p[1]), DT) {
                let from = if i == 0 {
                    "the ego's position".to_string()
                } else {
                    format!("point {}", i - 1)
                };
                return Err(Error::field(
                    field(&format!("{}[{i}]", j.axis)),
                    format!(
                        "the ego would move {:.1} m in 0.1 s from {from} (over {MAX_IMPLIED_SPEED} m/s): a jump, not a plan",
                        j.dist
                    ),
                ));
            }
            last = (p[0], p[1]);
            points.push(p);
        }
        Ok(points)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_short_plan_is_held_at_its_last_speed_and_lane_position() {
        let now = VehicleState {
            x: 1.8,
            y: 100.0,
            v: 20.0,
            vx: 0.0,
        };
        let path = EgoPath::new(1, now, &[[1.9, 102.0, 20.0], [2.0, 103.9, 18.0]], 5);
        assert_eq!(path.at(0), now);
        assert!((path.at(1).vx - 1.0).abs() < 1e-9);
        assert_eq!(path.at(2).v, 18.0);
        // Held: x and speed stay, y advances 1.8 m per step, no lateral velocity.
        for k in 3..=5 {
            let s = path.at(k);
            assert_eq!((s.x, s.v, s.vx), (2.0, 18.0, 0.0));
            assert!((s.y - (103.9 + 1.8 * (k - 2) as f64)).abs() < 1e-9);
        }
        assert_eq!(path.at(9), path.at(5));
        assert_eq!(path.points().len(), 5);
        // A plan longer than the horizon is cut to it.
        let long: Vec<[f64; 3]> = (1..=10)
            .map(|k| [1.8, 100.0 + 2.0 * k as f64, 20.0])
            .collect();
        assert_eq!(EgoPath::new(1, now, &long, 4).points().len(), 4);
    }
}
