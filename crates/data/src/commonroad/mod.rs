//! Reader of CommonRoad scenarios (XML, versions 2018b and 2020a) into NGSIM-format tracks and
//! their road files, so that `prepare`, `stats` and `eval` read them like any NGSIM file
//! (`scenecast commonroad`).
//!
//! - `xml`: the files as plain data (lanelets, dynamic obstacles, planning problems, solutions).
//! - `lanes`: lanes numbered by adjacency from the left in the driving direction, the reference
//!   line (the leftmost lane's left bound, resampled every metre and smoothed), the markings as
//!   the median projected bounds, and each lane's extent along the road.
//! - `stitch`: windows of one map that are the same traffic, joined into whole tracks at the time
//!   offset their shared vehicles show, with each solution's ego.
//!
//! Positions are the vehicle's front centre (the CommonRoad centre moved half a length along
//! its heading; below 1 m/s, where the heading is noise, the last heading while moving is held)
//! projected on the reference line: `Local_Y` the arc length from the road's most upstream
//! bound, `Local_X` the signed offset to the right of the reference line (the left road edge).
//! Rows are resampled to the models' 10 Hz. A file's declared `timeStepSize` is checked against
//! how far its vehicles move per step at their speeds: highD's windows declare 0.1 s but step
//! 0.2 s, and the motion's step (a whole multiple of the declared one) is used, with a note.
//!
//! highD is licensed for non-commercial use: never commit its scenarios or anything made from
//! them.

pub mod lanes;
pub mod stitch;
pub mod xml;

use crate::ngsim::{FT, Record, Track};
use crate::progress::Progress;
use lanes::RoadFrame;
use rayon::prelude::*;
use scenecast_core::error::{Error, Result};
use scenecast_core::sampler::DT;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use stitch::{Group, Vehicle, Window};

/// Below this speed (m/s) a vehicle's heading is held from when it last moved.
pub const HEADING_HOLD_MPS: f64 = 1.0;
/// A declared time step is kept when the motion agrees with it to this share.
const STEP_AGREEMENT: f64 = 0.15;

/// Options of the conversion.
#[derive(Debug, Clone, Default)]
pub struct Options {
    /// Seconds per time step for every file, instead of the declared (or measured) one.
    pub time_step: Option<f64>,
}

/// One traffic converted: its tracks and road file, ready to write.
#[derive(Debug, Clone)]
pub struct Converted {
    /// File stem of the outputs: the scenario's benchmark id, or the map's for stitched windows.
    pub name: String,
    /// The tracks, 10 Hz, frame 0 at the first window's start.
    pub tracks: Vec<Track>,
    /// The lane markings (m), for the reader of `road.json`.
    pub markings_m: Vec<f64>,
    /// The `road.json` document.
    pub road: serde_json::Value,
    /// What the conversion decided that a user should know.
    pub notes: Vec<String>,
}

/// The XML files of the inputs: each file, and each directory's `*.xml` in name order.
fn files(inputs: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for p in inputs {
        if p.is_dir() {
            let mut in_dir: Vec<PathBuf> = std::fs::read_dir(p)
                .map_err(|e| Error::io(p, e))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|f| f.extension().is_some_and(|x| x.eq_ignore_ascii_case("xml")))
                .collect();
            in_dir.sort();
            if in_dir.is_empty() {
                return Err(bad(
                    &p.display().to_string(),
                    0,
                    "-",
                    "no *.xml files here".into(),
                ));
            }
            out.extend(in_dir);
        } else {
            out.push(p.clone());
        }
    }
    Ok(out)
}

fn bad(path: &str, line: usize, column: &str, reason: String) -> Error {
    Error::Data {
        path: path.into(),
        line,
        column: column.into(),
        reason,
    }
}

/// Reads every input and converts each traffic; nothing is written.
pub fn read(inputs: &[PathBuf], opts: &Options) -> Result<Vec<Converted>> {
    let files = files(inputs)?;
    let progress = Progress::new("read", files.len() as u64);
    let parsed: Vec<Result<xml::File>> = files
        .par_iter()
        .map(|f| {
            let r = xml::read(f);
            progress.inc(1);
            r
        })
        .collect();
    progress.finish();
    let mut scenarios = Vec::new();
    let mut solutions: BTreeMap<String, Vec<xml::Solution>> = BTreeMap::new();
    for p in parsed {
        match p? {
            xml::File::Scenario(s) => scenarios.push(s),
            xml::File::Solution(s) => solutions.entry(s.scenario.clone()).or_default().push(s),
        }
    }
    let mut notes = Vec::new();
    let windows = windows(scenarios, &mut solutions, opts, &mut notes)?;
    for (scenario, sols) in &solutions {
        for s in sols {
            notes.push(format!(
                "{}: its scenario `{scenario}` is not among the inputs; ignored",
                s.path
            ));
        }
    }
    let groups = stitch::groups(&windows);
    let progress = Progress::new("convert", groups.len() as u64);
    let mut out: Vec<Converted> = groups
        .par_iter()
        .map(|g| {
            let c = convert_group(&windows, g);
            progress.inc(1);
            c
        })
        .collect::<Result<_>>()?;
    progress.finish();
    // Names are unique: a map split into several traffics names each after its first window.
    let mut seen: BTreeMap<String, usize> = BTreeMap::new();
    for c in &out {
        *seen.entry(c.name.clone()).or_default() += 1;
    }
    for (c, g) in out.iter_mut().zip(&groups) {
        if seen[&c.name] > 1 {
            c.name = windows[g.windows[0]].scenario.benchmark_id.clone();
        }
    }
    if let Some(first) = out.first_mut() {
        first.notes.splice(0..0, notes);
    }
    Ok(out)
}

/// Each scenario with its time step and its solution (taken out of `solutions`).
fn windows(
    scenarios: Vec<xml::Scenario>,
    solutions: &mut BTreeMap<String, Vec<xml::Solution>>,
    opts: &Options,
    notes: &mut Vec<String>,
) -> Result<Vec<Window>> {
    let mut out = Vec::with_capacity(scenarios.len());
    let mut corrected: BTreeMap<String, usize> = BTreeMap::new();
    for scenario in scenarios {
        let dt = time_step(&scenario, opts)?;
        if (dt - scenario.time_step).abs() > 1e-9 && opts.time_step.is_none() {
            *corrected
                .entry(format!(
                    "timeStepSize {} s, states {dt} s apart",
                    scenario.time_step
                ))
                .or_default() += 1;
        }
        let ego = match solutions.remove(&scenario.benchmark_id) {
            None => None,
            Some(mut sols) => {
                let sol = sols.remove(0);
                for extra in sols {
                    notes.push(format!(
                        "{}: a second solution of {}; ignored",
                        extra.path, scenario.benchmark_id
                    ));
                }
                if !scenario
                    .planning_problems
                    .iter()
                    .any(|(id, _)| *id == sol.planning_problem)
                {
                    return Err(bad(
                        &sol.path,
                        0,
                        "planningProblem",
                        format!(
                            "solves planning problem {}, which {} does not have",
                            sol.planning_problem, scenario.path
                        ),
                    ));
                }
                Some((sol.planning_problem, sol))
            }
        };
        out.push(Window { scenario, dt, ego });
    }
    for (what, n) in corrected {
        notes.push(format!(
            "{n} file(s) declare {what} at their speeds: the measured step is used"
        ));
    }
    Ok(out)
}

/// The seconds per step of a scenario: the option, else the declared step if the vehicles'
/// motion agrees with it, else the whole multiple of it that the motion shows.
fn time_step(s: &xml::Scenario, opts: &Options) -> Result<f64> {
    if let Some(dt) = opts.time_step {
        return Ok(dt);
    }
    let mut implied: Vec<f64> = Vec::new();
    for o in &s.obstacles {
        for w in o.states.windows(2) {
            let (Some(v0), Some(v1)) = (w[0].velocity, w[1].velocity) else {
                continue;
            };
            let v = 0.5 * (v0 + v1);
            if w[1].step == w[0].step + 1 && v > 2.0 {
                implied.push((w[1].x - w[0].x).hypot(w[1].y - w[0].y) / v);
            }
        }
    }
    if implied.len() < 10 {
        return Ok(s.time_step);
    }
    implied.sort_by(f64::total_cmp);
    let measured = implied[implied.len() / 2];
    let ratio = measured / s.time_step;
    let multiple = ratio.round().max(1.0);
    if (ratio / multiple - 1.0).abs() > STEP_AGREEMENT {
        return Err(bad(
            &s.path,
            1,
            "commonRoad/timeStepSize",
            format!(
                "declares {} s per step, but its vehicles move {measured:.3} s of their speed per \
                 step; give the step with --time-step",
                s.time_step
            ),
        ));
    }
    Ok(s.time_step * multiple)
}

/// One traffic: its road frame (from the newest format among its windows), its vehicles
/// projected and resampled.
fn convert_group(windows: &[Window], g: &Group) -> Result<Converted> {
    let first = &windows[g.windows[0]].scenario;
    let map_source = g
        .windows
        .iter()
        .map(|&w| &windows[w].scenario)
        .max_by(|a, b| a.version.cmp(&b.version).then(b.path.cmp(&a.path)))
        .unwrap_or(first);
    let frame = RoadFrame::new(&map_source.lanelets)
        .map_err(|reason| bad(&map_source.path, 0, "lanelet", reason))?;
    let mut vehicles = stitch::vehicles(windows, g);
    let trimmed: usize = vehicles.iter_mut().map(trim_ends).sum();
    let max_dt = g.windows.iter().map(|&w| windows[w].dt).fold(DT, f64::max);
    let tracks: Vec<Track> = vehicles
        .iter()
        .filter_map(|v| track(v, &frame, max_dt))
        .collect();
    let distinct_starts = g.starts.iter().any(|s| *s > 0.0);
    let name = if distinct_starts {
        stitch::map_and_config(&first.benchmark_id)
            .map(|m| m.0)
            .unwrap_or_else(|| first.benchmark_id.clone())
    } else {
        first.benchmark_id.clone()
    };
    let ids: Vec<&str> = g
        .windows
        .iter()
        .map(|&w| windows[w].scenario.benchmark_id.as_str())
        .collect();
    let mut notes = Vec::new();
    if !frame.skipped.is_empty() {
        notes.push(format!(
            "{name}: lanelets {:?} are not connected to the carriageway; left out",
            frame.skipped
        ));
    }
    let egos = vehicles.iter().filter(|v| v.ego).count();
    let solutions = g
        .windows
        .iter()
        .filter(|&&w| windows[w].ego.is_some())
        .count();
    if solutions > 0 {
        notes.push(format!(
            "{name}: {solutions} solution ego(s); {egos} vehicle(s) seen only as an ego, under \
             their planning problem's id; the others joined to the obstacle they continue in \
             another window"
        ));
    }
    if trimmed > 0 {
        notes.push(format!(
            "{name}: {trimmed} state(s) at the ends of tracks dropped, their step to the next \
             disagreeing with the recorded speed by more than {:.0} %",
            END_DISAGREEMENT * 100.0
        ));
    }
    let length_m = frame.lanes.iter().map(|l| l.to_m).fold(0.0, f64::max);
    let windows_dt: Vec<f64> = g.windows.iter().map(|&w| windows[w].dt).collect();
    let road = serde_json::json!({
        "lane_markings_m": frame.markings,
        "lanes": frame.lanes,
        "road_length_m": length_m,
        "source": format!(
            "CommonRoad {} {} ({}{})",
            map_source.version,
            if ids.len() > 1 { "scenarios" } else { "scenario" },
            ids[0],
            if ids.len() > 1 { format!(" .. {}, {} windows", ids[ids.len() - 1], ids.len()) } else { String::new() },
        ),
        "attribution": map_source.attribution,
        "frame": format!(
            "reference line: the left bound of lanelets {:?}, resampled every {} m and \
             Gaussian-smoothed (sigma {} m); Local_Y = arc length of the front centre from the \
             most upstream lanelet bound, Local_X = its offset to the right of the reference line",
            frame.reference_chain, lanes::RESAMPLE_M, lanes::SMOOTHING_SIGMA_M
        ),
        "window_starts_s": g.starts,
        "time_step_s": windows_dt.first().copied().unwrap_or(DT),
        "frame_rate_hz": 1.0 / DT,
        "notes": notes,
    });
    Ok(Converted {
        name,
        tracks,
        markings_m: frame.markings.clone(),
        road,
        notes,
    })
}

/// A track's first or last state whose step to its neighbour disagrees with the recorded speeds
/// by more than this share is dropped: in highD's windows a vehicle entering the drone's view
/// has a first state about 2 m behind where its speed puts it (its box cut by the image edge),
/// which would start every prediction from the track's first frame from a wrong state.
const END_DISAGREEMENT: f64 = 0.15;
/// At most this many states are dropped at each end.
const END_TRIM_MAX: usize = 3;

/// Drops the inconsistent states at both ends of a track; returns how many.
fn trim_ends(v: &mut Vehicle) -> usize {
    let consistent = |a: &stitch::Timed, b: &stitch::Timed| {
        let (Some(va), Some(vb)) = (a.state.velocity, b.state.velocity) else {
            return true;
        };
        let expected = 0.5 * (va + vb) * (b.t - a.t);
        let moved = (b.state.x - a.state.x).hypot(b.state.y - a.state.y);
        // Too slow to tell a cut box from position noise.
        expected < 0.5 || (moved / expected - 1.0).abs() <= END_DISAGREEMENT
    };
    let mut dropped = 0;
    for _ in 0..END_TRIM_MAX {
        if v.states.len() >= 3 && !consistent(&v.states[0], &v.states[1]) {
            v.states.remove(0);
            dropped += 1;
        }
        let n = v.states.len();
        if n >= 3 && !consistent(&v.states[n - 2], &v.states[n - 1]) {
            v.states.pop();
            dropped += 1;
        }
    }
    dropped
}

/// A native sample in the road frame: (time, Local_Y, Local_X, speed, acceleration).
type Sample = crate::resample::Sample;

/// One vehicle's NGSIM rows: front centre projected, resampled to 10 Hz across gaps no longer
/// than 2.5 native steps; `None` if no frame falls inside its states.
fn track(v: &Vehicle, frame: &RoadFrame, native_dt: f64) -> Option<Track> {
    let states = &v.states;
    let n = states.len();
    let headings = headings(v, frame);
    let speeds: Vec<f64> = (0..n)
        .map(|i| {
            states[i].state.velocity.unwrap_or_else(|| {
                let (a, b) = (i.saturating_sub(1), (i + 1).min(n - 1));
                let (p, q) = (&states[a], &states[b]);
                if q.t > p.t {
                    (q.state.x - p.state.x).hypot(q.state.y - p.state.y) / (q.t - p.t)
                } else {
                    0.0
                }
            })
        })
        .collect();
    let samples: Vec<Sample> = (0..n)
        .map(|i| {
            let s = &states[i];
            let h = headings[i];
            let front = [
                s.state.x + 0.5 * v.length * h.cos(),
                s.state.y + 0.5 * v.length * h.sin(),
            ];
            let p = frame.line.project(front);
            let acc = s.state.acceleration.unwrap_or_else(|| {
                let (a, b) = (i.saturating_sub(1), (i + 1).min(n - 1));
                if states[b].t > states[a].t {
                    (speeds[b] - speeds[a]) / (states[b].t - states[a].t)
                } else {
                    0.0
                }
            });
            (s.t, p.s - frame.origin_s, p.d, speeds[i], acc)
        })
        .collect();
    let class = class_of(&v.kind, v.length, v.width);
    let rows: Vec<Record> = crate::resample::to_frames(&samples, 2.5 * native_dt.max(DT))
        .into_iter()
        .map(|(f, s)| Record {
            vehicle: v.id,
            frame: f,
            x: s.2,
            y: s.1,
            length: v.length,
            width: v.width,
            class,
            speed: s.3,
            acceleration: s.4,
            lane: frame.lane_of(s.2) as i64,
        })
        .collect();
    (!rows.is_empty()).then_some(Track {
        vehicle: v.id,
        rows,
    })
}

/// Each state's heading: its orientation while it moves; below [`HEADING_HOLD_MPS`] the last
/// one while moving (before it first moves, the first); without any, the direction of motion,
/// else the road's.
fn headings(v: &Vehicle, frame: &RoadFrame) -> Vec<f64> {
    let states = &v.states;
    let moving = |i: usize| {
        let s = &states[i].state;
        s.velocity.is_none_or(|x| x >= HEADING_HOLD_MPS) && s.orientation.is_some()
    };
    let first_moving = (0..states.len())
        .find(|&i| moving(i))
        .and_then(|i| states[i].state.orientation);
    let mut last = first_moving;
    (0..states.len())
        .map(|i| {
            if moving(i) {
                last = states[i].state.orientation;
            }
            last.or(states[i].state.orientation).unwrap_or_else(|| {
                let j = (i + 1).min(states.len() - 1);
                let (a, b) = (&states[i.min(j.saturating_sub(1))].state, &states[j].state);
                if (b.x - a.x).hypot(b.y - a.y) > 0.1 {
                    (b.y - a.y).atan2(b.x - a.x)
                } else {
                    frame.line.project([a.x, a.y]).heading
                }
            })
        })
        .collect()
}

/// NGSIM class: CommonRoad's type where it says more than `car` (every US-101 obstacle is a
/// `car`), else from the size as the US-101 conversion did (length >= 30 ft a truck, a narrow
/// short vehicle a motorcycle).
fn class_of(kind: &str, length: f64, width: f64) -> u8 {
    match kind {
        "truck" | "bus" => 3,
        "motorcycle" | "bicycle" => 1,
        _ if length >= 30.0 * FT => 3,
        _ if width < 1.3 && length < 3.5 => 1,
        _ => 2,
    }
}

/// Converts `inputs` and writes `<out>/<name>.csv` and `<name>.road.json` for each traffic,
/// all or nothing: everything is converted before anything is written, and the files go in
/// through a temporary directory. Returns the trajectory files and the notes.
pub fn convert(
    inputs: &[PathBuf],
    out: &Path,
    opts: &Options,
) -> Result<(Vec<PathBuf>, Vec<String>)> {
    let converted = read(inputs, opts)?;
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    let staging = out.join(format!(".commonroad-{}", std::process::id()));
    let written = write_all(&converted, &staging, out);
    let _ = std::fs::remove_dir_all(&staging);
    let files = written?;
    let notes = converted.into_iter().flat_map(|c| c.notes).collect();
    Ok((files, notes))
}

fn write_all(converted: &[Converted], staging: &Path, out: &Path) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(staging).map_err(|e| Error::io(staging, e))?;
    let mut names = Vec::new();
    for c in converted {
        for (file, text) in [
            (
                format!("{}.csv", c.name),
                crate::ngsim::write_csv(&c.tracks),
            ),
            (
                format!("{}.road.json", c.name),
                serde_json::to_string_pretty(&c.road).unwrap_or_default(),
            ),
        ] {
            let path = staging.join(&file);
            std::fs::write(&path, text).map_err(|e| Error::io(&path, e))?;
            names.push(file);
        }
    }
    let mut files = Vec::new();
    for name in names {
        let (from, to) = (staging.join(&name), out.join(&name));
        std::fs::rename(&from, &to).map_err(|e| Error::io(&to, e))?;
        if name.ends_with(".csv") {
            files.push(to);
        }
    }
    Ok(files)
}
