//! A snapshot of a highway scene: the road (lane markings) and the vehicles on it.
//!
//! Frame (docs/design.md, "Frame and units"): `x` is lateral, metres from the left road edge,
//! growing to the right; `y` is longitudinal, metres along the direction of travel, and is the
//! position of the vehicle's *front* centre, as NGSIM's `Local_Y`. Lanes count from 1 at the left.
//!
//! [`SceneInput`] is what arrives over the wire; [`Scene::validate`] turns it into a [`Scene`]
//! that the rest of the crate trusts: finite numbers, sorted markings, unique ids, every vehicle
//! on the road with a lane.

use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

/// Vehicles may lie this far (m) outside the outer road edges and still count as on the road:
/// real data has rows a little past the edge where the auxiliary lane widens.
pub const ROAD_EDGE_TOLERANCE_M: f64 = 1.0;

/// Default vehicle length (m) when none is given.
pub const DEFAULT_LENGTH_M: f64 = 4.5;
/// Default vehicle width (m) when none is given.
pub const DEFAULT_WIDTH_M: f64 = 1.8;

/// Road geometry as it arrives: lane-marking positions, left road edge first.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoadInput {
    /// Lateral positions (m) of the left edge, every lane marking and the right edge.
    pub lane_markings: Vec<f64>,
}

/// One vehicle as it arrives.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleInput {
    /// Caller's vehicle id, unique within the scene.
    pub id: u64,
    /// Lateral position of the centre (m).
    pub x: f64,
    /// Longitudinal position of the front centre (m).
    pub y: f64,
    /// Longitudinal speed (m/s); required unless `history` is given.
    #[serde(default)]
    pub speed: Option<f64>,
    /// Lateral velocity (m/s, positive to the right).
    #[serde(default)]
    pub lateral_velocity: f64,
    /// Longitudinal acceleration (m/s^2).
    #[serde(default)]
    pub acceleration: f64,
    /// Length (m).
    #[serde(default = "default_length")]
    pub length: f64,
    /// Width (m).
    #[serde(default = "default_width")]
    pub width: f64,
    /// Lane number (1 = leftmost); derived from `x` when absent.
    #[serde(default)]
    pub lane: Option<u32>,
    /// Positions before the snapshot. When given, the state (position, speed, lateral velocity,
    /// acceleration) is the causal tracker's estimate at the snapshot, as in the data path
    /// ([`crate::ekf::current_state`]), and those fields, if given too, are not used.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub history: Option<HistoryInput>,
}

/// A vehicle's recent track: the positions measured before the snapshot, whose own position
/// (`x`, `y`) is the last measurement, at t = 0.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HistoryInput {
    /// Times (s) relative to the snapshot: negative, strictly increasing, from at most
    /// [`MAX_HISTORY_S`] before it (0.1 s apart in the data the models learnt from; gaps allowed).
    pub t: Vec<f64>,
    /// Lateral positions (m), one per time.
    pub x: Vec<f64>,
    /// Longitudinal front positions (m), one per time.
    pub y: Vec<f64>,
}

/// Most points a history may hold.
pub const MAX_HISTORY_POINTS: usize = 100;
/// Longest history (s).
pub const MAX_HISTORY_S: f64 = 10.0;
/// Fastest a vehicle may move between two points of a history or a plan (m/s): more is a jump,
/// not a vehicle.
pub const MAX_IMPLIED_SPEED: f64 = 90.0;

/// A move between two points of a track that no vehicle makes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Jump {
    /// How far (m).
    pub dist: f64,
    /// The field that moved most: `x` (across the road) or `y` (along it).
    pub axis: &'static str,
}

/// The jump from `from` to `to` (x, y), if they are farther apart than [`MAX_IMPLIED_SPEED`]
/// allows in `dt` seconds.
pub fn jump(from: (f64, f64), to: (f64, f64), dt: f64) -> Option<Jump> {
    let (dx, dy) = (to.0 - from.0, to.1 - from.1);
    let dist = dx.hypot(dy);
    (dist > MAX_IMPLIED_SPEED * dt).then_some(Jump {
        dist,
        axis: if dx.abs() > dy.abs() { "x" } else { "y" },
    })
}

fn default_length() -> f64 {
    DEFAULT_LENGTH_M
}
fn default_width() -> f64 {
    DEFAULT_WIDTH_M
}

/// A scene as it arrives.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneInput {
    /// The road.
    pub road: RoadInput,
    /// Every observed vehicle, the autonomous car included if it should be seen by others.
    pub vehicles: Vec<VehicleInput>,
}

/// Validated road: at least one lane, strictly increasing finite markings.
#[derive(Debug, Clone, PartialEq)]
pub struct Road {
    markings: Vec<f64>,
}

impl Road {
    /// Builds a road from markings, checking them.
    pub fn new(markings: Vec<f64>) -> Result<Road> {
        let field = "scene.road.lane_markings";
        if markings.len() < 2 {
            return Err(Error::field(
                field,
                "needs at least 2 entries (left and right road edge)",
            ));
        }
        for (i, m) in markings.iter().enumerate() {
            if !m.is_finite() {
                return Err(Error::field(
                    format!("{field}[{i}]"),
                    "must be a finite number",
                ));
            }
        }
        for i in 1..markings.len() {
            let w = markings[i] - markings[i - 1];
            if w < 1.0 {
                return Err(Error::field(
                    format!("{field}[{i}]"),
                    format!(
                        "markings must increase left to right by at least 1 m (lane width {w:.3} m)"
                    ),
                ));
            }
        }
        Ok(Road { markings })
    }

    /// Number of lanes.
    pub fn lanes(&self) -> u32 {
        (self.markings.len() - 1) as u32
    }

    /// Marking positions, left edge first.
    pub fn markings(&self) -> &[f64] {
        &self.markings
    }

    /// The road's outer edges (the first and last markings), left then right.
    pub fn edges(&self) -> (f64, f64) {
        (self.markings[0], self.markings[self.markings.len() - 1])
    }

    /// Whether `lane` (1-based) exists.
    pub fn has_lane(&self, lane: u32) -> bool {
        lane >= 1 && lane <= self.lanes()
    }

    /// Lateral centre of a lane (1-based). Panics never: out-of-range lanes clamp to the edge lanes.
    pub fn lane_centre(&self, lane: u32) -> f64 {
        let k = lane.clamp(1, self.lanes()) as usize;
        0.5 * (self.markings[k - 1] + self.markings[k])
    }

    /// Width of a lane (1-based), clamped like [`Road::lane_centre`].
    pub fn lane_width(&self, lane: u32) -> f64 {
        let k = lane.clamp(1, self.lanes()) as usize;
        self.markings[k] - self.markings[k - 1]
    }

    /// Lane containing lateral position `x`, or `None` when `x` is off the road by more than
    /// [`ROAD_EDGE_TOLERANCE_M`]. Points on a marking belong to the lane on its right.
    pub fn lane_of(&self, x: f64) -> Option<u32> {
        let (left, right) = self.edges();
        if x < left - ROAD_EDGE_TOLERANCE_M || x > right + ROAD_EDGE_TOLERANCE_M {
            return None;
        }
        let n = self.markings.len();
        let k = self.markings[1..n - 1]
            .iter()
            .take_while(|&&m| x >= m)
            .count();
        Some(k as u32 + 1)
    }

    /// Lateral position of the marking between `lane` and `lane + 1`.
    pub fn marking_right_of(&self, lane: u32) -> f64 {
        self.markings[lane.clamp(1, self.lanes()) as usize]
    }
}

/// A validated vehicle.
#[derive(Debug, Clone, PartialEq)]
pub struct Vehicle {
    /// Caller's id.
    pub id: u64,
    /// Lateral centre (m).
    pub x: f64,
    /// Longitudinal front position (m).
    pub y: f64,
    /// Speed (m/s), never negative.
    pub speed: f64,
    /// Lateral velocity (m/s).
    pub lateral_velocity: f64,
    /// Acceleration (m/s^2).
    pub acceleration: f64,
    /// Length (m), positive.
    pub length: f64,
    /// Width (m), positive.
    pub width: f64,
    /// Lane (1-based), always on the road.
    pub lane: u32,
    /// Whether the state is the tracker's estimate from a history.
    pub tracked: bool,
}

/// Default of [`SceneLimits::max_vehicles`].
pub const DEFAULT_MAX_VEHICLES: usize = 256;

/// Limits applied while validating a scene.
#[derive(Debug, Clone, Copy)]
pub struct SceneLimits {
    /// Most vehicles a scene may hold.
    pub max_vehicles: usize,
    /// Most lanes a road may have.
    pub max_lanes: usize,
}

impl Default for SceneLimits {
    fn default() -> Self {
        SceneLimits {
            max_vehicles: DEFAULT_MAX_VEHICLES,
            max_lanes: 12,
        }
    }
}

/// A validated scene.
#[derive(Debug, Clone)]
pub struct Scene {
    /// The road.
    pub road: Road,
    /// The vehicles, in the order given.
    pub vehicles: Vec<Vehicle>,
    index: HashMap<u64, usize>,
}

impl Scene {
    /// Builds a scene from already-trusted parts (dataset preparation), checking ids only.
    pub fn new(road: Road, vehicles: Vec<Vehicle>) -> Result<Scene> {
        let mut index = HashMap::with_capacity(vehicles.len());
        for (i, v) in vehicles.iter().enumerate() {
            if index.insert(v.id, i).is_some() {
                return Err(Error::field(
                    format!("scene.vehicles[{i}].id"),
                    format!("duplicate vehicle id {}", v.id),
                ));
            }
        }
        Ok(Scene {
            road,
            vehicles,
            index,
        })
    }

    /// The scene as a request body carries it.
    pub fn to_input(&self) -> SceneInput {
        SceneInput {
            road: RoadInput {
                lane_markings: self.road.markings().to_vec(),
            },
            vehicles: self
                .vehicles
                .iter()
                .map(|v| VehicleInput {
                    id: v.id,
                    x: v.x,
                    y: v.y,
                    speed: Some(v.speed),
                    lateral_velocity: v.lateral_velocity,
                    acceleration: v.acceleration,
                    length: v.length,
                    width: v.width,
                    lane: Some(v.lane),
                    history: None,
                })
                .collect(),
        }
    }

    /// Validates a scene from the wire; the error names the first offending field.
    pub fn validate(input: SceneInput, limits: &SceneLimits) -> Result<Scene> {
        if input.road.lane_markings.len() > limits.max_lanes + 1 {
            return Err(Error::limit(
                "scene.road.lane_markings",
                format!(
                    "at most {} lanes, got {}",
                    limits.max_lanes,
                    input.road.lane_markings.len() - 1
                ),
            ));
        }
        if input.vehicles.len() > limits.max_vehicles {
            return Err(Error::limit(
                "scene.vehicles",
                format!(
                    "at most {} vehicles, got {}",
                    limits.max_vehicles,
                    input.vehicles.len()
                ),
            ));
        }
        if input.vehicles.is_empty() {
            return Err(Error::field(
                "scene.vehicles",
                "must hold at least one vehicle",
            ));
        }
        let road = Road::new(input.road.lane_markings)?;
        for (i, w) in road.markings().windows(2).enumerate() {
            let width = w[1] - w[0];
            if !LANE_WIDTH_M.contains(&width) {
                return Err(Error::field(
                    format!("scene.road.lane_markings[{}]", i + 1),
                    format!(
                        "lane {} is {width:.3} m wide; lane widths must be between {} and {} m",
                        i + 1,
                        LANE_WIDTH_M.start(),
                        LANE_WIDTH_M.end()
                    ),
                ));
            }
        }
        let mut vehicles = Vec::with_capacity(input.vehicles.len());
        for (i, v) in input.vehicles.into_iter().enumerate() {
            vehicles.push(validate_vehicle(&road, i, v)?);
        }
        check_overlaps(&vehicles)?;
        Scene::new(road, vehicles)
    }

    /// The vehicle with this id.
    pub fn get(&self, id: u64) -> Option<&Vehicle> {
        self.index.get(&id).map(|&i| &self.vehicles[i])
    }

    /// Vehicles in a lane, in input order.
    pub fn in_lane(&self, lane: u32) -> impl Iterator<Item = &Vehicle> {
        self.vehicles.iter().filter(move |v| v.lane == lane)
    }
}

/// Vehicle `i` of a request checked: finite numbers in their ranges, on the road, in a lane
/// its position allows; its state estimated from its history when it has one.
fn validate_vehicle(road: &Road, i: usize, v: VehicleInput) -> Result<Vehicle> {
    let f = |name: &str| format!("scene.vehicles[{i}].{name}");
    check_vehicle_numbers(&v, &f)?;
    let state = match &v.history {
        Some(h) => tracked_state(h, &v, &f)?,
        None => State {
            x: v.x,
            y: v.y,
            speed: v.speed.unwrap_or(0.0),
            lateral_velocity: v.lateral_velocity,
            acceleration: v.acceleration,
        },
    };
    let lane = vehicle_lane(road, v.id, state.x, v.lane, &f)?;
    Ok(Vehicle {
        id: v.id,
        x: state.x,
        y: state.y,
        // A stopped vehicle's tracker reports small negative speeds; they mean standing still.
        speed: state.speed.max(0.0),
        lateral_velocity: state.lateral_velocity,
        acceleration: state.acceleration,
        length: v.length,
        width: v.width,
        lane,
        tracked: v.history.is_some(),
    })
}

/// The tracker's estimate of a vehicle's state at the snapshot from its history and its
/// position (the last measurement).
type State = crate::ekf::Smoothed;

/// The history checked (lengths, times, no jumps) and filtered up to the snapshot; the
/// estimate must lie in the ranges a given state must.
fn tracked_state(h: &HistoryInput, v: &VehicleInput, f: &dyn Fn(&str) -> String) -> Result<State> {
    let n = h.t.len();
    if n == 0 || n > MAX_HISTORY_POINTS {
        return Err(Error::field(
            f("history.t"),
            format!("must hold between 1 and {MAX_HISTORY_POINTS} times, got {n}"),
        ));
    }
    for (name, len) in [("x", h.x.len()), ("y", h.y.len())] {
        if len != n {
            return Err(Error::field(
                f(&format!("history.{name}")),
                format!("must hold one value per time ({n}), got {len}"),
            ));
        }
    }
    let t: Vec<f64> = h.t.iter().copied().chain([0.0]).collect();
    let xs: Vec<f64> = h.x.iter().copied().chain([v.x]).collect();
    let ys: Vec<f64> = h.y.iter().copied().chain([v.y]).collect();
    for k in 0..n {
        let at = |name: &str| f(&format!("history.{name}[{k}]"));
        for (name, val) in [("t", t[k]), ("x", xs[k]), ("y", ys[k])] {
            if !val.is_finite() {
                return Err(Error::field(at(name), "must be a finite number"));
            }
        }
        if k == 0 && t[0] < -MAX_HISTORY_S {
            return Err(Error::field(
                at("t"),
                format!("a history reaches back at most {MAX_HISTORY_S} s"),
            ));
        }
        let dt = t[k + 1] - t[k];
        if dt <= 0.0 {
            return Err(Error::field(
                at("t"),
                "times must increase strictly and stay below 0 (the snapshot's own position is at t = 0)",
            ));
        }
    }
    // The first jump between points k and k + 1 names the point that is off: k + 1 when the
    // track jumps back after it (one stray point), else k (the snapshot's own position ends
    // the track, so what came before it moved).
    let jumped = |k: usize| jump((xs[k], ys[k]), (xs[k + 1], ys[k + 1]), t[k + 1] - t[k]);
    if let Some((k, j)) = (0..n).find_map(|k| jumped(k).map(|j| (k, j))) {
        let point = if k + 1 < n && jumped(k + 1).is_some() {
            k + 1
        } else {
            k
        };
        return Err(Error::field(
            f(&format!("history.{}[{point}]", j.axis)),
            format!(
                "the vehicle would move {:.1} m in {:.2} s between points {k} and {} (over {MAX_IMPLIED_SPEED} m/s): a jump, not a track",
                j.dist,
                t[k + 1] - t[k],
                k + 1
            ),
        ));
    }
    let s = crate::ekf::current_state(&t, &xs, &ys)
        .ok_or_else(|| Error::field(f("history"), "is empty"))?;
    let ok = (0.0..=MAX_IMPLIED_SPEED).contains(&s.speed)
        && s.lateral_velocity.abs() <= 10.0
        && s.acceleration.abs() <= 20.0;
    if !ok {
        return Err(Error::field(
            f("history"),
            format!(
                "the tracked state (speed {:.1} m/s, lateral velocity {:.1} m/s, acceleration {:.1} m/s^2) is outside the ranges a vehicle's state must lie in",
                s.speed, s.lateral_velocity, s.acceleration
            ),
        ));
    }
    Ok(s)
}

/// The vehicle's numbers: finite and within the ranges a tracker can report.
fn check_vehicle_numbers(v: &VehicleInput, f: &dyn Fn(&str) -> String) -> Result<()> {
    let speed = match (v.speed, &v.history) {
        (Some(s), _) => s,
        (None, Some(_)) => 0.0,
        (None, None) => {
            return Err(Error::field(
                f("speed"),
                "is required unless the vehicle has a history",
            ));
        }
    };
    for (name, val) in [
        ("x", v.x),
        ("y", v.y),
        ("speed", speed),
        ("lateral_velocity", v.lateral_velocity),
        ("acceleration", v.acceleration),
        ("length", v.length),
        ("width", v.width),
    ] {
        if !val.is_finite() {
            return Err(Error::field(f(name), "must be a finite number"));
        }
    }
    if v.y.abs() > 1.0e6 {
        return Err(Error::field(f("y"), "must lie within 1e6 m of the origin"));
    }
    if !(-TRACKER_NOISE_SPEED..=90.0).contains(&speed) {
        return Err(Error::field(
            f("speed"),
            format!("must be between -{TRACKER_NOISE_SPEED} (taken as 0) and 90 m/s"),
        ));
    }
    if v.lateral_velocity.abs() > 10.0 {
        return Err(Error::field(
            f("lateral_velocity"),
            "must be within +-10 m/s",
        ));
    }
    if v.acceleration.abs() > 20.0 {
        return Err(Error::field(f("acceleration"), "must be within +-20 m/s^2"));
    }
    if !(0.5..=MAX_LENGTH_M).contains(&v.length) {
        return Err(Error::field(
            f("length"),
            format!("must be between 0.5 and {MAX_LENGTH_M} m"),
        ));
    }
    if !(0.3..=5.0).contains(&v.width) {
        return Err(Error::field(f("width"), "must be between 0.3 and 5 m"));
    }
    Ok(())
}

/// The vehicle's lane: the one given if its position `x` allows it, else the one under `x`.
fn vehicle_lane(
    road: &Road,
    id: u64,
    x: f64,
    lane: Option<u32>,
    f: &dyn Fn(&str) -> String,
) -> Result<u32> {
    let lane_of_x = road.lane_of(x).ok_or_else(|| {
        Error::field(
            f("x"),
            format!(
                "vehicle {} at x = {} m is outside the road [{}, {}] m",
                id,
                x,
                road.edges().0,
                road.edges().1
            ),
        )
    })?;
    match lane {
        Some(l) if !road.has_lane(l) => Err(Error::field(
            f("lane"),
            format!("lane {l} does not exist (road has {} lanes)", road.lanes()),
        )),
        Some(l) => {
            // A vehicle straddling a marking may be given either lane; one whose centre is
            // further than LANE_TOLERANCE_M outside its lane contradicts its position.
            let (left, right) = (road.markings()[l as usize - 1], road.markings()[l as usize]);
            if x < left - LANE_TOLERANCE_M || x > right + LANE_TOLERANCE_M {
                return Err(Error::field(
                    f("lane"),
                    format!(
                        "vehicle {} is given lane {l} ([{left}, {right}] m) but its x = {} m lies in lane {lane_of_x}",
                        id, x
                    ),
                ));
            }
            Ok(l)
        }
        None => Ok(lane_of_x),
    }
}

/// Lane widths a request may describe (m); outside this the geometry is not a highway's.
pub const LANE_WIDTH_M: std::ops::RangeInclusive<f64> = 2.0..=6.0;

/// How far (m) a vehicle's centre may lie outside the lane it is given (a lane change in
/// progress straddles the marking).
pub const LANE_TOLERANCE_M: f64 = 1.0;

/// Negative speeds down to this (m/s) are tracker noise on a stopped vehicle, taken as 0.
pub const TRACKER_NOISE_SPEED: f64 = 0.5;

/// Two vehicles are refused as overlapping when their centres are closer laterally than half
/// the narrower width and their footprints share more than half the shorter length: tracker
/// boxes that touch or overlap slightly pass, two vehicles in one place do not.
fn check_overlaps(vehicles: &[Vehicle]) -> Result<()> {
    let mut order: Vec<usize> = (0..vehicles.len()).collect();
    order.sort_by(|&a, &b| vehicles[a].y.total_cmp(&vehicles[b].y));
    for (k, &i) in order.iter().enumerate() {
        let a = &vehicles[i];
        for &j in &order[k + 1..] {
            let b = &vehicles[j];
            // Sorted by front position: once even the longest vehicle's rear at b would be ahead
            // of a's front, no later one can overlap a.
            if b.y - MAX_LENGTH_M > a.y {
                break;
            }
            let lateral = (a.x - b.x).abs() < 0.5 * a.width.min(b.width);
            let shared = a.y.min(b.y) - (a.y - a.length).max(b.y - b.length);
            if lateral && shared > 0.5 * a.length.min(b.length) {
                let (first, second) = (i.min(j), i.max(j));
                return Err(Error::field(
                    format!("scene.vehicles[{second}]"),
                    format!(
                        "vehicle {} overlaps vehicle {} (scene.vehicles[{first}]): {shared:.2} m of their lengths share one place",
                        vehicles[second].id, vehicles[first].id
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// The longest vehicle a scene may hold (m); bounds the overlap search.
const MAX_LENGTH_M: f64 = 40.0;

#[cfg(test)]
mod tests {
    use super::*;

    fn road() -> Road {
        Road::new(vec![0.0, 3.5, 7.0, 10.5]).unwrap()
    }

    #[test]
    fn lane_of_x_follows_markings() {
        let r = road();
        assert_eq!(r.lane_of(0.1), Some(1));
        assert_eq!(r.lane_of(3.5), Some(2)); // on a marking: the lane to its right
        assert_eq!(r.lane_of(10.4), Some(3));
        assert_eq!(r.lane_of(11.2), Some(3)); // within tolerance past the right edge
        assert_eq!(r.lane_of(-0.9), Some(1));
        assert_eq!(r.lane_of(12.0), None);
        assert_eq!(r.lane_of(-1.5), None);
        assert_eq!(r.lane_centre(2), 5.25);
        assert_eq!(r.lanes(), 3);
    }

    #[test]
    fn bad_markings_are_refused() {
        assert!(Road::new(vec![0.0]).is_err());
        assert!(Road::new(vec![0.0, 3.5, 3.0]).is_err());
        assert!(Road::new(vec![0.0, f64::NAN]).is_err());
    }
}
