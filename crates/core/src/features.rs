//! Feature extraction: the one definition used by dataset preparation and by the server.
//!
//! Two kinds of input vectors come out of here:
//! - the SIMP feature vector of P and its neighbours ([`simp_features`], names in
//!   [`SIMP_FEATURES`]);
//! - the CVAE condition (s_t, o_t, T_j) of a motion model ([`cvae_condition`]).
//!
//! Any change to either layout must bump [`SCHEMA_VERSION`]; the model manifest carries the
//! version and the names it was trained with, and the service refuses a mismatch.

use crate::areas::{Agent, LaneGeometry, MotionModel, NEIGHBOUR_RANGE_M, Neighbours};
use crate::scene::{Road, Vehicle};
use serde::{Deserialize, Serialize};

/// Version of both layouts below. 2: the CVAE conditions carry lateral state, keep no longer
/// takes a remaining time (docs/motion-models.md).
pub const SCHEMA_VERSION: u32 = 2;

/// Per-neighbour fields, in order, for each of car1..car7.
const SLOT_FIELDS: [&str; 4] = ["present", "dy", "dx", "dv"];

/// Ego fields, in order.
///
/// No lane width: every simulated lane has one width, so a network trained on it cannot learn
/// what the width does and saturates on other roads (it was a 40-sigma input on the real US-101
/// windows); the distances to both marks carry the lane's geometry.
const EGO_FIELDS: [&str; 10] = [
    "ego_speed",
    "ego_acceleration",
    "ego_lateral_velocity",
    "ego_lane_offset",
    "left_lane_exists",
    "right_lane_exists",
    "ego_to_left_mark",
    "ego_to_right_mark",
    "ego_time_to_left_mark",
    "ego_time_to_right_mark",
];

/// Index of `ego_speed` (the predicted vehicle's speed) in the SIMP features.
pub const EGO_SPEED: usize = 0;

/// Longest time to a lane mark a feature reports (s): the vehicle is not heading for it.
pub const MAX_TIME_TO_MARK_S: f64 = 10.0;

/// Time until a vehicle `distance` m from a mark reaches it at lateral speed `towards` (m/s,
/// positive towards the mark), capped at [`MAX_TIME_TO_MARK_S`]: the kinematic cue of an
/// imminent crossing, which a network does not compute well from distance and speed alone.
pub fn time_to_mark(distance: f64, towards: f64) -> f64 {
    if towards <= 0.0 {
        return MAX_TIME_TO_MARK_S;
    }
    (distance.max(0.0) / towards).min(MAX_TIME_TO_MARK_S)
}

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
    out[4] = n.left_lane as u8 as f32;
    out[5] = n.right_lane as u8 as f32;
    let left = p.x - road.markings()[(p.lane - 1) as usize];
    let right = road.marking_right_of(p.lane) - p.x;
    out[6] = left as f32;
    out[7] = right as f32;
    out[8] = time_to_mark(left, -p.lateral_velocity) as f32;
    out[9] = time_to_mark(right, p.lateral_velocity) as f32;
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

/// One vehicle's kinematic state in a roll-out.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct VehicleState {
    /// Lateral centre (m).
    pub x: f64,
    /// Front position (m).
    pub y: f64,
    /// Longitudinal speed (m/s).
    pub v: f64,
    /// Lateral velocity (m/s, positive to the right).
    pub vx: f64,
}

impl VehicleState {
    /// The state of an agent (virtual ones move straight on: no lateral velocity).
    pub fn of(a: &Agent) -> VehicleState {
        VehicleState {
            x: a.x,
            y: a.y,
            v: a.speed,
            vx: a.lateral_velocity,
        }
    }
}

/// Joint state of the predicted vehicle and its reference, in absolute road coordinates; the
/// relative s_t of the paper is derived from it by [`JointState::relative`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct JointState {
    /// The predicted vehicle (or, after an insertion, whichever vehicle follows).
    pub pred: VehicleState,
    /// Its reference vehicle (or leader).
    pub reference: VehicleState,
}

impl JointState {
    /// The state of P and a reference agent.
    pub fn new(p: &Agent, r: &Agent) -> JointState {
        JointState {
            pred: VehicleState::of(p),
            reference: VehicleState::of(r),
        }
    }

    /// The paper's s_t = {v_pred, v_ref, x_ref - x_pred, y_ref - y_pred}.
    pub fn relative(&self) -> [f64; 4] {
        [
            self.pred.v,
            self.reference.v,
            self.reference.x - self.pred.x,
            self.reference.y - self.pred.y,
        ]
    }
}

/// What a decoder's condition carries, and so how its action is read (docs/motion-models.md).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Default, Serialize, Deserialize,
)]
#[serde(rename_all = "snake_case")]
pub enum StateLayout {
    /// The paper's s_t in the road frame; the action is a lateral displacement per step. Kept
    /// as the ablation row "paper state".
    Paper,
    /// s_t plus both lateral velocities, P's distance to the lane mark it crosses and to the
    /// destination lane's centre, and the reference's offset from that centre, all mirrored
    /// into the direction of the move; the action is a change of lateral velocity.
    #[default]
    Lateral,
}

impl StateLayout {
    /// Name used in files and the manifest.
    pub fn name(self) -> &'static str {
        match self {
            StateLayout::Paper => "paper",
            StateLayout::Lateral => "lateral",
        }
    }

    /// How this layout's actions move a vehicle laterally.
    pub fn action_kind(self) -> ActionKind {
        match self {
            StateLayout::Paper => ActionKind::Displacement,
            StateLayout::Lateral => ActionKind::LateralVelocityChange,
        }
    }

    /// Whether lateral quantities are mirrored into the direction of the move.
    pub fn mirrored(self) -> bool {
        self == StateLayout::Lateral
    }
}

/// How the lateral parts of an action (`a[0]` for P, `a[2]` for the reference) are read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ActionKind {
    /// Lateral displacement over the step (m); the lateral velocity becomes dx / dt.
    Displacement,
    /// Change of lateral velocity over the step (m/s); the position advances with the mean of
    /// the old and the new lateral velocity.
    LateralVelocityChange,
}

/// Length of the paper's s_t.
pub const N_STATE: usize = 4;
/// Lateral entries the [`StateLayout::Lateral`] layout adds to s_t for every model.
const N_LATERAL: usize = 4;
/// Values per observed vehicle in o_t: present, dy to P, dv to P.
pub const N_OBS_PER_VEHICLE: usize = 3;
/// Action length: lateral move of P, dv_pred, lateral move of the reference, dv_ref per step.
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

/// Whether a model crosses a lane mark (and so sees its distance to it).
fn crosses(model: MotionModel) -> bool {
    model != MotionModel::Keep
}

/// Length of a model's condition vector (s_t, o_t, T_j) in a layout.
pub fn condition_len(model: MotionModel, layout: StateLayout) -> usize {
    condition_names(model, layout).len()
}

/// Names of a model's condition vector, in order (written into the manifest).
pub fn condition_names(model: MotionModel, layout: StateLayout) -> Vec<String> {
    let mut v: Vec<&str> = vec!["v_pred", "v_ref", "dx_ref_pred", "dy_ref_pred"];
    if layout == StateLayout::Lateral {
        v.extend([
            "vx_pred",
            "vx_ref",
            "pred_to_lane_centre",
            "ref_from_lane_centre",
        ]);
        if crosses(model) {
            v.push("pred_to_mark");
        }
    }
    let mut v: Vec<String> = v.into_iter().map(str::to_string).collect();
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

/// Writes a model's condition (s_t, o_t, T_j) in `layout` into `out` (length
/// [`condition_len`]). Absent observed vehicles get `present = 0`, `dy = +range`, `dv = 0`.
pub fn cvae_condition(
    model: MotionModel,
    layout: StateLayout,
    s: &JointState,
    geometry: &LaneGeometry,
    observed: &[Option<Observed>; 2],
    t_remaining: f64,
    out: &mut [f32],
) {
    let m = if layout.mirrored() {
        geometry.side
    } else {
        1.0
    };
    let rel = s.relative();
    out[0] = rel[0] as f32;
    out[1] = rel[1] as f32;
    out[2] = (m * rel[2]) as f32;
    out[3] = rel[3] as f32;
    let mut i = N_STATE;
    if layout == StateLayout::Lateral {
        out[4] = (m * s.pred.vx) as f32;
        out[5] = (m * s.reference.vx) as f32;
        out[6] = (m * (geometry.centre - s.pred.x)) as f32;
        out[7] = (m * (s.reference.x - geometry.centre)) as f32;
        i += N_LATERAL;
        if crosses(model) {
            // A lane-change area always has its mark; the centre stands in if a caller has none.
            let mark = geometry.mark.unwrap_or(geometry.centre);
            out[i] = (m * (mark - s.pred.x)) as f32;
            i += 1;
        }
    }
    for o in observed.iter().take(observed_vehicles(model)) {
        match o {
            Some(o) => {
                out[i] = 1.0;
                out[i + 1] = (o.y - s.pred.y).clamp(-NEIGHBOUR_RANGE_M, NEIGHBOUR_RANGE_M) as f32;
                out[i + 2] = (o.speed - s.pred.v) as f32;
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

/// The action that takes `from` to `to` over one step, as a decoder of `layout` emits it
/// (mirrored into the direction of the move for [`StateLayout::Lateral`]): what training rows
/// are made of, the inverse of [`action_to_road`] followed by `kinematics::step`.
pub fn action_between(
    layout: StateLayout,
    side: f64,
    from: &JointState,
    to: &JointState,
) -> [f32; N_ACTION] {
    let lateral = |a: &VehicleState, b: &VehicleState| match layout.action_kind() {
        ActionKind::Displacement => b.x - a.x,
        ActionKind::LateralVelocityChange => b.vx - a.vx,
    };
    let m = if layout.mirrored() { side } else { 1.0 };
    [
        (m * lateral(&from.pred, &to.pred)) as f32,
        (to.pred.v - from.pred.v) as f32,
        (m * lateral(&from.reference, &to.reference)) as f32,
        (to.reference.v - from.reference.v) as f32,
    ]
}

/// A decoder's action in the road frame (un-mirrored).
pub fn action_to_road(layout: StateLayout, side: f64, a: &[f32; N_ACTION]) -> [f32; N_ACTION] {
    if !layout.mirrored() || side >= 0.0 {
        return *a;
    }
    [-a[0], a[1], -a[2], a[3]]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn time_to_mark_by_hand() {
        assert_eq!(time_to_mark(1.5, 1.0), 1.5);
        assert_eq!(time_to_mark(1.5, 0.1), MAX_TIME_TO_MARK_S);
        assert_eq!(time_to_mark(1.5, -0.5), MAX_TIME_TO_MARK_S);
        assert_eq!(time_to_mark(-0.2, 1.0), 0.0);
    }

    #[test]
    fn names_match_lengths() {
        assert_eq!(SIMP_FEATURES.len(), N_SIMP_FEATURES);
        assert_eq!(SIMP_FEATURES[EGO_SPEED], "ego_speed");
        let len = |m, l| condition_len(m, l);
        use StateLayout::{Lateral, Paper};
        assert_eq!(len(MotionModel::Keep, Paper), 4);
        assert_eq!(len(MotionModel::Pass, Paper), 11);
        assert_eq!(len(MotionModel::PassNoTime, Paper), 10);
        assert_eq!(len(MotionModel::Keep, Lateral), 8);
        assert_eq!(len(MotionModel::Yield, Lateral), 16);
        assert_eq!(len(MotionModel::PassNoTime, Lateral), 15);
    }

    fn state() -> JointState {
        JointState {
            pred: VehicleState {
                x: 5.0,
                y: 100.0,
                v: 20.0,
                vx: -0.5,
            },
            reference: VehicleState {
                x: 1.5,
                y: 90.0,
                v: 22.0,
                vx: 0.1,
            },
        }
    }

    const LEFT: LaneGeometry = LaneGeometry {
        side: -1.0,
        centre: 1.75,
        mark: Some(3.5),
    };

    #[test]
    fn paper_condition_is_relative_to_pred() {
        let mut out = vec![0f32; condition_len(MotionModel::Yield, StateLayout::Paper)];
        let obs = [
            Some(Observed {
                y: 130.0,
                speed: 19.0,
            }),
            None,
        ];
        let s = state();
        cvae_condition(
            MotionModel::Yield,
            StateLayout::Paper,
            &s,
            &LEFT,
            &obs,
            2.5,
            &mut out,
        );
        assert_eq!(
            out,
            vec![
                20.0, 22.0, -3.5, -10.0, 1.0, 30.0, -1.0, 0.0, 100.0, 0.0, 2.5
            ]
        );
    }

    #[test]
    fn lateral_condition_is_mirrored_into_the_move() {
        // A move to the left: every lateral quantity changes sign, so "towards the mark" is
        // positive whichever side the mark is on.
        let mut out = vec![0f32; condition_len(MotionModel::Yield, StateLayout::Lateral)];
        cvae_condition(
            MotionModel::Yield,
            StateLayout::Lateral,
            &state(),
            &LEFT,
            &[None, None],
            1.0,
            &mut out,
        );
        // dx_ref_pred 3.5, vx_pred 0.5, vx_ref -0.1, to the centre 3.25, ref offset 0.25,
        // to the mark 1.5.
        assert_eq!(
            &out[..9],
            &[20.0, 22.0, 3.5, -10.0, 0.5, -0.1, 3.25, 0.25, 1.5]
        );
        assert_eq!(out[15], 1.0);
        // The same scene reflected about x = 3.5 and moving right gives the same condition.
        let mut r = state();
        for v in [&mut r.pred, &mut r.reference] {
            v.x = 7.0 - v.x;
            v.vx = -v.vx;
        }
        let right = LaneGeometry {
            side: 1.0,
            centre: 5.25,
            mark: Some(3.5),
        };
        let mut out2 = vec![0f32; out.len()];
        cvae_condition(
            MotionModel::Yield,
            StateLayout::Lateral,
            &r,
            &right,
            &[None, None],
            1.0,
            &mut out2,
        );
        assert_eq!(out, out2);
    }

    #[test]
    fn actions_round_trip_through_the_road_frame() {
        let from = state();
        let mut to = from;
        to.pred.x -= 0.06;
        to.pred.vx = -0.7;
        to.pred.v = 20.3;
        to.reference.vx = 0.0;
        to.reference.v = 21.9;
        let a = action_between(StateLayout::Lateral, -1.0, &from, &to);
        let expect = [0.2f32, 0.3, 0.1, -0.1];
        for k in 0..4 {
            assert!((a[k] - expect[k]).abs() < 1e-5, "{a:?}");
        }
        let road = action_to_road(StateLayout::Lateral, -1.0, &a);
        assert!((road[0] + 0.2).abs() < 1e-5 && (road[2] + 0.1).abs() < 1e-5);
        let p = action_between(StateLayout::Paper, -1.0, &from, &to);
        assert!((p[0] + 0.06).abs() < 1e-5);
        assert_eq!(action_to_road(StateLayout::Paper, -1.0, &p), p);
    }
}
