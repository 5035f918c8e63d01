//! Traffic statistics for calibrating simulated traffic against real traffic, computed on the
//! EKF-smoothed tracks with the same event rule as `prepare`.

use crate::data::events::{self, DT, Traffic};
use serde::Serialize;

/// Lateral speed (m/s) above which a vehicle counts as moving across lanes, for the duration.
pub const LATERAL_MOTION_THRESHOLD: f64 = 0.25;

/// Summary statistics of one or more files.
#[derive(Debug, Clone, Serialize, Default)]
pub struct TrafficStats {
    /// Vehicle tracks.
    pub vehicles: usize,
    /// Vehicle-seconds observed.
    pub vehicle_seconds: f64,
    /// Vehicle-kilometres observed.
    pub vehicle_km: f64,
    /// Speed quantiles 5/25/50/75/95 % (m/s).
    pub speed_q: [f64; 5],
    /// Lane changes found.
    pub lane_changes: usize,
    /// Lane changes per vehicle-km.
    pub lane_changes_per_vkm: f64,
    /// Lane-change duration quantiles 25/50/75 % (s): contiguous |lateral speed| above the threshold around the crossing.
    pub lc_duration_q: [f64; 3],
    /// Peak |lateral speed| quantiles 25/50/75 % (m/s) per lane change.
    pub lc_peak_lateral_q: [f64; 3],
    /// Time headway quantiles 10/25/50/75 % (s), front to front over speed, leader within 100 m.
    pub headway_q: [f64; 4],
}

fn quantiles<const N: usize>(v: &mut [f64], qs: [f64; N]) -> [f64; N] {
    if v.is_empty() {
        return [f64::NAN; N];
    }
    v.sort_by(|a, b| a.total_cmp(b));
    qs.map(|q| v[((v.len() - 1) as f64 * q).round() as usize])
}

/// Statistics over several files' traffic.
pub fn stats(traffics: &[Traffic]) -> TrafficStats {
    let mut s = TrafficStats::default();
    let (mut speeds, mut durations, mut peaks, mut headways) = (vec![], vec![], vec![], vec![]);
    for tr in traffics {
        for t in &tr.tracks {
            s.vehicles += 1;
            s.vehicle_seconds += t.frames.len() as f64 * DT;
            s.vehicle_km +=
                (t.states.last().map(|x| x.y).unwrap_or(0.0) - t.states[0].y).max(0.0) / 1000.0;
            speeds.extend(t.states.iter().map(|x| x.speed));
            for ev in events::lane_changes(t) {
                s.lane_changes += 1;
                let Some(c) = t.row(ev.end) else { continue };
                let moving =
                    |k: usize| t.states[k].lateral_velocity.abs() > LATERAL_MOTION_THRESHOLD;
                let (mut a, mut b) = (c, c);
                while a > 0 && moving(a - 1) {
                    a -= 1;
                }
                while b + 1 < t.states.len() && moving(b + 1) {
                    b += 1;
                }
                durations.push((b - a + 1) as f64 * DT);
                peaks.push(
                    t.states[a..=b]
                        .iter()
                        .map(|x| x.lateral_velocity.abs())
                        .fold(0.0, f64::max),
                );
            }
        }
        // Headways, every 10th frame to keep this cheap.
        let frames: Vec<i64> = tr
            .tracks
            .iter()
            .flat_map(|t| t.frames.iter().copied())
            .filter(|f| f % 10 == 0)
            .collect();
        let mut seen = std::collections::BTreeSet::new();
        for f in frames {
            if !seen.insert(f) {
                continue;
            }
            let Some(scene) = tr.scene(f) else { continue };
            for p in &scene.vehicles {
                if p.speed < 1.0 {
                    continue;
                }
                let leader = scene
                    .in_lane(p.lane)
                    .filter(|v| v.y > p.y && v.y - p.y < 100.0)
                    .map(|v| v.y - p.y)
                    .fold(f64::INFINITY, f64::min);
                if leader.is_finite() {
                    headways.push(leader / p.speed);
                }
            }
        }
    }
    s.speed_q = quantiles(&mut speeds, [0.05, 0.25, 0.5, 0.75, 0.95]);
    s.lane_changes_per_vkm = s.lane_changes as f64 / s.vehicle_km.max(1e-9);
    s.lc_duration_q = quantiles(&mut durations, [0.25, 0.5, 0.75]);
    s.lc_peak_lateral_q = quantiles(&mut peaks, [0.25, 0.5, 0.75]);
    s.headway_q = quantiles(&mut headways, [0.1, 0.25, 0.5, 0.75]);
    s
}
