//! The evaluation protocol: which cases the held-out events make and what every predictor is
//! given. Prepared data is read and checked against its summary, every frame labelled with the
//! same `areas` and `features` code the server runs (causal inputs, smoothed truths), SIMP run
//! over the frames under the calibration that did not see their fold, and the predictors
//! (ours, with per-fold calibrations) set up for the cases.

use crate::{FULL_HORIZON_STEPS, HORIZONS, PlannerBalance, Row, SplitFilter};
use rayon::prelude::*;
use scenecast_core::areas::{Agent, MotionModel, N_AREAS};
use scenecast_core::error::{Error, Result};
use scenecast_core::features::{self, N_SIMP_FEATURES};
use scenecast_core::models::ModelSet;
use scenecast_core::net::NetLoader;
use scenecast_core::out_of_distribution::TrainingRanges;
use scenecast_core::predictor::Predictor;
use scenecast_core::sampler::DT;
use scenecast_core::simp_calibration::{RawSimp, SimpCalibration};
use scenecast_core::spread_calibration::SpreadCalibration;
use scenecast_data::ekf::Estimators;
use scenecast_data::events::{self, Event, EventKind, Inputs, Labelled, Traffic};
use scenecast_data::prepare::{EventInfo, Split, Summary};
use scenecast_data::progress::Progress;
use scenecast_data::{ngsim, road};
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::sync::Arc;

/// One prediction start.
pub(crate) struct Case {
    /// Stem of its source file.
    pub(crate) source: String,
    pub(crate) row: Row,
    pub(crate) horizon: usize,
    pub(crate) steps: usize,
    pub(crate) lab: Labelled,
    /// P's (x, y, speed) at steps 1..=steps.
    pub(crate) truth_pred: Vec<[f64; 3]>,
    /// The reference's, when it is a real vehicle seen at every step.
    pub(crate) truth_ref: Option<Vec<[f64; 3]>>,
    /// P's (x, y) at steps 1..=[`FULL_HORIZON_STEPS`] whatever happens after the crossing, where
    /// its track has them.
    pub(crate) truth_full: Vec<Option<[f64; 2]>>,
}

/// An event's SIMP rows, and its cases with the index of their row.
pub(crate) type EventLabels = (Vec<SimpRow>, Vec<(usize, Case)>);

/// A SIMP row for the upper-module metrics.
pub(crate) struct SimpRow {
    /// Stem of the row's source file.
    pub(crate) source: String,
    pub(crate) features: [f32; N_SIMP_FEATURES],
    pub(crate) mask: [bool; N_AREAS],
    pub(crate) area: usize,
    pub(crate) y_s: f64,
    pub(crate) y_t: f64,
    pub(crate) lane_change: bool,
}

pub(crate) fn bad_data(path: &str, reason: String) -> Error {
    Error::Data {
        path: path.into(),
        line: 0,
        column: "-".into(),
        reason,
    }
}

/// Future states of a track at frames f+1..=f+n, or `None` if any is missing.
pub(crate) fn future(traffic: &Traffic, a: &Agent, f: i64, n: usize) -> Option<Vec<[f64; 3]>> {
    (1..=n as i64)
        .map(|k| events::agent_at(traffic, a, f, f + k).map(|s| [s.x, s.y, s.v]))
        .collect()
}

/// P's smoothed (x, y) at frames f+1..=f+n, each where the track has it.
fn future_each(traffic: &Traffic, a: &Agent, f: i64, n: usize) -> Vec<Option<[f64; 2]>> {
    (1..=n as i64)
        .map(|k| events::agent_at(traffic, a, f, f + k).map(|s| [s.x, s.y]))
        .collect()
}

/// The prepared data, labelled: one SIMP row per frame of every selected event, and the
/// prediction cases (shared by the evaluation and the calibration fit).
pub(crate) struct LabelledData {
    pub(crate) summary: Summary,
    pub(crate) event_counts: BTreeMap<String, u64>,
    pub(crate) simp_rows: Vec<SimpRow>,
    pub(crate) cases: Vec<Case>,
    /// Per case: the index of its frame's SIMP row, and of its event.
    pub(crate) case_row: Vec<usize>,
    pub(crate) case_event: Vec<usize>,
    /// The frame balance of the evaluated sources' traffic.
    pub(crate) planner_balance: PlannerBalance,
}

/// The stem of a source path (`dir/USA_US101-3_1_T-1.csv` -> `USA_US101-3_1_T-1`), which names
/// a window in a calibration's folds.
pub(crate) fn source_stem(path: &str) -> String {
    Path::new(path)
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| path.to_string())
}

/// Reads `prepared` (re-reading and checking its sources), labels every frame of the events
/// in `split` (and of `sources`, file stems, if given) and finds the prediction cases.
pub(crate) fn label_prepared(
    prepared: &Path,
    split: SplitFilter,
    sources: Option<&BTreeSet<String>>,
) -> Result<LabelledData> {
    let summary_path = prepared.join("summary.json");
    let summary = Summary::read(&summary_path)?;
    if summary.schema_version != features::SCHEMA_VERSION {
        return Err(bad_data(
            &summary_path.display().to_string(),
            format!(
                "prepared with feature schema {}, this build uses {}",
                summary.schema_version,
                features::SCHEMA_VERSION
            ),
        ));
    }
    let traffics = read_sources(&summary)?;
    let selected: Vec<(&EventInfo, Event)> = summary
        .events
        .iter()
        .filter(|e| match split {
            SplitFilter::Test => e.split == Split::Test,
            SplitFilter::Train => e.split == Split::Train,
            SplitFilter::All => true,
        })
        .filter(|e| sources.is_none_or(|s| s.contains(&source_stem(&e.source))))
        .map(|e| {
            let ev = Event {
                kind: e.kind,
                vehicle: e.vehicle,
                start: e.start,
                end: e.end,
            };
            (e, ev)
        })
        .collect();
    let planner_balance = planner_balance(&summary, &traffics, sources);
    let mut event_counts: BTreeMap<String, u64> = BTreeMap::new();
    for (e, _) in &selected {
        *event_counts.entry(e.kind.name().to_string()).or_default() += 1;
    }
    // Every frame is labelled once, in parallel over events: each is a SIMP row, and the
    // frames h before the event end are also the cases (which keep the index of their row,
    // for SIMP's output).
    let progress = Progress::new("label", selected.len() as u64);
    let labelled: Vec<EventLabels> = selected
        .par_iter()
        .map(|(e, ev)| {
            let labels = label_event(&traffics[&e.source], &e.source, ev);
            progress.inc(1);
            labels
        })
        .collect();
    progress.finish();
    let mut simp_rows = Vec::new();
    let mut cases = Vec::new();
    let mut case_row = Vec::new();
    let mut case_event = Vec::new();
    for (ei, (r, c)) in labelled.into_iter().enumerate() {
        let base = simp_rows.len();
        simp_rows.extend(r);
        case_event.extend(std::iter::repeat_n(ei, c.len()));
        for (ri, case) in c {
            case_row.push(base + ri);
            cases.push(case);
        }
    }
    tracing::info!(
        events = selected.len(),
        simp_rows = simp_rows.len(),
        cases = cases.len(),
        "labelled"
    );
    Ok(LabelledData {
        summary,
        event_counts,
        simp_rows,
        cases,
        case_row,
        case_event,
        planner_balance,
    })
}

/// Every vehicle-frame of the sources evaluated (`sources`, or all) and the lane changes
/// `prepare` counted in them, whatever the split: the balance is the traffic's, not the events'.
fn planner_balance(
    summary: &Summary,
    traffics: &BTreeMap<String, Traffic>,
    sources: Option<&BTreeSet<String>>,
) -> PlannerBalance {
    let (vehicle_frames, lane_changes) = summary
        .sources
        .iter()
        .filter(|s| sources.is_none_or(|chosen| chosen.contains(&source_stem(&s.path))))
        .fold((0, 0), |(frames, changes), s| {
            let tracks = traffics.get(&s.path).map_or(&[][..], |t| &t.tracks[..]);
            let n: usize = tracks.iter().map(|t| t.frames.len()).sum();
            (frames + n as u64, changes + s.lane_changes as u64)
        });
    PlannerBalance::new(vehicle_frames, lane_changes)
}

/// Every source, re-read and filtered as `prepare` did, checked against its hash.
fn read_sources(summary: &Summary) -> Result<BTreeMap<String, Traffic>> {
    let mut traffics = BTreeMap::new();
    for s in &summary.sources {
        let path = Path::new(&s.path);
        let road_path = road::beside(path);
        // The summary keeps each path as `prepare` was given it, so a relative one only
        // resolves from the directory `prepare` ran in: say so rather than a bare ENOENT.
        if let Some(missing) = [path, road_path.as_path()]
            .into_iter()
            .find(|p| !p.exists())
        {
            return Err(bad_data(
                &missing.display().to_string(),
                "the file `prepare` read is not there: run from the directory `prepare` ran in \
                 (relative paths are kept as given), or prepare the data again"
                    .into(),
            ));
        }
        if scenecast_data::prepare::sha256_file(path)? != s.sha256
            || scenecast_data::prepare::sha256_file(&road_path)? != s.road_sha256
        {
            return Err(bad_data(
                &s.path,
                "file differs from the one `prepare` read (SHA-256 mismatch)".into(),
            ));
        }
        let tracks = ngsim::read(path)?;
        let traffic = Traffic::new(road::read(&road_path)?, &tracks, &Estimators::default());
        traffics.insert(s.path.clone(), traffic);
    }
    Ok(traffics)
}

/// One event's frames as SIMP rows (causal inputs), and the frames that start a case at one
/// of the horizons, longest first, each with the index of its row.
fn label_event(traffic: &Traffic, source: &str, ev: &Event) -> EventLabels {
    let lane_change = ev.kind != EventKind::Keep;
    let horizons: &[f64] = if lane_change {
        &HORIZONS
    } else {
        &HORIZONS[..1]
    };
    let mut rows = Vec::new();
    let mut cases = Vec::new();
    for f in ev.start..ev.end {
        let Some(lab) = events::label(traffic, ev, f, Inputs::Causal) else {
            continue;
        };
        rows.push(SimpRow {
            source: source_stem(source),
            features: features::simp_features(&lab.scene.road, &lab.pred, &lab.neighbours),
            mask: std::array::from_fn(|a| lab.areas[a].exists),
            area: lab.area.index(),
            y_s: lab.y_s,
            y_t: lab.y_t,
            lane_change,
        });
        let steps = (ev.end - f) as usize;
        let Some(hi) = horizons
            .iter()
            .position(|h| (h / DT).round() as usize == steps)
        else {
            continue;
        };
        let Some(truth_pred) = future(traffic, &Agent::of(&lab.pred), f, steps) else {
            continue;
        };
        let truth_ref = if lab.reference.is_virtual() {
            None
        } else {
            future(traffic, &lab.reference, f, steps)
        };
        let row = match lab.area.model() {
            MotionModel::Yield => Row::Yield,
            MotionModel::Pass | MotionModel::PassNoTime => Row::Pass,
            MotionModel::Keep => Row::Keep,
        };
        let truth_full = future_each(traffic, &Agent::of(&lab.pred), f, FULL_HORIZON_STEPS);
        let case = Case {
            source: source_stem(source),
            row,
            horizon: hi,
            steps,
            lab,
            truth_pred,
            truth_ref,
            truth_full,
        };
        cases.push((rows.len() - 1, case));
    }
    // Longest horizon first, as the table reads.
    cases.sort_by_key(|c| c.1.horizon);
    (rows, cases)
}

/// Whether the models were trained on the train split of this data's sources, so that its test
/// split is held out; and whether on other sources as well. The split hashes each source's file
/// name with the vehicle id, so data whose every source (same file, same road, same split rule)
/// was among the models' training sources has its test split held out even if the models saw
/// other sources too.
pub(crate) fn trained_on(models: &ModelSet, summary: &Summary) -> (bool, bool) {
    let training = models.manifest.extra.get("training");
    let exactly = training
        .and_then(|t| t.pointer("/data/sha256"))
        .and_then(|v| v.as_str())
        == Some(summary.data_sha256.as_str());
    let trained_sources: Vec<(&str, &str)> = training
        .and_then(|t| t.pointer("/data/sources"))
        .and_then(|v| v.as_array())
        .map(|a| {
            a.iter()
                .filter_map(|s| Some((s.get("sha256")?.as_str()?, s.get("road_sha256")?.as_str()?)))
                .collect()
        })
        .unwrap_or_default();
    let same_split = training.and_then(|t| t.pointer("/data/split")) == Some(&summary.split);
    let these_sources = same_split
        && summary
            .sources
            .iter()
            .all(|s| trained_sources.contains(&(s.sha256.as_str(), s.road_sha256.as_str())));
    let on_this = exactly || these_sources;
    (on_this, on_this && !exactly)
}

/// Frames the service would flag out of distribution, and how often each feature was.
pub(crate) fn count_out_of_distribution(
    ranges: &TrainingRanges,
    rows: &[SimpRow],
) -> (u64, BTreeMap<String, u64>) {
    let mut per: BTreeMap<String, u64> = BTreeMap::new();
    let mut flagged = 0;
    for row in rows {
        let f = ranges.flag(&row.features);
        flagged += !f.is_empty() as u64;
        for x in f {
            *per.entry(x.feature).or_default() += 1;
        }
    }
    (flagged, per)
}

/// SIMP's raw output over many rows, in batches.
pub(crate) fn predict_raw_chunked(
    models: &ModelSet,
    feats: &[[f32; N_SIMP_FEATURES]],
) -> Result<Vec<RawSimp>> {
    let chunks: Vec<Result<Vec<RawSimp>>> = feats
        .par_chunks(2048)
        .map(|f| models.simp.predict_raw(f))
        .collect();
    let mut out = Vec::with_capacity(feats.len());
    for c in chunks {
        out.extend(c?);
    }
    Ok(out)
}

/// Which SIMP calibration each frame is evaluated with. On the data a calibration was fitted
/// on, each frame gets the calibration fitted without its fold (held out); on any other data,
/// the served calibration, as a user would get it.
pub(crate) struct CalibrationUse {
    pub(crate) served: SimpCalibration,
    pub(crate) folds: Vec<SimpCalibration>,
    /// Per SIMP row: its fold, or `None` for the served calibration.
    pub(crate) row_fold: Vec<Option<usize>>,
    /// For the report.
    pub(crate) description: String,
}

impl CalibrationUse {
    pub(crate) fn new(models: &ModelSet, summary: &Summary, rows: &[SimpRow]) -> Result<Self> {
        let served = models.simp.calibration().clone();
        let Some(spec) = &models.manifest.simp_calibration else {
            return Ok(CalibrationUse {
                served,
                folds: vec![],
                row_fold: vec![None; rows.len()],
                description: "none (the models carry no SIMP calibration)".into(),
            });
        };
        if spec.data_sha256 != summary.data_sha256 {
            return Ok(CalibrationUse {
                served,
                folds: vec![],
                row_fold: vec![None; rows.len()],
                description: format!(
                    "the served one, fitted on other data ({}); none of it was fitted here",
                    spec.fitted_on
                ),
            });
        }
        let mut row_fold = Vec::with_capacity(rows.len());
        for r in rows {
            let k = spec.fold_of(&r.source).ok_or_else(|| {
                bad_data(
                    &r.source,
                    "the SIMP calibration was fitted on this data, but this source is in none of \
                     its folds: it cannot be evaluated held out"
                        .into(),
                )
            })?;
            row_fold.push(Some(k));
        }
        Ok(CalibrationUse {
            served,
            folds: spec.folds.iter().map(|f| f.calibration.clone()).collect(),
            row_fold,
            description: format!(
                "held out: each window with the calibration fitted on the other {} folds ({})",
                spec.folds.len().saturating_sub(1),
                spec.fitted_on
            ),
        })
    }

    pub(crate) fn of(&self, fold: Option<usize>) -> &SimpCalibration {
        fold.map(|k| &self.folds[k]).unwrap_or(&self.served)
    }
}

/// Which decoders roll each case out. On the real data the decoders' real rows came from
/// (`decoder_folds`), every window gets the set trained without its fold, the same folds as
/// the calibration's; on any other data, the served decoders.
pub(crate) struct DecoderUse {
    /// Per fold (empty: the served decoders everywhere).
    pub(crate) folds: Vec<Arc<ModelSet>>,
    /// For the report.
    pub(crate) description: String,
}

impl DecoderUse {
    pub(crate) fn new(
        models: &ModelSet,
        summary: &Summary,
        calibration: &CalibrationUse,
        loader: &dyn NetLoader,
    ) -> Result<Self> {
        let served = |description: String| {
            Ok(DecoderUse {
                folds: vec![],
                description,
            })
        };
        let Some(spec) = &models.manifest.decoder_folds else {
            return served("the served ones (trained on simulated rows only)".into());
        };
        if spec.data_sha256 != summary.data_sha256 {
            return served(format!(
                "the served ones, trained with real rows of other data ({})",
                spec.fitted_on
            ));
        }
        // The cases know their fold through the calibration: both must use the same folds.
        let calibration_folds = models
            .manifest
            .simp_calibration
            .as_ref()
            .filter(|_| !calibration.folds.is_empty())
            .map(|c| c.folds.iter().map(|f| &f.sources).collect::<Vec<_>>());
        if calibration_folds != Some(spec.folds.iter().map(|f| &f.sources).collect()) {
            return Err(bad_data(
                "manifest.json",
                "the decoders were trained on folds of this data, but the SIMP calibration was \
                 not fitted on the same folds of it: the windows cannot be evaluated held out"
                    .into(),
            ));
        }
        Ok(DecoderUse {
            folds: models
                .decoder_fold_sets(loader)?
                .into_iter()
                .map(Arc::new)
                .collect(),
            description: format!(
                "held out: each window with the decoders trained without its fold ({})",
                spec.fitted_on
            ),
        })
    }

    /// The models a case of `fold` is rolled out with.
    pub(crate) fn of<'a>(
        &'a self,
        served: &'a Arc<ModelSet>,
        fold: Option<usize>,
    ) -> &'a Arc<ModelSet> {
        fold.and_then(|k| self.folds.get(k)).unwrap_or(served)
    }
}

/// Which spread calibration each case's samples get: on the data it was fitted on, each window
/// the fit made without its fold; elsewhere the served one.
pub(crate) struct SpreadUse {
    /// The served fit (none: the samples as drawn).
    pub(crate) served: Option<SpreadCalibration>,
    /// Per fold: its sources and the fit made without them (empty: the served fit everywhere).
    pub(crate) folds: Vec<(Vec<String>, SpreadCalibration)>,
    /// For the report.
    pub(crate) description: String,
}

impl SpreadUse {
    pub(crate) fn new(
        models: &ModelSet,
        summary: &Summary,
        calibration: &CalibrationUse,
    ) -> Result<Self> {
        let served = models.spread.clone();
        let Some(spec) = &models.manifest.spread_calibration else {
            return Ok(SpreadUse {
                served,
                folds: vec![],
                description: "none (the models carry no spread calibration: the samples as drawn)"
                    .into(),
            });
        };
        if spec.data_sha256 != summary.data_sha256 {
            return Ok(SpreadUse {
                served,
                folds: vec![],
                description: format!(
                    "the served one, fitted on other data ({}); none of it was fitted here",
                    spec.fitted_on
                ),
            });
        }
        // Fitted here as SIMP's calibration was: then by the same folds, or a window would be
        // held out from one fit and not the other.
        let simp_folds = models
            .manifest
            .simp_calibration
            .as_ref()
            .filter(|_| !calibration.folds.is_empty())
            .map(|c| c.folds.iter().map(|f| &f.sources).collect::<Vec<_>>());
        if simp_folds
            .is_some_and(|f| f != spec.folds.iter().map(|f| &f.sources).collect::<Vec<_>>())
        {
            return Err(bad_data(
                "manifest.json",
                "the spread and SIMP calibrations were both fitted on this data, but on different \
                 folds: the windows cannot be evaluated held out"
                    .into(),
            ));
        }
        Ok(SpreadUse {
            served,
            folds: spec
                .folds
                .iter()
                .map(|f| (f.sources.clone(), f.calibration.clone()))
                .collect(),
            description: format!(
                "held out: each window with the spread calibration fitted on the other {} folds ({})",
                spec.folds.len().saturating_sub(1),
                spec.fitted_on
            ),
        })
    }

    /// None at all: the samples as drawn, in every fold.
    pub(crate) fn none() -> SpreadUse {
        SpreadUse {
            served: None,
            folds: vec![],
            description: "none".into(),
        }
    }

    /// The fold of a source (a file stem) on the data the calibration was fitted on, else
    /// `None` (the served fit); a source of that data in no fold cannot be held out.
    pub(crate) fn fold_of(&self, stem: &str) -> Result<Option<usize>> {
        if self.folds.is_empty() {
            return Ok(None);
        }
        self.folds
            .iter()
            .position(|(sources, _)| sources.iter().any(|s| s == stem))
            .map(Some)
            .ok_or_else(|| {
                bad_data(
                    stem,
                    "the spread calibration was fitted on this data, but this source is in none \
                     of its folds: it cannot be evaluated held out"
                        .into(),
                )
            })
    }

    fn of(&self, fold: Option<usize>) -> Option<SpreadCalibration> {
        fold.and_then(|k| self.folds.get(k).map(|f| &f.1))
            .or(self.served.as_ref())
            .cloned()
    }
}

/// Which service a case is posted to: the fold of its decoders and SIMP calibration, and the
/// fold of its spread calibration (`None`: the served one).
pub(crate) type ServiceKey = (Option<usize>, Option<usize>);

/// The whole service under each calibration the evaluation applies (and each fold's decoders),
/// one per key the cases need.
pub(crate) struct Predictors {
    served: Predictor,
    by_key: BTreeMap<ServiceKey, Predictor>,
}

impl Predictors {
    pub(crate) fn new(
        models: &Arc<ModelSet>,
        calibration: &CalibrationUse,
        decoders: &DecoderUse,
        spread: &SpreadUse,
        keys: &[ServiceKey],
    ) -> Result<Self> {
        let service = |(fold, spread_fold): ServiceKey| {
            let set = decoders
                .of(models, fold)
                .with_simp_calibration(calibration.of(fold).clone())
                .with_spread_calibration(spread.of(spread_fold));
            Predictor::new(Arc::new(set), 2)
        };
        let mut by_key = BTreeMap::new();
        for &key in keys {
            if key != (None, None) && !by_key.contains_key(&key) {
                by_key.insert(key, service(key)?);
            }
        }
        Ok(Predictors {
            served: service((None, None))?,
            by_key,
        })
    }

    /// The service of a key (the served one for `(None, None)`).
    pub(crate) fn of(&self, key: ServiceKey) -> &Predictor {
        self.by_key.get(&key).unwrap_or(&self.served)
    }
}

/// Area frequencies of the training split the models were trained on, from their manifest.
pub(crate) fn training_prior(models: &ModelSet) -> Option<[f64; N_AREAS]> {
    let rows = models
        .manifest
        .extra
        .get("training")?
        .pointer("/data/simp_rows/train")?;
    let counts: [f64; N_AREAS] = std::array::from_fn(|a| {
        rows.get((a + 1).to_string())
            .and_then(|v| v.as_f64())
            .unwrap_or(0.0)
    });
    (counts.iter().sum::<f64>() > 0.0).then_some(counts)
}
