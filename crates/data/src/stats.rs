//! Traffic statistics for calibrating simulated traffic against real traffic, computed on the
//! EKF-smoothed tracks with the same event rule as `prepare`.

use crate::events::{self, DT, Traffic};
use crate::ngsim::Track;
use serde::Serialize;
use std::collections::BTreeMap;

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

/// How the real data was observed: windows of a few seconds on a short stretch of road. A track
/// seen through such a window is cut, and so are the lane changes at its ends (shorter durations,
/// lower peaks), so simulated traffic is compared with real traffic through the same windows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Window {
    /// Window length in time (s).
    pub seconds: f64,
    /// Window length along the road (m); `None` keeps the whole section.
    pub metres: Option<f64>,
}

/// Cuts a recording into disjoint windows: consecutive blocks of `seconds` by frame and, if given,
/// of `metres` along the road. Each window holds the rows inside it, by vehicle; a vehicle that
/// leaves and re-enters a window (it cannot on a one-way road) would keep both parts.
pub fn windows(tracks: &[Track], w: Window) -> Vec<Vec<Track>> {
    let frames = (w.seconds / DT).round().max(1.0) as i64;
    let mut out: BTreeMap<(i64, i64), BTreeMap<u64, Vec<_>>> = BTreeMap::new();
    for t in tracks {
        for r in &t.rows {
            let space = w.metres.map_or(0, |m| (r.y / m).floor() as i64);
            out.entry((r.frame.div_euclid(frames), space))
                .or_default()
                .entry(t.vehicle)
                .or_default()
                .push(r.clone());
        }
    }
    out.into_values()
        .map(|by_vehicle| {
            by_vehicle
                .into_iter()
                .map(|(vehicle, rows)| Track { vehicle, rows })
                .collect()
        })
        .collect()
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ngsim::Record;

    fn track(vehicle: u64, frames: std::ops::Range<i64>, speed: f64) -> Track {
        let rows = frames
            .map(|frame| Record {
                vehicle,
                frame,
                x: 1.8,
                y: speed * frame as f64 * DT,
                length: 4.5,
                width: 1.8,
                class: 2,
                speed,
                acceleration: 0.0,
                lane: 1,
            })
            .collect();
        Track { vehicle, rows }
    }

    #[test]
    fn windows_cut_tracks_in_time_and_space() {
        // Vehicle 1 at 10 m/s over frames 0..200 (y 0..199 m), vehicle 2 over frames 50..120.
        let tracks = [track(1, 0..200, 10.0), track(2, 50..120, 10.0)];
        let by_time = windows(
            &tracks,
            Window {
                seconds: 8.0,
                metres: None,
            },
        );
        // Blocks of 80 frames: [0,80) holds both, [80,160) both, [160,200) only vehicle 1.
        let counts: Vec<Vec<(u64, usize)>> = by_time
            .iter()
            .map(|w| w.iter().map(|t| (t.vehicle, t.rows.len())).collect())
            .collect();
        assert_eq!(
            counts,
            vec![
                vec![(1, 80), (2, 30)],
                vec![(1, 80), (2, 40)],
                vec![(1, 40)]
            ]
        );
        // 50 m stretches as well: vehicle 1 covers 50 m in 50 frames, so the first 80-frame block
        // splits into y in [0,50) (50 rows) and [50,80) (30 rows).
        let both = windows(
            &tracks,
            Window {
                seconds: 8.0,
                metres: Some(50.0),
            },
        );
        assert_eq!(both[0][0].rows.len(), 50);
        assert_eq!(both[1][0].rows.len(), 30);
        let total: usize = both.iter().flatten().map(|t| t.rows.len()).sum();
        assert_eq!(total, 270);
        assert!(both.iter().flatten().all(|t| {
            let f0 = t.rows[0].frame.div_euclid(80);
            t.rows.iter().all(|r| r.frame.div_euclid(80) == f0)
        }));
    }
}
