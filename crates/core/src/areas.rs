//! Dynamic Insertion Areas (paper Section III; docs/design.md, "Insertion areas") and the
//! vehicles that bound them.
//!
//! For the predicted vehicle P in lane L:
//! - car4 is P's leader in lane L;
//! - car2 (left lane) and car6 (right lane) are the adjacent-lane vehicles nearest to P
//!   longitudinally, within [`NEIGHBOUR_RANGE_M`];
//! - car1/car3 are the vehicles ahead of/behind car2, car5/car7 ahead of/behind car6.
//!
//! Missing reference vehicles (the paper leaves it open; docs/design.md): an adjacent lane that
//! exists but has no vehicle within range is one open gap. It is offered as the *pass* area (2 or
//! 4) against a virtual reference vehicle placed [`NEIGHBOUR_RANGE_M`] behind P at P's speed in
//! that lane's centre; the yield area (1 or 3) is masked. A missing leader makes area 5 follow a
//! virtual leader [`NEIGHBOUR_RANGE_M`] ahead at P's speed. Virtual references are flagged in the
//! response and produce the same features in training and serving, because both call this code.

use crate::scene::{Scene, Vehicle};
use serde::Serialize;

/// Neighbours farther than this (m, longitudinally, front to front) are not considered.
pub const NEIGHBOUR_RANGE_M: f64 = 100.0;

/// Number of insertion areas on a highway.
pub const N_AREAS: usize = 5;

/// The lower-module motion model used for an area.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, PartialOrd, Ord)]
#[serde(rename_all = "snake_case")]
pub enum MotionModel {
    /// P enters the gap behind the reference vehicle.
    Yield,
    /// P enters the gap ahead of the reference vehicle.
    Pass,
    /// P stays in its lane behind its leader.
    Keep,
    /// Pass without the time-to-lane-change input (paper's ablation row).
    PassNoTime,
}

impl MotionModel {
    /// Stable name used in files and JSON.
    pub fn name(self) -> &'static str {
        match self {
            MotionModel::Yield => "yield",
            MotionModel::Pass => "pass",
            MotionModel::Keep => "keep",
            MotionModel::PassNoTime => "pass_notime",
        }
    }

    /// All models, the ablation included.
    pub const ALL: [MotionModel; 4] = [
        MotionModel::Yield,
        MotionModel::Pass,
        MotionModel::Keep,
        MotionModel::PassNoTime,
    ];

    /// Whether the decoder takes the remaining time T_j (keep has no lane change to time).
    pub fn uses_time(self) -> bool {
        matches!(self, MotionModel::Yield | MotionModel::Pass)
    }
}

/// One of the five highway insertion areas.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, PartialOrd, Ord)]
pub enum Area {
    /// Left lane, behind car2.
    LeftBehind = 1,
    /// Left lane, ahead of car2.
    LeftAhead = 2,
    /// Right lane, behind car6.
    RightBehind = 3,
    /// Right lane, ahead of car6.
    RightAhead = 4,
    /// Own lane, behind car4.
    Keep = 5,
}

impl Area {
    /// All areas in index order.
    pub const ALL: [Area; N_AREAS] = [
        Area::LeftBehind,
        Area::LeftAhead,
        Area::RightBehind,
        Area::RightAhead,
        Area::Keep,
    ];

    /// 0-based index into SIMP's outputs.
    pub fn index(self) -> usize {
        self as usize - 1
    }

    /// Area with this 0-based index.
    pub fn from_index(i: usize) -> Option<Area> {
        Area::ALL.get(i).copied()
    }

    /// The paper's area number (1..=5).
    pub fn number(self) -> u8 {
        self as u8
    }

    /// Short name for JSON and logs.
    pub fn name(self) -> &'static str {
        match self {
            Area::LeftBehind => "left_behind",
            Area::LeftAhead => "left_ahead",
            Area::RightBehind => "right_behind",
            Area::RightAhead => "right_ahead",
            Area::Keep => "keep",
        }
    }

    /// The motion model of this area.
    pub fn model(self) -> MotionModel {
        match self {
            Area::LeftBehind | Area::RightBehind => MotionModel::Yield,
            Area::LeftAhead | Area::RightAhead => MotionModel::Pass,
            Area::Keep => MotionModel::Keep,
        }
    }

    /// Lateral direction of the move: -1 left, +1 right, 0 none.
    pub fn side(self) -> i32 {
        match self {
            Area::LeftBehind | Area::LeftAhead => -1,
            Area::RightBehind | Area::RightAhead => 1,
            Area::Keep => 0,
        }
    }
}

/// A vehicle state used by the areas and the sampler: real or virtual.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Agent {
    /// The caller's id, `None` for a virtual vehicle.
    pub id: Option<u64>,
    /// Lateral centre (m).
    pub x: f64,
    /// Front position (m).
    pub y: f64,
    /// Speed (m/s).
    pub speed: f64,
    /// Lateral velocity (m/s).
    pub lateral_velocity: f64,
    /// Acceleration (m/s^2).
    pub acceleration: f64,
    /// Length (m).
    pub length: f64,
    /// Width (m).
    pub width: f64,
}

impl Agent {
    /// The agent for a real vehicle.
    pub fn of(v: &Vehicle) -> Agent {
        Agent {
            id: Some(v.id),
            x: v.x,
            y: v.y,
            speed: v.speed,
            lateral_velocity: v.lateral_velocity,
            acceleration: v.acceleration,
            length: v.length,
            width: v.width,
        }
    }

    /// Whether this is a virtual vehicle standing in for an empty gap.
    pub fn is_virtual(&self) -> bool {
        self.id.is_none()
    }

    /// Whether this is the real vehicle `id`.
    pub fn is(&self, id: u64) -> bool {
        self.id == Some(id)
    }
}

/// The surrounding vehicles of P, numbered as in the paper's figure.
#[derive(Debug, Clone, Default)]
pub struct Neighbours {
    /// Ahead of car2 in the left lane.
    pub car1: Option<Agent>,
    /// Left-lane vehicle nearest P.
    pub car2: Option<Agent>,
    /// Behind car2.
    pub car3: Option<Agent>,
    /// P's leader.
    pub car4: Option<Agent>,
    /// Ahead of car6.
    pub car5: Option<Agent>,
    /// Right-lane vehicle nearest P.
    pub car6: Option<Agent>,
    /// Behind car6.
    pub car7: Option<Agent>,
    /// Whether the left lane exists.
    pub left_lane: bool,
    /// Whether the right lane exists.
    pub right_lane: bool,
}

impl Neighbours {
    /// Finds P's neighbours in the scene.
    pub fn find(scene: &Scene, p: &Vehicle) -> Neighbours {
        let road = &scene.road;
        let within = |v: &Vehicle| v.id != p.id && (v.y - p.y).abs() <= NEIGHBOUR_RANGE_M;
        let left_lane = p.lane > 1;
        let right_lane = road.has_lane(p.lane + 1);
        let car4 = scene
            .in_lane(p.lane)
            .filter(|v| within(v) && v.y > p.y)
            .min_by(|a, b| a.y.total_cmp(&b.y).then(a.id.cmp(&b.id)))
            .map(Agent::of);
        let side = |lane: u32, exists: bool| -> (Option<Agent>, Option<Agent>, Option<Agent>) {
            if !exists {
                return (None, None, None);
            }
            let in_lane: Vec<&Vehicle> = scene.in_lane(lane).filter(|v| within(v)).collect();
            let Some(r) = in_lane.iter().min_by(|a, b| {
                (a.y - p.y)
                    .abs()
                    .total_cmp(&(b.y - p.y).abs())
                    .then(a.id.cmp(&b.id))
            }) else {
                return (None, None, None);
            };
            let ahead = in_lane
                .iter()
                .filter(|v| v.y > r.y || (v.y == r.y && v.id > r.id))
                .min_by(|a, b| a.y.total_cmp(&b.y).then(a.id.cmp(&b.id)));
            let behind = in_lane
                .iter()
                .filter(|v| v.y < r.y || (v.y == r.y && v.id < r.id))
                .max_by(|a, b| a.y.total_cmp(&b.y).then(a.id.cmp(&b.id)));
            (
                ahead.map(|v| Agent::of(v)),
                Some(Agent::of(r)),
                behind.map(|v| Agent::of(v)),
            )
        };
        let (car1, car2, car3) = side(p.lane.saturating_sub(1), left_lane);
        let (car5, car6, car7) = side(p.lane + 1, right_lane);
        Neighbours {
            car1,
            car2,
            car3,
            car4,
            car5,
            car6,
            car7,
            left_lane,
            right_lane,
        }
    }

    /// Slots in feature order (car1..car7).
    pub fn slots(&self) -> [Option<Agent>; 7] {
        [
            self.car1, self.car2, self.car3, self.car4, self.car5, self.car6, self.car7,
        ]
    }
}

/// One insertion area of P with everything the sampler needs about it.
#[derive(Debug, Clone)]
pub struct InsertionArea {
    /// Which area.
    pub area: Area,
    /// Whether it exists in this scene; masked areas get weight 0 and no samples.
    pub exists: bool,
    /// Why a masked area does not exist.
    pub reason: Option<&'static str>,
    /// The reference vehicle P interacts with (possibly virtual); `None` when masked.
    pub reference: Option<Agent>,
    /// Vehicles the motion model observes (o_t), in the model's order; see `features`.
    pub observed: [Option<Agent>; 2],
    /// Lateral centre of the destination lane.
    pub target_lane_centre: f64,
    /// The lane mark P crosses (lateral), for lane-change areas.
    pub crossing_mark: Option<f64>,
    /// The road's outer edges (lateral, m), left then right, which the roll-outs stay within.
    pub road_edges: (f64, f64),
}

impl InsertionArea {
    /// Whether vehicle `id` takes part in this (existing) area: as its reference or as a
    /// vehicle its motion model observes.
    pub fn involves(&self, id: u64) -> bool {
        self.exists
            && self
                .reference
                .iter()
                .chain(self.observed.iter().flatten())
                .any(|a| a.is(id))
    }

    /// The lateral geometry the area's motion model is conditioned on: the direction of the
    /// move, the destination lane's centre and the mark crossed.
    pub fn geometry(&self) -> LaneGeometry {
        LaneGeometry {
            side: if self.area.side() < 0 { -1.0 } else { 1.0 },
            centre: self.target_lane_centre,
            mark: self.crossing_mark,
        }
    }
}

/// The lateral geometry a motion model's condition is expressed in: the direction of the move
/// and the lines that matter to it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LaneGeometry {
    /// +1 for a move to the right, -1 to the left; +1 when staying in lane.
    pub side: f64,
    /// Lateral centre of the destination lane (P's own lane when keeping).
    pub centre: f64,
    /// The lane mark P crosses, for lane-change areas.
    pub mark: Option<f64>,
}

/// P's five insertion areas, in area order.
pub fn insertion_areas(scene: &Scene, p: &Vehicle, n: &Neighbours) -> [InsertionArea; N_AREAS] {
    let road = &scene.road;
    let road_edges = road.edges();
    let virtual_at = |x: f64, dy: f64| Agent {
        id: None,
        x,
        y: p.y + dy,
        speed: p.speed,
        lateral_velocity: 0.0,
        acceleration: 0.0,
        length: crate::scene::DEFAULT_LENGTH_M,
        width: crate::scene::DEFAULT_WIDTH_M,
    };
    let lane_change = |area: Area,
                       exists_lane: bool,
                       r: Option<Agent>,
                       ahead: Option<Agent>,
                       behind: Option<Agent>| {
        let lane = (p.lane as i64 + area.side() as i64) as u32;
        let centre = if exists_lane {
            road.lane_centre(lane)
        } else {
            p.x
        };
        let mark = if area.side() < 0 {
            road.markings()[(p.lane - 1) as usize]
        } else {
            road.marking_right_of(p.lane)
        };
        let masked = |reason| InsertionArea {
            area,
            exists: false,
            reason: Some(reason),
            reference: None,
            observed: [None, None],
            target_lane_centre: centre,
            crossing_mark: None,
            road_edges,
        };
        if !exists_lane {
            return masked("no lane on that side");
        }
        let is_yield = area.model() == MotionModel::Yield;
        match (r, is_yield) {
            (None, true) => masked("adjacent lane is empty: offered as the pass area"),
            (None, false) => InsertionArea {
                area,
                exists: true,
                reason: None,
                reference: Some(virtual_at(centre, -NEIGHBOUR_RANGE_M)),
                observed: [n.car4, None],
                target_lane_centre: centre,
                crossing_mark: Some(mark),
                road_edges,
            },
            (Some(r), _) => InsertionArea {
                area,
                exists: true,
                reason: None,
                reference: Some(r),
                // yield: P's leader and the vehicle closing the gap behind; pass: P's leader and
                // the reference's leader.
                observed: [n.car4, if is_yield { behind } else { ahead }],
                target_lane_centre: centre,
                crossing_mark: Some(mark),
                road_edges,
            },
        }
    };
    [
        lane_change(Area::LeftBehind, n.left_lane, n.car2, n.car1, n.car3),
        lane_change(Area::LeftAhead, n.left_lane, n.car2, n.car1, n.car3),
        lane_change(Area::RightBehind, n.right_lane, n.car6, n.car5, n.car7),
        lane_change(Area::RightAhead, n.right_lane, n.car6, n.car5, n.car7),
        InsertionArea {
            area: Area::Keep,
            exists: true,
            reason: None,
            reference: Some(n.car4.unwrap_or_else(|| virtual_at(p.x, NEIGHBOUR_RANGE_M))),
            observed: [None, None],
            target_lane_centre: road.lane_centre(p.lane),
            crossing_mark: None,
            road_edges,
        },
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{Road, Scene};

    fn veh(id: u64, lane: u32, y: f64, speed: f64) -> Vehicle {
        Vehicle {
            id,
            x: 1.75 + 3.5 * (lane - 1) as f64,
            y,
            speed,
            lateral_velocity: 0.0,
            acceleration: 0.0,
            length: 4.5,
            width: 1.8,
            lane,
            tracked: false,
        }
    }

    #[test]
    fn neighbours_and_areas_follow_the_paper_figure() {
        let road = Road::new(vec![0.0, 3.5, 7.0, 10.5]).unwrap();
        let vs = vec![
            veh(10, 2, 100.0, 20.0), // P, middle lane
            veh(1, 1, 140.0, 21.0),
            veh(2, 1, 95.0, 22.0),
            veh(3, 1, 60.0, 23.0),
            veh(4, 2, 130.0, 19.0),
            veh(6, 3, 110.0, 18.0),
            veh(7, 3, 80.0, 18.0),
            veh(99, 3, 400.0, 18.0), // out of range
        ];
        let scene = Scene::new(road, vs).unwrap();
        let p = scene.get(10).unwrap();
        let n = Neighbours::find(&scene, p);
        let id = |a: Option<Agent>| a.and_then(|a| a.id);
        assert_eq!(
            [
                id(n.car1),
                id(n.car2),
                id(n.car3),
                id(n.car4),
                id(n.car5),
                id(n.car6),
                id(n.car7)
            ],
            [Some(1), Some(2), Some(3), Some(4), None, Some(6), Some(7)]
        );
        let areas = insertion_areas(&scene, p, &n);
        assert!(areas.iter().all(|a| a.exists));
        assert_eq!(id(areas[0].observed[1]), Some(3)); // yield into area 1 sees car3 behind the gap
        assert_eq!(id(areas[1].observed[1]), Some(1)); // pass car2 sees car1
        assert_eq!(areas[1].crossing_mark, Some(3.5));
        assert_eq!(areas[3].crossing_mark, Some(7.0));
        assert_eq!(id(areas[4].reference), Some(4));
    }

    #[test]
    fn empty_lane_is_one_pass_area_and_missing_lane_is_masked() {
        let road = Road::new(vec![0.0, 3.5, 7.0]).unwrap();
        let scene = Scene::new(road, vec![veh(10, 1, 50.0, 25.0)]).unwrap();
        let p = scene.get(10).unwrap();
        let n = Neighbours::find(&scene, p);
        let areas = insertion_areas(&scene, p, &n);
        assert!(!areas[0].exists && !areas[1].exists); // no left lane
        assert!(!areas[2].exists); // yield to nobody
        assert!(areas[3].exists);
        let r = areas[3].reference.unwrap();
        assert!(r.is_virtual());
        assert_eq!(r.y, 50.0 - NEIGHBOUR_RANGE_M);
        assert_eq!(r.x, 5.25);
        let k = areas[4].reference.unwrap();
        assert!(k.is_virtual() && k.y == 150.0);
    }
}
