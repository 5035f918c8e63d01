//! Lane-change and lane-keep events (paper Section III-A) and their training rows.
//!
//! A lane change is the frame where the smoothed centre crosses a lane mark into an adjacent
//! lane, the old lane held for at least [`HOLD_FRAMES`] before and the new one after. Up to
//! [`LANE_CHANGE_WINDOW`] frames before the crossing each give one SIMP row (features of that frame, the
//! area the vehicle ends in, y_s and y_t) and one CVAE transition of that area's motion model.
//! A lane-keep event is one window of [`WINDOW`] frames per vehicle with no lane change; its
//! "crossing" is the window's end. Areas, reference vehicles and features come from `areas` and
//! `features`: the code the server runs.
//!
//! Every track carries two estimates per frame ([`ekf::Estimates`]): the forward filter's
//! (causal, what a planner's tracker knows) and the smoother's. Events, labels and truths come
//! from the smoothed track; a prediction's inputs come from the one [`Inputs`] names.

use crate::ekf::{self, Estimators, Smoothed};
use crate::ngsim::Track;
use scenecast_core::areas::{self, Agent, Area, InsertionArea, MotionModel, N_AREAS, Neighbours};
use scenecast_core::features::{
    self, JointState, N_SIMP_FEATURES, Observed, StateLayout, VehicleState,
};
use scenecast_core::scene::{Road, Scene, Vehicle};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Frames of a lane-keep window (4 s at 10 Hz).
pub const WINDOW: usize = 40;
/// Frames before a crossing used as prediction starts (6 s at 10 Hz): longer than the longest
/// evaluated horizon, so that SIMP learns crossings more than 4 s away instead of pulling every
/// early-looking frame below 4 s (docs/motion-models.md).
pub const LANE_CHANGE_WINDOW: usize = 60;
/// Frames a lane must be held on both sides of a crossing (1 s).
pub const HOLD_FRAMES: usize = 10;
/// Frame period (s): the models' step.
pub use scenecast_core::sampler::DT;

/// A smoothed track with lanes.
#[derive(Debug, Clone)]
pub struct SmoothedTrack {
    /// Vehicle id.
    pub vehicle: u64,
    /// Frame numbers.
    pub frames: Vec<i64>,
    /// Smoothed states per frame.
    pub states: Vec<Smoothed>,
    /// Lane per frame, from the smoothed lateral position.
    pub lanes: Vec<u32>,
    /// Forward-filter (causal) states per frame.
    pub filtered: Vec<Smoothed>,
    /// Lane per frame, from the filtered lateral position.
    pub filtered_lanes: Vec<u32>,
    /// Length (m).
    pub length: f64,
    /// Width (m).
    pub width: f64,
    /// NGSIM class.
    pub class: u8,
}

impl SmoothedTrack {
    /// Row of a frame, if the vehicle is present.
    pub fn row(&self, frame: i64) -> Option<usize> {
        self.frames.binary_search(&frame).ok()
    }
}

/// One file's traffic: smoothed tracks and a frame index.
#[derive(Debug, Clone)]
pub struct Traffic {
    /// The road.
    pub road: Road,
    /// Tracks, by vehicle id.
    pub tracks: Vec<SmoothedTrack>,
    by_frame: BTreeMap<i64, Vec<(usize, usize)>>,
    by_id: BTreeMap<u64, usize>,
}

/// Lane of a lateral position, clamped to the outer lanes when off the road.
pub fn lane_clamped(road: &Road, x: f64) -> u32 {
    road.lane_of(x)
        .unwrap_or(if x < road.edges().0 { 1 } else { road.lanes() })
}

impl Traffic {
    /// Filters and smooths every track with the EKF and indexes frames.
    pub fn new(road: Road, tracks: &[Track], params: &Estimators) -> Traffic {
        let smoothed: Vec<SmoothedTrack> = tracks
            .iter()
            .filter(|t| !t.rows.is_empty())
            .map(|t| {
                let times: Vec<f64> = t.rows.iter().map(|r| r.frame as f64 * DT).collect();
                let xs: Vec<f64> = t.rows.iter().map(|r| r.x).collect();
                let ys: Vec<f64> = t.rows.iter().map(|r| r.y).collect();
                let est = ekf::filter_and_smooth(&times, &xs, &ys, t.rows[0].speed, params);
                let lanes_of =
                    |v: &[Smoothed]| v.iter().map(|s| lane_clamped(&road, s.x)).collect();
                SmoothedTrack {
                    vehicle: t.vehicle,
                    frames: t.rows.iter().map(|r| r.frame).collect(),
                    lanes: lanes_of(&est.smoothed),
                    filtered_lanes: lanes_of(&est.filtered),
                    states: est.smoothed,
                    filtered: est.filtered,
                    length: t.rows[0].length,
                    width: t.rows[0].width,
                    class: t.rows[0].class,
                }
            })
            .collect();
        let mut by_frame: BTreeMap<i64, Vec<(usize, usize)>> = BTreeMap::new();
        let mut by_id = BTreeMap::new();
        for (ti, t) in smoothed.iter().enumerate() {
            by_id.insert(t.vehicle, ti);
            for (ri, f) in t.frames.iter().enumerate() {
                by_frame.entry(*f).or_default().push((ti, ri));
            }
        }
        Traffic {
            road,
            tracks: smoothed,
            by_frame,
            by_id,
        }
    }

    /// The scene at a frame from the smoothed tracks.
    pub fn scene(&self, frame: i64) -> Option<Scene> {
        self.scene_from(frame, Inputs::Smoothed)
    }

    /// The scene at a frame as a planner's tracker knows it: forward-filter estimates.
    pub fn causal_scene(&self, frame: i64) -> Option<Scene> {
        self.scene_from(frame, Inputs::Causal)
    }

    /// The scene at a frame from the estimate `inputs` names.
    pub fn scene_from(&self, frame: i64, inputs: Inputs) -> Option<Scene> {
        let rows = self.by_frame.get(&frame)?;
        let vehicles = rows
            .iter()
            .map(|&(ti, ri)| {
                let t = &self.tracks[ti];
                let (s, lane) = match inputs {
                    Inputs::Smoothed => (&t.states[ri], t.lanes[ri]),
                    Inputs::Causal => (&t.filtered[ri], t.filtered_lanes[ri]),
                };
                Vehicle {
                    id: t.vehicle,
                    x: s.x,
                    y: s.y,
                    speed: s.speed,
                    lateral_velocity: s.lateral_velocity,
                    acceleration: s.acceleration,
                    length: t.length,
                    width: t.width,
                    lane,
                    tracked: false,
                }
            })
            .collect();
        Scene::new(self.road.clone(), vehicles).ok()
    }

    /// A vehicle's state at a frame.
    pub fn state(&self, vehicle: u64, frame: i64) -> Option<&Smoothed> {
        let t = &self.tracks[*self.by_id.get(&vehicle)?];
        t.row(frame).map(|r| &t.states[r])
    }
}

/// Which estimate a prediction's inputs come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Inputs {
    /// The forward filter's: only the past, as a planner's tracker (what the evaluation uses).
    #[default]
    Causal,
    /// The smoother's, which has seen the frames after.
    Smoothed,
}

/// Kind of event (in `summary.json`: `lane_change_left`, `lane_change_right`, `keep`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EventKind {
    /// A lane change to the left.
    LaneChangeLeft,
    /// A lane change to the right.
    LaneChangeRight,
    /// A lane-keep window.
    Keep,
}

impl EventKind {
    /// The name `summary.json` and the reports use.
    pub fn name(self) -> &'static str {
        match self {
            EventKind::LaneChangeLeft => "lane_change_left",
            EventKind::LaneChangeRight => "lane_change_right",
            EventKind::Keep => "keep",
        }
    }
}

/// An event: a vehicle and the frame it ends at (the crossing, or the keep window's end).
#[derive(Debug, Clone, PartialEq)]
pub struct Event {
    /// Kind.
    pub kind: EventKind,
    /// Vehicle id.
    pub vehicle: u64,
    /// Crossing frame (first frame in the new lane) or keep window end.
    pub end: i64,
    /// First frame used as a prediction start.
    pub start: i64,
}

/// Lane changes of one track by the crossing rule.
pub fn lane_changes(t: &SmoothedTrack) -> Vec<Event> {
    let mut out = Vec::new();
    // Runs of one lane over contiguous frames.
    let mut runs: Vec<(usize, usize)> = Vec::new();
    let mut start = 0;
    for k in 1..=t.lanes.len() {
        if k == t.lanes.len() || t.lanes[k] != t.lanes[k - 1] || t.frames[k] != t.frames[k - 1] + 1
        {
            runs.push((start, k));
            start = k;
        }
    }
    for w in runs.windows(2) {
        let ((a0, a1), (b0, b1)) = (w[0], w[1]);
        let (old, new) = (t.lanes[a0], t.lanes[b0]);
        let contiguous = t.frames[b0] == t.frames[a1 - 1] + 1;
        if contiguous && old.abs_diff(new) == 1 && a1 - a0 >= HOLD_FRAMES && b1 - b0 >= HOLD_FRAMES
        {
            let first = a1.saturating_sub(LANE_CHANGE_WINDOW).max(a0);
            out.push(Event {
                kind: if new < old {
                    EventKind::LaneChangeLeft
                } else {
                    EventKind::LaneChangeRight
                },
                vehicle: t.vehicle,
                end: t.frames[b0],
                start: t.frames[first],
            });
        }
    }
    out
}

/// The first lane-keep window of a track that touches no lane change (with a 1 s margin).
pub fn keep_window(t: &SmoothedTrack, changes: &[Event]) -> Option<Event> {
    let n = t.frames.len();
    let margin = HOLD_FRAMES as i64;
    (0..n.saturating_sub(WINDOW)).find_map(|s| {
        let e = s + WINDOW;
        let same_lane = t.lanes[s..=e].iter().all(|&l| l == t.lanes[s]);
        let contiguous = t.frames[e] - t.frames[s] == WINDOW as i64;
        let clear = changes
            .iter()
            .all(|c| t.frames[e] + margin < c.start || t.frames[s] > c.end + margin);
        (same_lane && contiguous && clear).then(|| Event {
            kind: EventKind::Keep,
            vehicle: t.vehicle,
            end: t.frames[e],
            start: t.frames[s],
        })
    })
}

/// One SIMP training row.
#[derive(Debug, Clone, PartialEq)]
pub struct SimpRow {
    /// Features of the frame.
    pub features: [f32; N_SIMP_FEATURES],
    /// Which areas exist.
    pub mask: [bool; N_AREAS],
    /// The area the vehicle ends in (0-based).
    pub area: usize,
    /// y_s: P's front relative to the reference's front at the event end (m).
    pub y_s: f32,
    /// y_t: time from this frame to the event end (s).
    pub y_t: f32,
}

/// One CVAE transition.
#[derive(Debug, Clone, PartialEq)]
pub struct CvaeRow {
    /// Motion model.
    pub model: MotionModel,
    /// State layout of the condition and action.
    pub layout: StateLayout,
    /// Condition (s_t, o_t, T_j), as `features::cvae_condition` writes it.
    pub cond: Vec<f32>,
    /// Action to the next frame, as `features::action_between` writes it.
    pub action: [f32; 4],
}

/// Rows of one event.
#[derive(Debug, Clone, Default)]
pub struct EventRows {
    /// SIMP rows, one per usable frame.
    pub simp: Vec<SimpRow>,
    /// CVAE transitions in both layouts; pass rows also yield a pass-without-time row.
    pub cvae: Vec<CvaeRow>,
}

/// Where a (real or virtual) agent really is at `frame` (smoothed), extrapolating a virtual
/// one at constant speed.
pub fn agent_at(traffic: &Traffic, a: &Agent, from: i64, frame: i64) -> Option<VehicleState> {
    match a.id {
        Some(id) => traffic.state(id, frame).map(|s| VehicleState {
            x: s.x,
            y: s.y,
            v: s.speed,
            vx: s.lateral_velocity,
        }),
        None => Some(VehicleState {
            x: a.x,
            y: a.y + a.speed * (frame - from) as f64 * DT,
            v: a.speed,
            vx: 0.0,
        }),
    }
}

/// One prediction start of an event, labelled with the area P ends in: what training rows and
/// the evaluation both start from.
#[derive(Debug, Clone)]
pub struct Labelled {
    /// The scene at the start frame, as the server would receive it.
    pub scene: Scene,
    /// P at the start frame.
    pub pred: Vehicle,
    /// P's neighbours.
    pub neighbours: Neighbours,
    /// P's insertion areas.
    pub areas: [InsertionArea; N_AREAS],
    /// The area P ends in (the ground truth).
    pub area: Area,
    /// That area's reference vehicle (possibly virtual).
    pub reference: Agent,
    /// y_s: P's front relative to the reference's front at the event end (m).
    pub y_s: f64,
    /// y_t: time from the start frame to the event end (s).
    pub y_t: f64,
}

/// Labels frame `f` of an event with the scene of `inputs`; `None` when the frame cannot be
/// used (P or its reference missing, the true area masked, or P's estimated lane not the lane
/// the smoothed track puts it in, so that the event's move would point elsewhere).
pub fn label(traffic: &Traffic, ev: &Event, f: i64, inputs: Inputs) -> Option<Labelled> {
    let end_state = traffic.state(ev.vehicle, ev.end)?;
    let scene = traffic.scene_from(f, inputs)?;
    let p = scene.get(ev.vehicle)?.clone();
    if inputs == Inputs::Causal {
        let t = &traffic.tracks[*traffic.by_id.get(&ev.vehicle)?];
        if t.lanes[t.row(f)?] != p.lane {
            return None;
        }
    }
    let n = Neighbours::find(&scene, &p);
    let ia = areas::insertion_areas(&scene, &p, &n);
    let area = match ev.kind {
        EventKind::Keep => Area::Keep,
        EventKind::LaneChangeLeft | EventKind::LaneChangeRight => {
            let left = ev.kind == EventKind::LaneChangeLeft;
            let (behind, ahead) = if left {
                (Area::LeftBehind, Area::LeftAhead)
            } else {
                (Area::RightBehind, Area::RightAhead)
            };
            // The reference is the area pair's car2/car6 at this frame; P passes it if its front
            // is ahead of the reference's at the crossing.
            match ia[ahead.index()].reference {
                Some(r) if !r.is_virtual() => {
                    let y_ref = agent_at(traffic, &r, f, ev.end)?.y;
                    if end_state.y > y_ref { ahead } else { behind }
                }
                Some(_) => ahead,
                None => return None,
            }
        }
    };
    let ins = &ia[area.index()];
    if !ins.exists {
        return None;
    }
    let reference = ins.reference?;
    let y_ref_end = agent_at(traffic, &reference, f, ev.end)?.y;
    Some(Labelled {
        y_s: end_state.y - y_ref_end,
        y_t: (ev.end - f) as f64 * DT,
        scene,
        pred: p,
        neighbours: n,
        areas: ia,
        area,
        reference,
    })
}

/// Builds the SIMP rows (features from `inputs`) and the CVAE transitions (always from the
/// smoothed track: after its first step a roll-out runs on its own clean states) of an event.
pub fn event_rows(traffic: &Traffic, ev: &Event, inputs: Inputs) -> EventRows {
    let mut out = EventRows::default();
    for f in ev.start..ev.end {
        let smoothed = label(traffic, ev, f, Inputs::Smoothed);
        let simp_label = match inputs {
            Inputs::Smoothed => smoothed.clone(),
            Inputs::Causal => label(traffic, ev, f, Inputs::Causal),
        };
        if let Some(l) = &simp_label {
            out.simp.push(SimpRow {
                features: features::simp_features(&l.scene.road, &l.pred, &l.neighbours),
                mask: std::array::from_fn(|a| l.areas[a].exists),
                area: l.area.index(),
                y_s: l.y_s as f32,
                y_t: l.y_t as f32,
            });
        }
        if let Some(l) = &smoothed {
            out.cvae.extend(transitions(traffic, f, l));
        }
    }
    out
}

/// The CVAE rows of frame `f`: P and the reference from `f` to `f + 1`, in both layouts.
fn transitions(traffic: &Traffic, f: i64, l: &Labelled) -> Vec<CvaeRow> {
    let ins = &l.areas[l.area.index()];
    let (Some(p1), Some(r1)) = (
        agent_at(traffic, &Agent::of(&l.pred), f, f + 1),
        agent_at(traffic, &l.reference, f, f + 1),
    ) else {
        return vec![];
    };
    let s0 = JointState::new(&Agent::of(&l.pred), &l.reference);
    let s1 = JointState {
        pred: p1,
        reference: r1,
    };
    let geometry = ins.geometry();
    let observed = ins.observed.map(|o| {
        o.map(|o| Observed {
            y: o.y,
            speed: o.speed,
        })
    });
    let t_rem = l.y_t;
    let mut out = Vec::new();
    for layout in [StateLayout::Lateral, StateLayout::Paper] {
        let models: &[MotionModel] = match (l.area.model(), layout) {
            (MotionModel::Pass, StateLayout::Lateral) => {
                &[MotionModel::Pass, MotionModel::PassNoTime]
            }
            (m, _) => &[m][..],
        };
        let action = features::action_between(layout, geometry.side, &s0, &s1);
        for &m in models {
            let mut cond = vec![0f32; features::condition_len(m, layout)];
            features::cvae_condition(m, layout, &s0, &geometry, &observed, t_rem, &mut cond);
            out.push(CvaeRow {
                model: m,
                layout,
                cond,
                action,
            });
        }
    }
    out
}

/// All events of a file: every lane change, and one keep window per vehicle.
pub fn events(traffic: &Traffic) -> Vec<Event> {
    let mut out = Vec::new();
    for t in &traffic.tracks {
        let lc = lane_changes(t);
        if let Some(k) = keep_window(t, &lc) {
            out.push(k);
        }
        out.extend(lc);
    }
    out
}
