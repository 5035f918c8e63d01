//! Feature extraction: the one definition used by dataset preparation and by the server.
//!
//! Two kinds of input vectors come out of here:
//! - the SIMP feature vector of P and its neighbours ([`simp_features`], names in
//!   [`SIMP_FEATURES`]);
//! - the CVAE condition (s_t, o_t, T_j) of a motion model ([`cvae_condition`]).
//!
//! Any change to either layout must bump [`SCHEMA_VERSION`]; the model manifest carries the
//! version and the names it was trained with, and the service refuses a mismatch.

use crate::areas::{Agent, MotionModel, NEIGHBOUR_RANGE_M, Neighbours};
use crate::scene::{Road, Vehicle};

/// Version of both layouts below.
pub const SCHEMA_VERSION: u32 = 1;

/// Per-neighbour fields, in order, for each of car1..car7.
const SLOT_FIELDS: [&str; 4] = ["present", "dy", "dx", "dv"];

/// Ego fields, in order.
const EGO_FIELDS: [&str; 7] = [
    "ego_speed",
    "ego_acceleration",
    "ego_lateral_velocity",
    "ego_lane_offset",
    "ego_lane_width",
    "left_lane_exists",
    "right_lane_exists",
];

/// Length of the SIMP feature vector.
pub const N_SIMP_FEATURES: usize = EGO_FIELDS.len() + 7 * SLOT_FIELDS.len();

/// Names of the SIMP features, in vector order.
pub static SIMP_FEATURES: std::sync::LazyLock<Vec<String>> = std::sync::LazyLock::new(|| {
    let mut v: Vec<String> = EGO_FIELDS.iter().map(|s| s.to_string()).collect();
    for car in 1..=7 {
        for f in SLOT_FIELDS {
            v.push(format!("car{car}_{f}"));
        }
    }
    v
});

/// Default longitudinal offset of an absent neighbour slot: far ahead, far behind, or level.
fn absent_dy(slot: usize) -> f64 {
    match slot {
        0 | 3 | 4 => NEIGHBOUR_RANGE_M, // car1, car4, car5: ahead
        2 | 6 => -NEIGHBOUR_RANGE_M,    // car3, car7: behind
        _ => 0.0,                       // car2, car6: level
    }
}

/// The SIMP input of P: ego state, lane geometry, and car1..car7 relative to P.
/// Absent neighbours get `present = 0`, `dy` at the edge of range, `dx = dv = 0`.
pub fn simp_features(road: &Road, p: &Vehicle, n: &Neighbours) -> [f32; N_SIMP_FEATURES] {
    let mut out = [0f32; N_SIMP_FEATURES];
    out[0] = p.speed as f32;
    out[1] = p.acceleration as f32;
    out[2] = p.lateral_velocity as f32;
    out[3] = (p.x - road.lane_centre(p.lane)) as f32;
    out[4] = road.lane_width(p.lane) as f32;
    out[5] = n.left_lane as u8 as f32;
    out[6] = n.right_lane as u8 as f32;
    for (slot, agent) in n.slots().iter().enumerate() {
        let base = EGO_FIELDS.len() + slot * SLOT_FIELDS.len();
        match agent {
            Some(a) => {
                out[base] = 1.0;
                out[base + 1] = (a.y - p.y).clamp(-NEIGHBOUR_RANGE_M, NEIGHBOUR_RANGE_M) as f32;
                out[base + 2] = (a.x - p.x) as f32;
                out[base + 3] = (a.speed - p.speed) as f32;
            }
            None => out[base + 1] = absent_dy(slot) as f32,
        }
    }
    out
}

/// Joint state s_t of the predicted and the reference vehicle, in absolute coordinates;
/// the relative s_t of the paper is derived from it by [`JointState::relative`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointState {
    /// P's lateral centre (m).
    pub x_pred: f64,
    /// P's front position (m).
    pub y_pred: f64,
    /// P's speed (m/s).
    pub v_pred: f64,
    /// Reference's lateral centre (m).
    pub x_ref: f64,
    /// Reference's front position (m).
    pub y_ref: f64,
    /// Reference's speed (m/s).
    pub v_ref: f64,
}

impl JointState {
    /// The state of P and a reference agent.
    pub fn new(p: &Agent, r: &Agent) -> JointState {
        JointState {
            x_pred: p.x,
            y_pred: p.y,
            v_pred: p.speed,
            x_ref: r.x,
            y_ref: r.y,
            v_ref: r.speed,
        }
    }

    /// The paper's s_t = {v_pred, v_ref, x_ref - x_pred, y_ref - y_pred}.
    pub fn relative(&self) -> [f64; 4] {
        [
            self.v_pred,
            self.v_ref,
            self.x_ref - self.x_pred,
            self.y_ref - self.y_pred,
        ]
    }
}

/// Length of s_t.
pub const N_STATE: usize = 4;
/// Values per observed vehicle in o_t: present, dy to P, dv to P.
pub const N_OBS_PER_VEHICLE: usize = 3;
/// Action length: dx_pred, dv_pred, dx_ref, dv_ref per step.
pub const N_ACTION: usize = 4;
/// Latent dimension of every CVAE.
pub const N_LATENT: usize = 3;

/// How many vehicles a motion model observes in o_t.
pub fn observed_vehicles(model: MotionModel) -> usize {
    match model {
        MotionModel::Keep => 0,
        MotionModel::Yield | MotionModel::Pass | MotionModel::PassNoTime => 2,
    }
}

/// Length of a model's condition vector (s_t, o_t, T_j).
pub fn condition_len(model: MotionModel) -> usize {
    N_STATE + N_OBS_PER_VEHICLE * observed_vehicles(model) + model.uses_time() as usize
}

/// Names of a model's condition vector, in order (written into the manifest).
pub fn condition_names(model: MotionModel) -> Vec<String> {
    let mut v: Vec<String> = ["v_pred", "v_ref", "dx_ref_pred", "dy_ref_pred"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    let who: &[&str] = match model {
        MotionModel::Keep => &[],
        MotionModel::Yield => &["pred_leader", "gap_follower"],
        MotionModel::Pass | MotionModel::PassNoTime => &["pred_leader", "ref_leader"],
    };
    for w in who {
        for f in ["present", "dy", "dv"] {
            v.push(format!("{w}_{f}"));
        }
    }
    if model.uses_time() {
        v.push("t_remaining".into());
    }
    v
}

/// Position and speed of an observed vehicle o at the current step (propagated by the caller).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observed {
    /// Front position (m).
    pub y: f64,
    /// Speed (m/s).
    pub speed: f64,
}

/// Writes a model's condition (s_t, o_t, T_j) into `out` (length [`condition_len`]).
/// Absent observed vehicles get `present = 0`, `dy = +range`, `dv = 0`.
pub fn cvae_condition(
    model: MotionModel,
    s: &JointState,
    observed: &[Option<Observed>; 2],
    t_remaining: f64,
    out: &mut [f32],
) {
    let rel = s.relative();
    for k in 0..N_STATE {
        out[k] = rel[k] as f32;
    }
    let mut i = N_STATE;
    for o in observed.iter().take(observed_vehicles(model)) {
        match o {
            Some(o) => {
                out[i] = 1.0;
                out[i + 1] = (o.y - s.y_pred).clamp(-NEIGHBOUR_RANGE_M, NEIGHBOUR_RANGE_M) as f32;
                out[i + 2] = (o.speed - s.v_pred) as f32;
            }
            None => {
                out[i] = 0.0;
                out[i + 1] = NEIGHBOUR_RANGE_M as f32;
                out[i + 2] = 0.0;
            }
        }
        i += N_OBS_PER_VEHICLE;
    }
    if model.uses_time() {
        out[i] = t_remaining as f32;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_match_lengths() {
        assert_eq!(SIMP_FEATURES.len(), N_SIMP_FEATURES);
        for m in MotionModel::ALL {
            assert_eq!(condition_names(m).len(), condition_len(m));
        }
        assert_eq!(condition_len(MotionModel::Keep), 5);
        assert_eq!(condition_len(MotionModel::Pass), 11);
        assert_eq!(condition_len(MotionModel::PassNoTime), 10);
    }

    #[test]
    fn condition_is_relative_to_pred() {
        let s = JointState {
            x_pred: 5.0,
            y_pred: 100.0,
            v_pred: 20.0,
            x_ref: 1.5,
            y_ref: 90.0,
            v_ref: 22.0,
        };
        let mut out = vec![0f32; condition_len(MotionModel::Yield)];
        let obs = [
            Some(Observed {
                y: 130.0,
                speed: 19.0,
            }),
            None,
        ];
        cvae_condition(MotionModel::Yield, &s, &obs, 2.5, &mut out);
        assert_eq!(
            out,
            vec![
                20.0, 22.0, -3.5, -10.0, 1.0, 30.0, -1.0, 0.0, 100.0, 0.0, 2.5
            ]
        );
    }
}
