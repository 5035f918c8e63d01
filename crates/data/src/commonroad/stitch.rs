//! Windows of one map stitched into whole tracks. CommonRoad cuts recordings into short
//! scenarios: highD's are consecutive 15 s windows whose vehicles carry their ids from one
//! window into the next; TUM wrote several planning problems over the same US-101 traffic.
//! Two windows of a map are the same traffic when the vehicles they share continue or repeat
//! each other in the same coordinates; their time offset comes from those vehicles, not from the
//! file names (highD's names round the start to the 0.2 s step). Windows whose shared vehicles
//! disagree (TUM's modified "critical" copies) stay apart.

use super::xml::{Obstacle, Scenario, Solution, State};
use std::collections::{BTreeMap, BTreeSet};

/// A vehicle moving slower than this (m/s) gives no time offset: where it is says little about
/// when (highD's congested windows share only vehicles crawling at 1-2 m/s).
const MOVING_MPS: f64 = 0.5;
/// Shared vehicles of one pair of windows may disagree on the offset by this much (s), plus
/// what positions rounded to [`POSITION_RESOLUTION_M`] allow at their speed.
const OFFSET_TOLERANCE_S: f64 = 0.05;
/// How finely the files give positions (m): highD's CommonRoad windows round to 0.01 m.
const POSITION_RESOLUTION_M: f64 = 0.01;
/// A state continues another (or repeats it) when it lies this close to where the other's track
/// puts it (m).
const MATCH_M: f64 = 1.0;
/// A track is extrapolated at most this far past its last state to meet its continuation (s).
const REACH_S: f64 = 1.0;

/// One scenario file with its time step and solution.
#[derive(Debug, Clone)]
pub struct Window {
    /// The scenario.
    pub scenario: Scenario,
    /// Seconds per time step (the declared one, or the one the motion shows).
    pub dt: f64,
    /// The ego's recorded trajectory, if a solution gives it: (planning problem, states).
    pub ego: Option<(i64, Solution)>,
}

/// A state at an absolute time (s from the group's start).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Timed {
    /// Time (s).
    pub t: f64,
    /// The state.
    pub state: State,
}

/// A whole track of one vehicle over the stitched windows.
#[derive(Debug, Clone)]
pub struct Vehicle {
    /// Id (the obstacle id; the ego's is its obstacle id in a neighbouring window, if found).
    pub id: u64,
    /// Its `type`.
    pub kind: String,
    /// Length (m).
    pub length: f64,
    /// Width (m).
    pub width: f64,
    /// Native states, by time.
    pub states: Vec<Timed>,
    /// Whether this is a planning problem's ego (from a solution).
    pub ego: bool,
}

/// Windows that are one traffic, with each window's start (s).
#[derive(Debug, Clone)]
pub struct Group {
    /// Indices into the windows, by start.
    pub windows: Vec<usize>,
    /// Start of each of those windows (s), the first at 0.
    pub starts: Vec<f64>,
}

/// `DEU_LocationALower26-1_2675_T-150` -> (`DEU_LocationALower26-1`, 2675): the map and the
/// configuration; `None` if the id does not have the CommonRoad shape.
pub fn map_and_config(benchmark_id: &str) -> Option<(String, i64)> {
    let parts: Vec<&str> = benchmark_id.split('_').collect();
    match parts.as_slice() {
        [country, map, config, _prediction] => {
            Some((format!("{country}_{map}"), config.parse().ok()?))
        }
        _ => None,
    }
}

/// A track's states in its window's time (s).
fn timed(o: &Obstacle, dt: f64, start: f64) -> Vec<Timed> {
    o.states
        .iter()
        .map(|s| Timed {
            t: start + s.step as f64 * dt,
            state: *s,
        })
        .collect()
}

/// The position on `track` (extrapolated up to [`REACH_S`] past its end) nearest to `p`, as
/// (time, distance).
fn locate(track: &[Timed], p: [f64; 2]) -> Option<(f64, f64)> {
    let last = track.last()?;
    let mut segments: Vec<(Timed, [f64; 2], f64)> = track
        .windows(2)
        .map(|w| (w[0], [w[1].state.x, w[1].state.y], w[1].t))
        .collect();
    if let (Some(v), Some(h)) = (last.state.velocity, last.state.orientation) {
        let reach = [
            last.state.x + v * h.cos() * REACH_S,
            last.state.y + v * h.sin() * REACH_S,
        ];
        segments.push((*last, reach, last.t + REACH_S));
    }
    segments
        .into_iter()
        .map(|(a, b, tb)| {
            let (ax, ay) = (a.state.x, a.state.y);
            let (dx, dy) = (b[0] - ax, b[1] - ay);
            let len2 = dx * dx + dy * dy;
            let u = if len2 > 0.0 {
                (((p[0] - ax) * dx + (p[1] - ay) * dy) / len2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let dist = ((p[0] - ax - u * dx).powi(2) + (p[1] - ay - u * dy).powi(2)).sqrt();
            (a.t + u * (tb - a.t), dist)
        })
        .min_by(|x, y| x.1.total_cmp(&y.1))
}

/// Where `track` is at time `t` (linear between states), if inside its span.
fn position_at(track: &[Timed], t: f64) -> Option<[f64; 2]> {
    let i = track.partition_point(|s| s.t < t - 1e-9);
    let b = track.get(i)?;
    if (b.t - t).abs() < 1e-9 {
        return Some([b.state.x, b.state.y]);
    }
    let a = track.get(i.checked_sub(1)?)?;
    let u = (t - a.t) / (b.t - a.t);
    Some([
        a.state.x + u * (b.state.x - a.state.x),
        a.state.y + u * (b.state.y - a.state.y),
    ])
}

/// The start of window `b` minus the start of `a` (s) if they are the same traffic: every
/// vehicle they share continues or repeats itself at one offset, and agrees wherever both
/// windows see it. `None` if they share no vehicle or disagree.
pub fn offset(a: &Window, b: &Window) -> Option<f64> {
    let ids_a: BTreeMap<u64, &Obstacle> = a.scenario.obstacles.iter().map(|o| (o.id, o)).collect();
    let shared: Vec<(&Obstacle, &Obstacle)> = b
        .scenario
        .obstacles
        .iter()
        .filter_map(|o| Some((*ids_a.get(&o.id)?, o)))
        .collect();
    if shared.is_empty() {
        return None;
    }
    let mut offsets = Vec::new();
    for (oa, ob) in &shared {
        let (ta, tb) = (timed(oa, a.dt, 0.0), timed(ob, b.dt, 0.0));
        // b's first state on a's track, or a's first state on b's track; a vehicle standing
        // there could be met at any time, so only a moving one tells the offset.
        let locate_first = |on: &[Timed], first: &Timed| {
            let v = first.state.velocity.filter(|v| *v > MOVING_MPS)?;
            locate(on, [first.state.x, first.state.y]).map(|(t, d)| (t, d, v))
        };
        let forward = locate_first(&ta, &tb[0]).map(|(t, d, v)| (t - tb[0].t, d, v));
        let backward = locate_first(&tb, &ta[0]).map(|(t, d, v)| (ta[0].t - t, d, v));
        // A vehicle that neither continues nor repeats itself gives no offset; whether the two
        // windows disagree about it is checked below, once the others have set the offset.
        if let Some((o, _, v)) = [forward, backward]
            .into_iter()
            .flatten()
            .filter(|x| x.1 <= MATCH_M)
            .min_by(|x, y| x.1.total_cmp(&y.1))
        {
            offsets.push((o, v));
        }
    }
    // The median weighted by speed: a fast vehicle's position pins the time more finely.
    let delta = if offsets.is_empty() {
        // Only standing vehicles shared: the same traffic only if they repeat step for step.
        0.0
    } else {
        let mut sorted = offsets.clone();
        sorted.sort_by(|a, b| a.0.total_cmp(&b.0));
        let half = 0.5 * sorted.iter().map(|o| o.1).sum::<f64>();
        let mut acc = 0.0;
        sorted
            .iter()
            .find(|o| {
                acc += o.1;
                acc >= half
            })
            .map_or(0.0, |o| o.0)
    };
    if offsets
        .iter()
        .any(|(o, v)| (o - delta).abs() > OFFSET_TOLERANCE_S + 2.0 * POSITION_RESOLUTION_M / v)
    {
        return None;
    }
    // Wherever both windows see a shared vehicle, they must put it in the same place; and
    // without a vehicle that showed the offset, some must be seen by both at once.
    let mut agreeing = 0;
    for (oa, ob) in &shared {
        let ta = timed(oa, a.dt, 0.0);
        for s in timed(ob, b.dt, delta) {
            if let Some(p) = position_at(&ta, s.t) {
                let d = ((p[0] - s.state.x).powi(2) + (p[1] - s.state.y).powi(2)).sqrt();
                if d > MATCH_M {
                    return None;
                }
                agreeing += 1;
            }
        }
    }
    (!offsets.is_empty() || agreeing > 0).then_some(delta)
}

/// Groups the windows into traffics: same map (benchmark id without configuration and
/// prediction), related by [`offset`]. Each group's starts are shifted so its first is 0.
pub fn groups(windows: &[Window]) -> Vec<Group> {
    let mut by_map: BTreeMap<String, Vec<usize>> = BTreeMap::new();
    for (i, w) in windows.iter().enumerate() {
        let key = map_and_config(&w.scenario.benchmark_id)
            .map(|m| m.0)
            .unwrap_or_else(|| format!("{i}:{}", w.scenario.benchmark_id));
        by_map.entry(key).or_default().push(i);
    }
    let mut out = Vec::new();
    for (_, mut members) in by_map {
        members.sort_by_key(|&i| {
            map_and_config(&windows[i].scenario.benchmark_id).map_or(i64::MAX, |m| m.1)
        });
        // Edges between windows that share vehicles; windows in config order, so neighbours
        // in time are usually neighbours here.
        let ids: Vec<BTreeSet<u64>> = members
            .iter()
            .map(|&i| windows[i].scenario.obstacles.iter().map(|o| o.id).collect())
            .collect();
        let mut start: BTreeMap<usize, f64> = BTreeMap::new();
        for root in 0..members.len() {
            if start.contains_key(&root) {
                continue;
            }
            start.insert(root, 0.0);
            let mut component = vec![root];
            let mut queue = vec![root];
            while let Some(a) = queue.pop() {
                for b in 0..members.len() {
                    if start.contains_key(&b) || ids[a].is_disjoint(&ids[b]) {
                        continue;
                    }
                    if let Some(d) = offset(&windows[members[a]], &windows[members[b]]) {
                        start.insert(b, start[&a] + d);
                        component.push(b);
                        queue.push(b);
                    }
                }
            }
            let first = component
                .iter()
                .map(|k| start[k])
                .fold(f64::INFINITY, f64::min);
            component.sort_by(|x, y| start[x].total_cmp(&start[y]).then(x.cmp(y)));
            out.push(Group {
                windows: component.iter().map(|&k| members[k]).collect(),
                starts: component.iter().map(|k| start[k] - first).collect(),
            });
        }
    }
    out
}

/// The group's vehicles over all its windows: each obstacle's states in absolute time (a state
/// two windows both give is kept once), and each solution's ego, under the id of the obstacle
/// it continues or is continued by in another window, when there is one. An ego may also go on
/// as the next window's ego (highD gives both the same planning problem id).
pub fn vehicles(windows: &[Window], group: &Group) -> Vec<Vehicle> {
    let mut by_id: BTreeMap<u64, Vehicle> = BTreeMap::new();
    for (&w, &start) in group.windows.iter().zip(&group.starts) {
        let win = &windows[w];
        for o in &win.scenario.obstacles {
            let v = by_id.entry(o.id).or_insert_with(|| Vehicle {
                id: o.id,
                kind: o.kind.clone(),
                length: o.length,
                width: o.width,
                states: vec![],
                ego: false,
            });
            v.states.extend(timed(o, win.dt, start));
        }
    }
    for v in by_id.values_mut() {
        dedup(&mut v.states, windows, group);
    }
    for (&w, &start) in group.windows.iter().zip(&group.starts) {
        let Some((pp, sol)) = windows[w].ego.as_ref() else {
            continue;
        };
        let states: Vec<Timed> = sol
            .states
            .iter()
            .map(|s| Timed {
                t: start + s.step as f64 * windows[w].dt,
                state: *s,
            })
            .collect();
        let present: BTreeSet<u64> = windows[w].scenario.obstacles.iter().map(|o| o.id).collect();
        let continued: Vec<u64> = by_id
            .values()
            .filter(|v| !present.contains(&v.id))
            .filter(|v| joins(&v.states, &states))
            .map(|v| v.id)
            .collect();
        match continued.as_slice() {
            [id] => {
                if let Some(v) = by_id.get_mut(id) {
                    v.states.extend(states);
                    v.states.sort_by(|a, b| a.t.total_cmp(&b.t));
                }
            }
            _ => {
                // No single obstacle to join: the ego keeps its planning problem's id (or a free
                // one) and the size of the solution's vehicle type.
                let mut id = (*pp).max(0) as u64;
                while by_id.contains_key(&id) {
                    id += 1;
                }
                let (length, width) = vehicle_type_size(sol.vehicle_type);
                by_id.insert(
                    id,
                    Vehicle {
                        id,
                        kind: "car".into(),
                        length,
                        width,
                        states,
                        ego: true,
                    },
                );
            }
        }
    }
    by_id.into_values().collect()
}

/// Two windows' states of one vehicle this close in time (s) are the same state given twice;
/// highD's consecutive windows meet 0.04 s apart (one 25 Hz frame), which is two states.
const REPEAT_S: f64 = 0.01;

/// Drops states that repeat an earlier one of another window.
fn dedup(states: &mut Vec<Timed>, windows: &[Window], group: &Group) {
    let dt = group
        .windows
        .iter()
        .map(|&w| windows[w].dt)
        .fold(f64::INFINITY, f64::min);
    states.sort_by(|a, b| a.t.total_cmp(&b.t));
    states.dedup_by(|later, earlier| later.t - earlier.t < REPEAT_S.min(0.5 * dt));
}

/// Whether `ego` is the missing part of `other`'s track: `other` is never seen while the ego
/// is, and its state just before the ego's first (or just after the ego's last) runs on at its
/// speed into the ego's (within [`REACH_S`] and [`MATCH_M`]). A vehicle can be an obstacle in
/// the windows before and after the one whose ego it is.
fn joins(other: &[Timed], ego: &[Timed]) -> bool {
    let (Some(first), Some(last)) = (ego.first(), ego.last()) else {
        return false;
    };
    if other.iter().any(|s| s.t >= first.t && s.t <= last.t) {
        return false;
    }
    let before = other.iter().rev().find(|s| s.t < first.t);
    let after = other.iter().find(|s| s.t > last.t);
    before.is_some_and(|e| runs_into(e, first)) || after.is_some_and(|l| runs_into(last, l))
}

/// Whether state `e`, moved on at its speed and heading, meets `l` (within [`REACH_S`] and
/// [`MATCH_M`]).
fn runs_into(e: &Timed, l: &Timed) -> bool {
    let gap = l.t - e.t;
    if gap <= 0.0 || gap > REACH_S {
        return false;
    }
    let (v, h) = (
        e.state.velocity.unwrap_or(0.0),
        e.state.orientation.unwrap_or(0.0),
    );
    let p = [e.state.x + v * h.cos() * gap, e.state.y + v * h.sin() * gap];
    ((p[0] - l.state.x).powi(2) + (p[1] - l.state.y).powi(2)).sqrt() < MATCH_M
}

/// Length and width (m) of CommonRoad's vehicle types 1-3 (Ford Escort, BMW 320i, VW Vanagon),
/// for an ego no other window gives a size; a mid-size car otherwise.
fn vehicle_type_size(t: Option<u8>) -> (f64, f64) {
    match t {
        Some(1) => (4.298, 1.674),
        Some(2) => (4.508, 1.610),
        Some(3) => (4.569, 1.844),
        _ => (
            scenecast_core::scene::DEFAULT_LENGTH_M,
            scenecast_core::scene::DEFAULT_WIDTH_M,
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(step: i64, x: f64, v: f64) -> State {
        State {
            step,
            x,
            y: 0.0,
            orientation: Some(0.0),
            velocity: Some(v),
            acceleration: None,
        }
    }

    /// A vehicle at 20 m/s along +x seen from absolute time `from` for `n` steps of 0.2 s, in a
    /// window that starts at `start`.
    fn obstacle(id: u64, start: f64, from: f64, n: i64) -> Obstacle {
        let first = ((from - start) / 0.2).round() as i64;
        Obstacle {
            id,
            kind: "car".into(),
            length: 4.0,
            width: 1.8,
            states: (first..first + n)
                .map(|k| state(k, 20.0 * (start + k as f64 * 0.2), 20.0))
                .collect(),
        }
    }

    fn window(id: &str, obstacles: Vec<Obstacle>) -> Window {
        Window {
            scenario: Scenario {
                path: format!("{id}.xml"),
                benchmark_id: id.into(),
                version: "2020a".into(),
                time_step: 0.2,
                attribution: String::new(),
                lanelets: vec![],
                obstacles,
                planning_problems: vec![],
            },
            dt: 0.2,
            ego: None,
        }
    }

    #[test]
    fn consecutive_windows_join_at_the_offset_their_vehicles_show() {
        // highD's windows: 76 states of 0.2 s from 0 s, the next from 15.04 s (one 25 Hz frame
        // after the last state), though its name says 15.0 s.
        let a = window(
            "DEU_A-1_0_T-75",
            vec![obstacle(1, 0.0, 10.0, 26), obstacle(2, 0.0, 0.0, 5)],
        );
        let b = window("DEU_A-1_75_T-150", vec![obstacle(1, 15.04, 15.04, 10)]);
        let d = offset(&a, &b).unwrap();
        assert!((d - 15.04).abs() < 1e-6, "{d}");
        assert!((offset(&b, &a).unwrap() + 15.04).abs() < 1e-6);
        let g = groups(&[b.clone(), a.clone()]);
        assert_eq!(g.len(), 1);
        assert_eq!(g[0].windows, vec![1, 0]);
        assert!((g[0].starts[1] - 15.04).abs() < 1e-6);
        let v = vehicles(&[b, a], &g[0]);
        let one = v.iter().find(|v| v.id == 1).unwrap();
        assert_eq!(one.states.len(), 36);
        assert!((one.states[26].t - 15.04).abs() < 1e-6);
    }

    #[test]
    fn the_same_traffic_twice_is_one_and_a_modified_copy_is_not() {
        let a = window(
            "USA_X-3_1_T-1",
            vec![obstacle(1, 0.0, 0.0, 20), obstacle(2, 0.0, 1.0, 5)],
        );
        let same = window(
            "USA_X-3_4_T-1",
            vec![obstacle(1, 0.0, 0.0, 20), obstacle(3, 0.0, 0.0, 3)],
        );
        assert_eq!(offset(&a, &same), Some(0.0));
        let mut moved = obstacle(1, 0.0, 0.0, 20);
        for s in &mut moved.states[10..] {
            s.x += 5.0;
        }
        let modified = window("USA_X-3_5_T-1", vec![moved]);
        assert_eq!(offset(&a, &modified), None);
        let g = groups(&[a.clone(), same.clone(), modified]);
        assert_eq!(g.len(), 2);
        assert_eq!(
            (g[0].windows.clone(), g[0].starts.clone()),
            (vec![0, 1], vec![0.0, 0.0])
        );
        assert_eq!(g[1].windows, vec![2]);
        // Their union: vehicle 1 once, and each window's own vehicles.
        let v = vehicles(&[a, same], &g[0]);
        let count = |id: u64| v.iter().find(|v| v.id == id).map(|v| v.states.len());
        assert_eq!((count(1), count(2), count(3)), (Some(20), Some(5), Some(3)));
    }

    #[test]
    fn the_ego_takes_the_id_of_the_obstacle_it_continues() {
        let a = window("DEU_A-1_0_T-75", vec![obstacle(36, 0.0, 10.0, 26)]);
        let mut b = window("DEU_A-1_75_T-150", vec![obstacle(1, 15.04, 15.04, 10)]);
        let ego = obstacle(0, 15.04, 15.04, 14);
        b.ego = Some((
            100036,
            Solution {
                path: "s.xml".into(),
                scenario: "DEU_A-1_75_T-150".into(),
                vehicle_type: Some(1),
                planning_problem: 100036,
                states: ego.states,
            },
        ));
        // Vehicle 1 links the windows; the ego continues obstacle 36.
        let mut a2 = a.clone();
        a2.scenario.obstacles.push(obstacle(1, 0.0, 12.0, 16));
        let windows = [a2, b.clone()];
        let g = groups(&windows);
        let v = vehicles(&windows, &g[0]);
        let v36 = v.iter().find(|v| v.id == 36).unwrap();
        assert_eq!(v36.states.len(), 26 + 14);
        assert!(!v.iter().any(|v| v.ego));
        // Alone, it keeps its planning problem's id and its vehicle type's size.
        let alone = [b];
        let v = vehicles(&alone, &groups(&alone)[0]);
        let e = v.iter().find(|v| v.ego).unwrap();
        assert_eq!((e.id, e.length), (100036, 4.298));
    }
}
