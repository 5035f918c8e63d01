//! From lanelets to the road of the NGSIM format: lanes numbered by adjacency from the left in
//! the driving direction, the reference line (the left bound of the leftmost lane's chain,
//! resampled every metre and smoothed), the lane markings as the median projected bounds, and
//! each lane's extent along the road.

use super::xml::Lanelet;
use scenecast_core::reference_line::ReferenceLine;
use std::collections::{BTreeMap, BTreeSet};

/// Spacing of the resampled reference line and bounds (m).
pub const RESAMPLE_M: f64 = 1.0;
/// Standard deviation of the reference line's Gaussian smoothing (m): the OSM-based US-101
/// bounds carry 0.1-0.2 m of vertex noise, which this removes while staying within 0.2 m of them.
pub const SMOOTHING_SIGMA_M: f64 = 8.0;

/// Where a lane exists along the road (m of `Local_Y`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct LaneExtent {
    /// Lane number, 1 at the left.
    pub lane: u32,
    /// First position along the road.
    pub from_m: f64,
    /// Last position.
    pub to_m: f64,
}

/// The road frame of one map.
#[derive(Debug, Clone)]
pub struct RoadFrame {
    /// The reference line (the road's left edge), smoothed.
    pub line: ReferenceLine,
    /// Arc length of the most upstream bound point: `Local_Y` = s - `origin_s`.
    pub origin_s: f64,
    /// Left edge, every marking, right edge (m, `Local_X` frame).
    pub markings: Vec<f64>,
    /// Each lane's extent along the road.
    pub lanes: Vec<LaneExtent>,
    /// The lanelets of the reference line's chain, in order.
    pub reference_chain: Vec<i64>,
    /// Lanelets left out (not connected to the carriageway), for the notes.
    pub skipped: Vec<i64>,
}

impl RoadFrame {
    /// Builds the frame of `lanelets`; `Err` says what is wrong with the map.
    pub fn new(lanelets: &[Lanelet]) -> Result<RoadFrame, String> {
        let (kept, skipped) = carriageway(lanelets);
        let numbers = lane_numbers(&kept)?;
        let n_lanes = numbers.values().copied().max().unwrap_or(1);
        let chain = reference_chain(&kept, &numbers);
        let mut left: Vec<[f64; 2]> = Vec::new();
        for id in &chain {
            left.extend(kept[id].left.iter().copied());
        }
        let line = ReferenceLine::new(left)
            .ok_or("the leftmost lane's left bound has fewer than two distinct points")?
            .resampled(RESAMPLE_M)
            .smoothed(SMOOTHING_SIGMA_M / RESAMPLE_M);
        // Every bound resampled and projected once: (lane, side, s, d).
        let mut bounds: Vec<(u32, bool, f64, f64)> = Vec::new();
        for (id, l) in &kept {
            for (is_left, b) in [(true, &l.left), (false, &l.right)] {
                let Some(b) = ReferenceLine::new(b.clone()) else {
                    continue;
                };
                for p in b.resampled(RESAMPLE_M).points() {
                    let q = line.project(*p);
                    bounds.push((numbers[id], is_left, q.s, q.d));
                }
            }
        }
        let origin_s = bounds.iter().map(|b| b.2).fold(f64::INFINITY, f64::min);
        let median_of = |pick: &dyn Fn(u32, bool) -> bool| -> Option<f64> {
            let mut v: Vec<f64> = bounds
                .iter()
                .filter(|b| pick(b.0, b.1))
                .map(|b| b.3)
                .collect();
            median(&mut v)
        };
        let mut markings = Vec::with_capacity(n_lanes as usize + 1);
        markings.push(median_of(&|lane, left| lane == 1 && left).ok_or("lane 1 has no bound")?);
        for k in 1..n_lanes {
            let m = median_of(&|lane, left| (lane == k && !left) || (lane == k + 1 && left))
                .ok_or_else(|| format!("no bound between lanes {k} and {}", k + 1))?;
            markings.push(m);
        }
        markings.push(
            median_of(&|lane, left| lane == n_lanes && !left)
                .ok_or_else(|| format!("lane {n_lanes} has no right bound"))?,
        );
        // To 0.1 mm: the medians carry float noise (a left edge at 1e-15 m) and no map is finer.
        for m in &mut markings {
            *m = (*m * 1e4).round() / 1e4;
        }
        if markings.windows(2).any(|w| w[1] <= w[0]) {
            return Err(format!(
                "the median lane markings are not increasing from the left: {markings:?}"
            ));
        }
        let lanes = (1..=n_lanes)
            .map(|lane| {
                let s = bounds.iter().filter(|b| b.0 == lane).map(|b| b.2);
                LaneExtent {
                    lane,
                    from_m: s.clone().fold(f64::INFINITY, f64::min) - origin_s,
                    to_m: s.fold(f64::NEG_INFINITY, f64::max) - origin_s,
                }
            })
            .collect();
        Ok(RoadFrame {
            line,
            origin_s,
            markings,
            lanes,
            reference_chain: chain,
            skipped,
        })
    }

    /// The lane whose median markings hold lateral position `d` (the outer lanes beyond the
    /// edges).
    pub fn lane_of(&self, d: f64) -> u32 {
        let inner = &self.markings[1..self.markings.len() - 1];
        1 + inner.iter().filter(|&&m| d > m).count() as u32
    }
}

fn median(v: &mut [f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    })
}

/// The lanelets of the largest carriageway (connected by same-direction adjacency, successors
/// and predecessors), by id, and the ids of the others.
fn carriageway(lanelets: &[Lanelet]) -> (BTreeMap<i64, Lanelet>, Vec<i64>) {
    let by_id: BTreeMap<i64, &Lanelet> = lanelets.iter().map(|l| (l.id, l)).collect();
    let mut component: BTreeMap<i64, usize> = BTreeMap::new();
    let mut sizes: Vec<f64> = Vec::new();
    for l in lanelets {
        if component.contains_key(&l.id) {
            continue;
        }
        let c = sizes.len();
        let mut size = 0.0;
        let mut stack = vec![l.id];
        while let Some(id) = stack.pop() {
            let Some(x) = by_id.get(&id) else { continue };
            if component.insert(id, c).is_some() {
                continue;
            }
            size += ReferenceLine::new(x.left.clone()).map_or(0.0, |r| r.length());
            stack.extend(x.adjacent_left.iter().chain(&x.adjacent_right));
            stack.extend(x.successors.iter().chain(&x.predecessors));
        }
        sizes.push(size);
    }
    let best = (0..sizes.len())
        .max_by(|&a, &b| sizes[a].total_cmp(&sizes[b]))
        .unwrap_or(0);
    let mut kept = BTreeMap::new();
    let mut skipped = Vec::new();
    for l in lanelets {
        if component[&l.id] == best {
            kept.insert(l.id, l.clone());
        } else {
            skipped.push(l.id);
        }
    }
    (kept, skipped)
}

/// Each lanelet's predecessors and successors, whichever of the two lanelets names the link.
fn links(kept: &BTreeMap<i64, Lanelet>) -> BTreeMap<i64, (BTreeSet<i64>, BTreeSet<i64>)> {
    let mut out: BTreeMap<i64, (BTreeSet<i64>, BTreeSet<i64>)> =
        kept.keys().map(|id| (*id, Default::default())).collect();
    for (id, l) in kept {
        for p in l.predecessors.iter().filter(|p| kept.contains_key(p)) {
            out.entry(*id).or_default().0.insert(*p);
            out.entry(*p).or_default().1.insert(*id);
        }
        for n in l.successors.iter().filter(|n| kept.contains_key(n)) {
            out.entry(*id).or_default().1.insert(*n);
            out.entry(*n).or_default().0.insert(*id);
        }
    }
    out
}

/// Lane numbers: the count of left neighbours plus one. A lanelet the map gives no neighbour on
/// either side (the first or last lanelet of an auxiliary lane, in the US-101 maps) takes the
/// number of its predecessor or successor, rather than counting as the leftmost lane.
fn lane_numbers(kept: &BTreeMap<i64, Lanelet>) -> Result<BTreeMap<i64, u32>, String> {
    let mut numbers: BTreeMap<i64, u32> = BTreeMap::new();
    let any_adjacency = kept
        .values()
        .any(|l| l.adjacent_left.is_some() || l.adjacent_right.is_some());
    for (id, l) in kept {
        let isolated = l.adjacent_left.is_none() && l.adjacent_right.is_none();
        if isolated && any_adjacency {
            continue;
        }
        let mut seen = BTreeSet::from([*id]);
        let mut at = l;
        let mut n = 1;
        while let Some(left) = at.adjacent_left.and_then(|a| kept.get(&a)) {
            if !seen.insert(left.id) {
                return Err(format!("lanelet {id}: its left neighbours form a cycle"));
            }
            n += 1;
            at = left;
        }
        numbers.insert(*id, n);
    }
    // Isolated lanelets inherit along their chain until nothing changes.
    let links = links(kept);
    loop {
        let mut changed = false;
        for id in kept.keys() {
            if numbers.contains_key(id) {
                continue;
            }
            let (before, after) = &links[id];
            let inherited = before
                .iter()
                .chain(after)
                .find_map(|p| numbers.get(p).copied());
            if let Some(n) = inherited {
                numbers.insert(*id, n);
                changed = true;
            }
        }
        if !changed {
            break;
        }
    }
    // A lanelet still without a number is connected by nothing to a numbered one.
    for id in kept.keys() {
        numbers.entry(*id).or_insert(1);
    }
    Ok(numbers)
}

/// The longest chain of lane-1 lanelets joined by successor links, upstream first.
fn reference_chain(kept: &BTreeMap<i64, Lanelet>, numbers: &BTreeMap<i64, u32>) -> Vec<i64> {
    let lane1: BTreeSet<i64> = numbers
        .iter()
        .filter(|(_, n)| **n == 1)
        .map(|(id, _)| *id)
        .collect();
    let length = |id: &i64| ReferenceLine::new(kept[id].left.clone()).map_or(0.0, |r| r.length());
    let links = links(kept);
    let starts: Vec<i64> = lane1
        .iter()
        .copied()
        .filter(|id| !links[id].0.iter().any(|p| lane1.contains(p)))
        .collect();
    let mut best: (f64, Vec<i64>) = (-1.0, vec![]);
    // A map whose lane-1 lanelets all have lane-1 predecessors is a loop: start anywhere.
    let starts = if starts.is_empty() {
        lane1.iter().take(1).copied().collect()
    } else {
        starts
    };
    for s in starts {
        let mut chain = vec![s];
        let mut seen = BTreeSet::from([s]);
        let mut at = s;
        // The longest continuation at each branch.
        while let Some(next) = links[&at]
            .1
            .iter()
            .filter(|n| lane1.contains(n) && !seen.contains(n))
            .max_by(|a, b| length(a).total_cmp(&length(b)))
        {
            seen.insert(*next);
            chain.push(*next);
            at = *next;
        }
        let total: f64 = chain.iter().map(length).sum();
        if total > best.0 {
            best = (total, chain);
        }
    }
    best.1
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A straight lanelet along +x from `x0` to `x1` between lateral positions `y_left` and
    /// `y_right` (y-up map frame, so the right bound has the smaller y).
    fn lanelet(id: i64, x0: f64, x1: f64, y_left: f64, y_right: f64) -> Lanelet {
        Lanelet {
            id,
            left: vec![[x0, y_left], [x1, y_left]],
            right: vec![[x0, y_right], [x1, y_right]],
            adjacent_left: None,
            adjacent_right: None,
            predecessors: vec![],
            successors: vec![],
        }
    }

    #[test]
    fn lanes_markings_and_an_auxiliary_lane_by_hand() {
        // Two lanes of 3.5 m from x = 0 to 200 in two lanelets each, and an auxiliary lane from
        // x = 100 whose second lanelet the map gives no neighbour (as US-101's).
        let mut a1 = lanelet(1, 0.0, 100.0, 0.0, -3.5);
        let mut a2 = lanelet(2, 100.0, 200.0, 0.0, -3.5);
        let mut b1 = lanelet(3, 0.0, 100.0, -3.5, -7.0);
        let mut b2 = lanelet(4, 100.0, 200.0, -3.5, -7.0);
        let mut c1 = lanelet(5, 100.0, 150.0, -7.0, -10.5);
        let mut c2 = lanelet(6, 150.0, 200.0, -7.0, -10.5);
        a1.successors = vec![2];
        a2.predecessors = vec![1];
        b1.successors = vec![4];
        b2.predecessors = vec![3];
        a1.adjacent_right = Some(3);
        a2.adjacent_right = Some(4);
        b1.adjacent_left = Some(1);
        b2.adjacent_left = Some(2);
        b2.adjacent_right = Some(5);
        c1.adjacent_left = Some(4);
        c1.successors = vec![6];
        c2.predecessors = vec![5];
        let f = RoadFrame::new(&[a1, a2, b1, b2, c1, c2]).unwrap();
        assert_eq!(f.reference_chain, vec![1, 2]);
        assert_eq!(f.markings.len(), 4);
        for (m, want) in f.markings.iter().zip([0.0, 3.5, 7.0, 10.5]) {
            assert!((m - want).abs() < 1e-9, "{:?}", f.markings);
        }
        assert!(f.origin_s.abs() < 1e-9);
        let ext: Vec<(u32, f64, f64)> =
            f.lanes.iter().map(|l| (l.lane, l.from_m, l.to_m)).collect();
        for (got, want) in ext
            .iter()
            .zip([(1, 0.0, 200.0), (2, 0.0, 200.0), (3, 100.0, 200.0)])
        {
            assert_eq!(got.0, want.0);
            assert!(
                (got.1 - want.1).abs() < 1e-9 && (got.2 - want.2).abs() < 1e-9,
                "{ext:?}"
            );
        }
        assert_eq!(
            (
                f.lane_of(1.0),
                f.lane_of(5.0),
                f.lane_of(9.0),
                f.lane_of(20.0)
            ),
            (1, 2, 3, 3)
        );
        assert_eq!(f.lane_of(-1.0), 1);
    }

    #[test]
    fn the_driving_direction_sets_left_and_right() {
        // highD's upper carriageway drives towards -x: its left lane has the smallest y.
        let back = |id, yl: f64, yr: f64| Lanelet {
            left: vec![[400.0, yl], [0.0, yl]],
            right: vec![[400.0, yr], [0.0, yr]],
            ..lanelet(id, 0.0, 1.0, 0.0, 0.0)
        };
        let mut fast = back(3, -14.9, -11.0);
        let mut middle = back(2, -11.0, -7.3);
        let mut slow = back(1, -7.3, -3.5);
        slow.adjacent_left = Some(2);
        middle.adjacent_left = Some(3);
        middle.adjacent_right = Some(1);
        fast.adjacent_right = Some(2);
        let f = RoadFrame::new(&[slow, middle, fast]).unwrap();
        assert_eq!(f.reference_chain, vec![3]);
        for (m, want) in f.markings.iter().zip([0.0, 3.9, 7.6, 11.4]) {
            assert!((m - want).abs() < 1e-9, "{:?}", f.markings);
        }
        let p = f.line.project([100.0, -10.0]);
        assert!(
            (p.s - 300.0).abs() < 1e-9 && (p.d - 4.9).abs() < 1e-9,
            "{p:?}"
        );
    }

    #[test]
    fn a_disconnected_lanelet_is_left_out() {
        let mut a = lanelet(1, 0.0, 100.0, 0.0, -3.5);
        let mut b = lanelet(2, 0.0, 100.0, -3.5, -7.0);
        a.adjacent_right = Some(2);
        b.adjacent_left = Some(1);
        let far = lanelet(9, 0.0, 50.0, 40.0, 36.5);
        let f = RoadFrame::new(&[a, b, far]).unwrap();
        assert_eq!(f.skipped, vec![9]);
        assert_eq!(f.markings.len(), 3);
    }
}
