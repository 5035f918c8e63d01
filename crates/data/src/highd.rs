//! Reader of highD recordings (`XX_tracks.csv`, `XX_tracksMeta.csv`, `XX_recordingMeta.csv`)
//! into NGSIM-format tracks in this project's frame, one set per driving direction, so that
//! `prepare` and `stats` read them like any NGSIM file (`scenecast highd`).
//!
//! highD (drone recordings of German motorways, 25 Hz) gives each vehicle's bounding box in image
//! axes: `x` along the road, `y` across it growing downwards, (x, y) the box's upper-left corner,
//! `width` its extent along x (the vehicle's length) and `height` across (its width). Direction 1
//! drives towards -x on the upper carriageway, direction 2 towards +x on the lower one. Our frame
//! is the driver's: longitudinal position of the front growing in the direction of travel,
//! lateral position of the centre from the carriageway's left edge (the median side) growing to
//! the right, lanes from 1 at the left. Rows are resampled to 10 Hz by linear interpolation.
//!
//! highD is licensed for non-commercial use: never commit it, or anything made from it.

use crate::ngsim::{Record, Track};
use scenecast_core::error::{Error, Result};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// One driving direction of a recording, in our frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Carriageway {
    /// highD's `drivingDirection` (1: towards -x, upper lanes; 2: towards +x, lower lanes).
    pub direction: u8,
    /// Lane markings from the left edge to the right edge (m), the left edge at 0.
    pub markings_m: Vec<f64>,
    /// The tracks, 10 Hz, frame 0 at the recording's start.
    pub tracks: Vec<Track>,
}

/// The three files of recording `prefix` (e.g. `data/highD/01` for `01_tracks.csv` ...).
fn file(prefix: &Path, suffix: &str) -> PathBuf {
    let name = prefix
        .file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    prefix.with_file_name(format!("{name}_{suffix}.csv"))
}

/// A CSV with a header, as rows of (column name -> field).
struct Table {
    path: String,
    header: Vec<String>,
    rows: Vec<Vec<String>>,
}

impl Table {
    fn read(path: &Path) -> Result<Table> {
        let shown = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let mut lines = text.lines().filter(|l| !l.trim().is_empty());
        let header = lines
            .next()
            .ok_or_else(|| bad(&shown, 1, "-", "empty file".into()))?
            .split(',')
            .map(|s| s.trim().trim_start_matches('\u{feff}').to_string())
            .collect();
        let rows = lines
            .map(|l| l.split(',').map(|s| s.trim().to_string()).collect())
            .collect();
        Ok(Table {
            path: shown,
            header,
            rows,
        })
    }

    fn col(&self, name: &str) -> Result<usize> {
        self.header
            .iter()
            .position(|h| h == name)
            .ok_or_else(|| bad(&self.path, 1, name, "missing column".into()))
    }

    fn num(&self, row: usize, col: usize) -> Result<f64> {
        let v = self.rows[row].get(col).map(String::as_str).unwrap_or("");
        v.parse::<f64>()
            .ok()
            .filter(|x| x.is_finite())
            .ok_or_else(|| {
                bad(
                    &self.path,
                    row + 2,
                    &self.header[col],
                    format!("`{v}` is not a finite number"),
                )
            })
    }
}

fn bad(path: &str, line: usize, column: &str, reason: String) -> Error {
    Error::Data {
        path: path.into(),
        line,
        column: column.into(),
        reason,
    }
}

/// One highD row, kept for interpolation: (time s, front position along travel m, centre
/// lateral position m, speed m/s, acceleration m/s^2).
type Sample = crate::resample::Sample;

/// Reads recording `prefix` into its carriageways (only those with vehicles).
pub fn read(prefix: &Path) -> Result<Vec<Carriageway>> {
    let rec = Recording::read(prefix)?;
    let vehicles = read_vehicles(prefix)?;
    let samples = read_samples(prefix, &rec, &vehicles)?;
    Ok([1u8, 2]
        .into_iter()
        .filter_map(|dir| carriageway(dir, &rec, &vehicles, &samples))
        .collect())
}

/// `XX_recordingMeta.csv`: the frame rate and both carriageways' markings in image axes.
struct Recording {
    frame_rate: f64,
    upper: Vec<f64>,
    lower: Vec<f64>,
}

impl Recording {
    fn read(prefix: &Path) -> Result<Recording> {
        let rec = Table::read(&file(prefix, "recordingMeta"))?;
        if rec.rows.is_empty() {
            return Err(bad(&rec.path, 2, "-", "no recording row".into()));
        }
        let frame_rate = rec.num(0, rec.col("frameRate")?)?;
        if frame_rate <= 0.0 {
            return Err(bad(&rec.path, 2, "frameRate", "must be positive".into()));
        }
        let markings = |name: &str| -> Result<Vec<f64>> {
            let c = rec.col(name)?;
            let m: Vec<f64> = rec.rows[0][c]
                .split(';')
                .map(|s| s.trim().parse::<f64>())
                .collect::<std::result::Result<_, _>>()
                .map_err(|e| bad(&rec.path, 2, name, e.to_string()))?;
            if m.len() < 2 || m.windows(2).any(|w| w[1] <= w[0]) {
                return Err(bad(
                    &rec.path,
                    2,
                    name,
                    "needs at least two increasing marking positions".into(),
                ));
            }
            Ok(m)
        };
        Ok(Recording {
            frame_rate,
            upper: markings("upperLaneMarkings")?,
            lower: markings("lowerLaneMarkings")?,
        })
    }

    /// Direction `dir`'s markings in our frame: from its left (median) edge, at 0.
    fn markings_m(&self, dir: u8) -> Vec<f64> {
        match dir {
            2 => self.lower.iter().map(|m| m - self.lower[0]).collect(),
            _ => {
                let outer = self.upper[self.upper.len() - 1];
                self.upper.iter().rev().map(|m| outer - m).collect()
            }
        }
    }
}

/// Each vehicle's (driving direction, NGSIM class), by id.
type Vehicles = BTreeMap<u64, (u8, u8)>;

/// `XX_tracksMeta.csv`: every vehicle's direction and class.
fn read_vehicles(prefix: &Path) -> Result<Vehicles> {
    let meta = Table::read(&file(prefix, "tracksMeta"))?;
    let (mid, mdir, mclass) = (
        meta.col("id")?,
        meta.col("drivingDirection")?,
        meta.col("class")?,
    );
    let mut vehicles = Vehicles::new();
    for r in 0..meta.rows.len() {
        let id = meta.num(r, mid)? as u64;
        let dir = meta.num(r, mdir)? as u8;
        if dir != 1 && dir != 2 {
            return Err(bad(
                &meta.path,
                r + 2,
                "drivingDirection",
                "must be 1 or 2".into(),
            ));
        }
        let class = match meta.rows[r][mclass].to_ascii_lowercase().as_str() {
            "truck" | "bus" => 3,
            "motorcycle" => 1,
            _ => 2,
        };
        vehicles.insert(id, (dir, class));
    }
    Ok(vehicles)
}

/// Each vehicle's samples in our frame, sorted by time, with its (length, width).
type Samples = BTreeMap<u64, (Vec<Sample>, f64, f64)>;

/// `XX_tracks.csv` in our frame: every row once, then turned into its direction's axes.
fn read_samples(prefix: &Path, rec: &Recording, vehicles: &Vehicles) -> Result<Samples> {
    let tr = Table::read(&file(prefix, "tracks"))?;
    let c = |n: &str| tr.col(n);
    let (cf, cid, cx, cy, cw, ch, cvx, cax) = (
        c("frame")?,
        c("id")?,
        c("x")?,
        c("y")?,
        c("width")?,
        c("height")?,
        c("xVelocity")?,
        c("xAcceleration")?,
    );
    // Each row once: (id, direction, t, x, y, width, height, xVelocity, xAcceleration).
    let mut parsed = Vec::with_capacity(tr.rows.len());
    for r in 0..tr.rows.len() {
        let id = tr.num(r, cid)? as u64;
        let (dir, _) = *vehicles.get(&id).ok_or_else(|| {
            bad(
                &tr.path,
                r + 2,
                "id",
                format!("vehicle {id} not in tracksMeta"),
            )
        })?;
        let t = (tr.num(r, cf)? - 1.0) / rec.frame_rate;
        let (x, y, w, h) = (
            tr.num(r, cx)?,
            tr.num(r, cy)?,
            tr.num(r, cw)?,
            tr.num(r, ch)?,
        );
        parsed.push((id, dir, t, x, y, w, h, tr.num(r, cvx)?, tr.num(r, cax)?));
    }
    // Direction 1 runs towards -x: its longitudinal position is measured back from the largest
    // x of the recording, so that it grows along the travel.
    let x_end = parsed
        .iter()
        .map(|p| p.3 + p.5)
        .fold(f64::NEG_INFINITY, f64::max);
    let (upper_outer, lower_inner) = (rec.upper[rec.upper.len() - 1], rec.lower[0]);
    let mut samples = Samples::new();
    for (id, dir, t, x, y, w, h, vx, ax) in parsed {
        let centre = y + h / 2.0;
        let s = match dir {
            2 => (t, x + w, centre - lower_inner, vx, ax),
            _ => (t, x_end - x, upper_outer - centre, -vx, -ax),
        };
        samples.entry(id).or_insert((Vec::new(), w, h)).0.push(s);
    }
    for (rows, _, _) in samples.values_mut() {
        rows.sort_by(|a, b| a.0.total_cmp(&b.0));
    }
    Ok(samples)
}

/// Direction `dir` as NGSIM tracks at 10 Hz, or `None` if no vehicle drives it.
fn carriageway(
    dir: u8,
    rec: &Recording,
    vehicles: &Vehicles,
    samples: &Samples,
) -> Option<Carriageway> {
    let markings_m = rec.markings_m(dir);
    let lane_of = |lat: f64| -> i64 {
        let inner = &markings_m[1..markings_m.len() - 1];
        1 + inner.iter().filter(|&&m| lat > m).count() as i64
    };
    let mut tracks = Vec::new();
    for (&id, (rows, length, width)) in samples {
        let (d, class) = vehicles[&id];
        if d != dir {
            continue;
        }
        let resampled: Vec<Record> = crate::resample::to_frames(rows, f64::INFINITY)
            .into_iter()
            .map(|(frame, s)| Record {
                vehicle: id,
                frame,
                x: s.2,
                y: s.1,
                length: *length,
                width: *width,
                class,
                speed: s.3,
                acceleration: s.4,
                lane: lane_of(s.2),
            })
            .collect();
        if !resampled.is_empty() {
            tracks.push(Track {
                vehicle: id,
                rows: resampled,
            });
        }
    }
    (!tracks.is_empty()).then_some(Carriageway {
        direction: dir,
        markings_m,
        tracks,
    })
}

/// Writes each carriageway of recording `prefix` as `<out>/<name>_dir<d>.csv` (NGSIM CSV) with
/// its `.road.json`; returns the trajectory files written.
pub fn convert(prefix: &Path, out: &Path) -> Result<Vec<PathBuf>> {
    let name = prefix
        .file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "highd".into());
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    let write = |path: PathBuf, text: String| -> Result<PathBuf> {
        std::fs::write(&path, text).map_err(|e| Error::io(&path, e))?;
        Ok(path)
    };
    let mut files = Vec::new();
    for cw in read(prefix)? {
        let stem = format!("{name}_dir{}", cw.direction);
        let csv = write(
            out.join(format!("{stem}.csv")),
            crate::ngsim::write_csv(&cw.tracks),
        )?;
        let road = serde_json::json!({
            "lane_markings_m": cw.markings_m,
            "source": format!(
                "highD recording {name}, driving direction {} (non-commercial licence: do not commit)",
                cw.direction
            ),
        });
        write(out.join(format!("{stem}.road.json")), road.to_string())?;
        files.push(csv);
    }
    Ok(files)
}
