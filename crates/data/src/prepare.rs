//! `scenecast prepare`: NGSIM-format files in, training arrays out.
//!
//! Layout of the output directory (NumPy `.npy`, little-endian float32 / int64):
//! ```text
//! summary.json
//! simp/{train,test}/features.npy  [n, 38]   simp/{train,test}/mask.npy [n, 5] (0/1)
//! simp/{train,test}/area.npy      [n] int64 simp/{train,test}/y.npy    [n, 2] (y_s, y_t)
//! simp/{train,test}/event.npy     [n] int64 (event index in summary order)
//! cvae/<model>/{train,test}/cond.npy [n, C]   cvae/<model>/{train,test}/action.npy [n, 4]
//! cvae/<model>/{train,test}/event.npy [n] int64
//! cvae_paper/<model>/...                       the same on the paper's state (ablation)
//! ```
//! SIMP features come from the estimate `--inputs` names (forward filter by default, as the
//! service gets them); CVAE rows always from the smoothed tracks (`events::event_rows`).
//! The split puts every vehicle — and so every event — on one side: a vehicle goes to test when
//! a hash of (source file name, vehicle id) falls under the test fraction. The file name, not
//! its path, so the same files give the same split wherever they are stored. With `ids_global` the source is
//! left out of the key, for data sets whose windows share vehicle ids (the real US-101 windows).

use crate::ekf::Estimators;
use crate::events::{self, Event, EventKind, EventRows, Inputs, Traffic};
use crate::{ngsim, road};
use scenecast_core::areas::{MotionModel, N_AREAS};
use scenecast_core::error::{Error, Result};
use scenecast_core::features::{self, N_SIMP_FEATURES, SCHEMA_VERSION, SIMP_FEATURES, StateLayout};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::progress::Progress;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Options of `prepare`.
#[derive(Debug, Clone)]
pub struct PrepareOptions {
    /// Share of vehicles in the test split.
    pub test_fraction: f64,
    /// Salt of the split hash.
    pub split_seed: u64,
    /// Vehicle ids are the same vehicle across files.
    pub ids_global: bool,
    /// EKF settings.
    pub ekf: Estimators,
    /// Which estimate the SIMP features come from.
    pub inputs: Inputs,
}

impl Default for PrepareOptions {
    fn default() -> Self {
        PrepareOptions {
            test_fraction: 0.2,
            split_seed: 0,
            ids_global: false,
            ekf: Estimators::default(),
            inputs: Inputs::default(),
        }
    }
}

/// Writes a `.npy` (format 1.0) of float32 or int64 data.
pub fn write_npy<T: NpyElem>(path: &Path, shape: &[usize], data: &[T]) -> Result<()> {
    let shape_txt = match shape {
        [n] => format!("({n},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(|d| d.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let mut header = format!(
        "{{'descr': '{}', 'fortran_order': False, 'shape': {shape_txt}, }}",
        T::DESCR
    );
    let total = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - total % 64) % 64));
    header.push('\n');
    let mut bytes = Vec::with_capacity(10 + header.len() + data.len() * 8);
    bytes.extend_from_slice(b"\x93NUMPY\x01\x00");
    bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
    bytes.extend_from_slice(header.as_bytes());
    for v in data {
        v.put(&mut bytes);
    }
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    std::fs::write(path, bytes).map_err(|e| Error::io(path, e))
}

/// Element types `write_npy` knows.
pub trait NpyElem {
    /// NumPy type string.
    const DESCR: &'static str;
    /// Appends the little-endian bytes.
    fn put(&self, out: &mut Vec<u8>);
}
impl NpyElem for f32 {
    const DESCR: &'static str = "<f4";
    fn put(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.to_le_bytes());
    }
}
impl NpyElem for i64 {
    const DESCR: &'static str = "<i8";
    fn put(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.to_le_bytes());
    }
}

/// Which split a vehicle of the file `source` belongs to.
pub fn is_test(source: &Path, vehicle: u64, opts: &PrepareOptions) -> bool {
    let mut h = Sha256::new();
    h.update(opts.split_seed.to_le_bytes());
    if !opts.ids_global {
        let name = source.file_name().unwrap_or(source.as_os_str());
        h.update(name.as_encoded_bytes());
    }
    h.update(vehicle.to_le_bytes());
    let d = h.finalize();
    let u = u64::from_le_bytes([d[0], d[1], d[2], d[3], d[4], d[5], d[6], d[7]]) as f64
        / u64::MAX as f64;
    u < opts.test_fraction
}

/// The part of the data an event belongs to (by its vehicle).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Split {
    /// Training rows.
    Train,
    /// Held out.
    Test,
}

impl Split {
    /// Both, in the order the arrays are written.
    pub const ALL: [Split; 2] = [Split::Train, Split::Test];

    /// The directory and summary name (`train`, `test`).
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Test => "test",
        }
    }
}

/// One event in the summary.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EventInfo {
    /// Source file (as given).
    pub source: String,
    /// Lane change left or right, or keep.
    pub kind: EventKind,
    /// Vehicle id.
    pub vehicle: u64,
    /// First prediction frame.
    pub start: i64,
    /// Crossing (or keep end) frame.
    pub end: i64,
    /// Train or test.
    pub split: Split,
    /// SIMP rows it produced.
    pub rows: usize,
}

/// Per-source facts.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SourceInfo {
    /// Path as given.
    pub path: String,
    /// SHA-256 of the trajectory file.
    pub sha256: String,
    /// SHA-256 of its road file.
    pub road_sha256: String,
    /// Vehicle tracks.
    pub vehicles: usize,
    /// Lane changes by the crossing rule on smoothed positions.
    pub lane_changes: usize,
    /// Lane changes by the file's own `Lane_ID` (new and old lane each held >= 1 s).
    pub lane_changes_by_lane_id: usize,
}

/// `summary.json`: written by `prepare`, read by the evaluation (and the trainer, in Python).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Summary {
    /// Feature schema version.
    pub schema_version: u32,
    /// SIMP feature names.
    pub feature_names: Vec<String>,
    /// Condition names per motion model (the served, lateral layout).
    pub condition_names: BTreeMap<String, Vec<String>>,
    /// Condition names per motion model on the paper's state (`cvae_paper/`).
    #[serde(default)]
    pub paper_condition_names: BTreeMap<String, Vec<String>>,
    /// Which estimate the SIMP features came from.
    pub inputs: Inputs,
    /// Sources.
    pub sources: Vec<SourceInfo>,
    /// How the split was made.
    #[serde(default)]
    pub split: serde_json::Value,
    /// SIMP rows per split and area (1..=5).
    pub simp_rows: BTreeMap<String, BTreeMap<String, usize>>,
    /// CVAE rows per split and motion model.
    pub cvae_rows: BTreeMap<String, BTreeMap<String, usize>>,
    /// Events per split and kind.
    pub event_counts: BTreeMap<String, BTreeMap<String, usize>>,
    /// Vehicles per split.
    pub vehicles: BTreeMap<String, usize>,
    /// Hash of all arrays written (for the model manifest).
    pub data_sha256: String,
    /// Every event.
    pub events: Vec<EventInfo>,
}

impl Summary {
    /// Reads `summary.json` of a prepared directory.
    pub fn read(path: &Path) -> Result<Summary> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        serde_json::from_str(&text).map_err(|e| Error::json(path, &e))
    }
}

/// SHA-256 of a file's bytes, in hex (the sources' fingerprints in `summary.json`).
pub fn sha256_file(path: &Path) -> Result<String> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    Ok(hex(&Sha256::digest(&bytes)))
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

/// Lane changes by a file's own lane column, with the rule of the real data's README: runs
/// shorter than 1 s removed first, then changes whose old and new lane are each held >= 1 s.
pub fn lane_changes_by_lane_id(tracks: &[ngsim::Track]) -> usize {
    let hold = events::HOLD_FRAMES;
    tracks
        .iter()
        .map(|t| {
            let mut runs: Vec<(i64, usize)> = Vec::new();
            for r in &t.rows {
                match runs.last_mut() {
                    Some((l, n)) if *l == r.lane => *n += 1,
                    _ => runs.push((r.lane, 1)),
                }
            }
            let mut kept: Vec<(i64, usize)> = Vec::new();
            for r in runs.into_iter().filter(|r| r.1 >= hold) {
                match kept.last_mut() {
                    Some((l, n)) if *l == r.0 => *n += r.1,
                    _ => kept.push(r),
                }
            }
            kept.len().saturating_sub(1)
        })
        .sum()
}

/// CVAE arrays of one motion model: conditions, actions, event ids (row-major, flat).
#[derive(Default, Clone)]
struct CvaeArrays {
    cond: Vec<f32>,
    action: Vec<f32>,
    event: Vec<i64>,
}

/// One split's arrays, as they are gathered.
#[derive(Default)]
struct SplitArrays {
    features: Vec<f32>,
    mask: Vec<f32>,
    area: Vec<i64>,
    y: Vec<f32>,
    event: Vec<i64>,
    cvae: BTreeMap<(StateLayout, MotionModel), CvaeArrays>,
}

/// The (layout, model) pairs written: every model on the lateral state, and the paper's state
/// for yield, pass and keep.
fn cvae_sets() -> impl Iterator<Item = (StateLayout, MotionModel)> {
    MotionModel::ALL
        .into_iter()
        .map(|m| (StateLayout::Lateral, m))
        .chain(
            [MotionModel::Yield, MotionModel::Pass, MotionModel::Keep]
                .into_iter()
                .map(|m| (StateLayout::Paper, m)),
        )
}

/// Directory of a layout's CVAE arrays.
fn cvae_dir(layout: StateLayout) -> &'static str {
    match layout {
        StateLayout::Lateral => "cvae",
        StateLayout::Paper => "cvae_paper",
    }
}

/// Runs `prepare` over `inputs` (trajectory files; road files beside them unless `road` is
/// given) and writes everything into `out`.
pub fn prepare(
    inputs: &[PathBuf],
    road_override: Option<&Path>,
    out: &Path,
    opts: &PrepareOptions,
) -> Result<Summary> {
    if inputs.is_empty() {
        return Err(Error::Data {
            path: "-".into(),
            line: 0,
            column: "-".into(),
            reason: "no input files".into(),
        });
    }
    let mut g = Gathered::default();
    // Progress in input bytes: each file counts its size, spread over its events.
    let sizes: Vec<u64> = inputs
        .iter()
        .map(|p| std::fs::metadata(p).map(|m| m.len()).unwrap_or(0))
        .collect();
    let progress = Progress::bytes("prepare", sizes.iter().sum());
    let mut done = 0;
    for (input, &size) in inputs.iter().zip(&sizes) {
        progress.set_file(input);
        g.add_source(input, road_override, opts, &|f| {
            progress.set_position(done + (size as f64 * f).round() as u64)
        })?;
        done += size;
        progress.set_position(done);
    }
    progress.finish();
    let mut hasher = Sha256::new();
    let mut simp_rows = BTreeMap::new();
    let mut cvae_rows = BTreeMap::new();
    for split in Split::ALL {
        let sp = g.splits.remove(&split).unwrap_or_default();
        let (per_area, per_model) = write_split(out, split, &sp, &mut hasher)?;
        simp_rows.insert(split.name().to_string(), per_area);
        cvae_rows.insert(split.name().to_string(), per_model);
    }
    let summary = summarise(g, opts, simp_rows, cvae_rows, hex(&hasher.finalize()));
    let text = serde_json::to_string_pretty(&summary).map_err(|e| Error::Model(e.to_string()))?;
    let p = out.join("summary.json");
    std::fs::write(&p, text).map_err(|e| Error::io(&p, e))?;
    Ok(summary)
}

/// What the sources gave, before anything is written.
#[derive(Default)]
struct Gathered {
    splits: BTreeMap<Split, SplitArrays>,
    sources: Vec<SourceInfo>,
    events: Vec<EventInfo>,
    /// Per split, the vehicles (source key, id) it holds.
    vehicles: BTreeMap<Split, BTreeSet<(String, u64)>>,
}

impl Gathered {
    /// Reads, filters and labels one source; every event's rows go to its vehicle's split.
    fn add_source(
        &mut self,
        input: &Path,
        road_override: Option<&Path>,
        opts: &PrepareOptions,
        progress: &dyn Fn(f64),
    ) -> Result<()> {
        let road_path = road_override
            .map(Path::to_path_buf)
            .unwrap_or_else(|| road::beside(input));
        let road = road::read(&road_path)?;
        let tracks = ngsim::read(input)?;
        let traffic = Traffic::new(road, &tracks, &opts.ekf);
        let src = input.display().to_string();
        let evs = events::events(&traffic);
        // Reading and filtering take about half of a file's time, its events the rest.
        progress(0.5);
        for (i, ev) in evs.iter().enumerate() {
            progress(0.5 + 0.5 * i as f64 / evs.len() as f64);
            let split = if is_test(input, ev.vehicle, opts) {
                Split::Test
            } else {
                Split::Train
            };
            let key = if opts.ids_global {
                String::new()
            } else {
                src.clone()
            };
            self.vehicles
                .entry(split)
                .or_default()
                .insert((key, ev.vehicle));
            self.add_event(&traffic, &src, ev, split, opts);
        }
        self.sources.push(SourceInfo {
            path: src,
            sha256: sha256_file(input)?,
            road_sha256: sha256_file(&road_path)?,
            vehicles: tracks.len(),
            lane_changes: evs.iter().filter(|e| e.kind != EventKind::Keep).count(),
            lane_changes_by_lane_id: lane_changes_by_lane_id(&tracks),
        });
        Ok(())
    }

    /// One event's SIMP and CVAE rows, appended to its split's arrays.
    fn add_event(
        &mut self,
        traffic: &Traffic,
        src: &str,
        ev: &Event,
        split: Split,
        opts: &PrepareOptions,
    ) {
        let EventRows { simp, cvae } = events::event_rows(traffic, ev, opts.inputs);
        let sp = self.splits.entry(split).or_default();
        let id = self.events.len() as i64;
        for r in &simp {
            sp.features.extend_from_slice(&r.features);
            sp.mask.extend(r.mask.iter().map(|&m| m as u8 as f32));
            sp.area.push(r.area as i64);
            sp.y.extend_from_slice(&[r.y_s, r.y_t]);
            sp.event.push(id);
        }
        for c in &cvae {
            let e = sp.cvae.entry((c.layout, c.model)).or_default();
            e.cond.extend_from_slice(&c.cond);
            e.action.extend_from_slice(&c.action);
            e.event.push(id);
        }
        self.events.push(EventInfo {
            source: src.to_string(),
            kind: ev.kind,
            vehicle: ev.vehicle,
            start: ev.start,
            end: ev.end,
            split,
            rows: simp.len(),
        });
    }
}

/// SIMP rows per area and CVAE rows per motion model of one split.
type RowCounts = (BTreeMap<String, usize>, BTreeMap<String, usize>);

/// Writes one split's arrays (feeding what the data hash covers to `hasher`) and counts them.
fn write_split(
    out: &Path,
    split: Split,
    sp: &SplitArrays,
    hasher: &mut Sha256,
) -> Result<RowCounts> {
    let name = split.name();
    let n = sp.area.len();
    let dir = out.join("simp").join(name);
    write_npy(
        &dir.join("features.npy"),
        &[n, N_SIMP_FEATURES],
        &sp.features,
    )?;
    write_npy(&dir.join("mask.npy"), &[n, N_AREAS], &sp.mask)?;
    write_npy(&dir.join("area.npy"), &[n], &sp.area)?;
    write_npy(&dir.join("y.npy"), &[n, 2], &sp.y)?;
    write_npy(&dir.join("event.npy"), &[n], &sp.event)?;
    for v in &sp.features {
        hasher.update(v.to_le_bytes());
    }
    for v in &sp.y {
        hasher.update(v.to_le_bytes());
    }
    let per_area = (0..N_AREAS)
        .map(|a| {
            let rows = sp.area.iter().filter(|&&x| x == a as i64).count();
            ((a + 1).to_string(), rows)
        })
        .collect();
    let mut per_model = BTreeMap::new();
    for (layout, m) in cvae_sets() {
        let empty = CvaeArrays::default();
        let arrays = sp.cvae.get(&(layout, m)).unwrap_or(&empty);
        let c = features::condition_len(m, layout);
        let rows = arrays.action.len() / 4;
        let d = out.join(cvae_dir(layout)).join(m.name()).join(name);
        write_npy(&d.join("cond.npy"), &[rows, c], &arrays.cond)?;
        write_npy(&d.join("action.npy"), &[rows, 4], &arrays.action)?;
        write_npy(&d.join("event.npy"), &[rows], &arrays.event)?;
        for v in arrays.cond.iter().chain(&arrays.action) {
            hasher.update(v.to_le_bytes());
        }
        if layout == StateLayout::Lateral {
            per_model.insert(m.name().to_string(), rows);
        }
    }
    Ok((per_area, per_model))
}

/// `summary.json` of what was gathered and written.
fn summarise(
    g: Gathered,
    opts: &PrepareOptions,
    simp_rows: BTreeMap<String, BTreeMap<String, usize>>,
    cvae_rows: BTreeMap<String, BTreeMap<String, usize>>,
    data_sha256: String,
) -> Summary {
    let mut event_counts: BTreeMap<String, BTreeMap<String, usize>> = BTreeMap::new();
    for e in &g.events {
        *event_counts
            .entry(e.split.name().to_string())
            .or_default()
            .entry(e.kind.name().to_string())
            .or_default() += 1;
    }
    let names = |layout: StateLayout| {
        cvae_sets()
            .filter(|(l, _)| *l == layout)
            .map(|(l, m)| (m.name().to_string(), features::condition_names(m, l)))
            .collect()
    };
    Summary {
        schema_version: SCHEMA_VERSION,
        feature_names: SIMP_FEATURES.clone(),
        condition_names: names(StateLayout::Lateral),
        paper_condition_names: names(StateLayout::Paper),
        inputs: opts.inputs,
        sources: g.sources,
        split: serde_json::json!({
            "rule": if opts.ids_global { "sha256(seed, vehicle id) < test_fraction" } else { "sha256(seed, source file name, vehicle id) < test_fraction" },
            "test_fraction": opts.test_fraction,
            "seed": opts.split_seed,
        }),
        simp_rows,
        cvae_rows,
        event_counts,
        vehicles: g
            .vehicles
            .iter()
            .map(|(k, v)| (k.name().to_string(), v.len()))
            .collect(),
        data_sha256,
        events: g.events,
    }
}
