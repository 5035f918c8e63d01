//! `scenecast calibrate`: fits SIMP's post-hoc calibration (`simp_calibration`) on labelled real
//! data, k-fold over disjoint window groups, and measures it on the held-out folds.
//!
//! Windows that share vehicles must stay in one fold, or a fold's "held-out" frames would show
//! the fit the same vehicles; the folds file lists them (training/folds/us101.json for the
//! US-101 windows, from the groups of the data's README).

use super::{LabelledData, SimpMetrics, SimpRow, SplitFilter, label_prepared, simp_metrics};
use rayon::prelude::*;
use scenecast_core::error::{Error, Result};
use scenecast_core::manifest::CalibrationSpec;
use scenecast_core::models::ModelSet;
use scenecast_core::sampler::SamplerOptions;
use scenecast_core::simp::SimpOutput;
use scenecast_core::simp_calibration::{self, FitRow, SimpCalibration};
use scenecast_data::progress::Progress;
use serde::Deserialize;
use std::collections::BTreeSet;
use std::path::Path;

/// A folds file: every fold a list of source file stems.
#[derive(Debug, Clone, Deserialize)]
pub struct Folds {
    /// Where the grouping comes from.
    #[serde(default)]
    pub note: String,
    /// The folds.
    pub folds: Vec<Vec<String>>,
}

impl Folds {
    /// Reads and checks a folds file: at least two non-empty folds, no source twice.
    pub fn read(path: &Path) -> Result<Folds> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let bad = |reason: String| Error::Data {
            path: path.display().to_string(),
            line: 0,
            column: "-".into(),
            reason,
        };
        let folds: Folds = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
        if folds.folds.len() < 2 || folds.folds.iter().any(|f| f.is_empty()) {
            return Err(bad("need at least two folds, none empty".into()));
        }
        let mut seen = BTreeSet::new();
        for s in folds.folds.iter().flatten() {
            if !seen.insert(s.as_str()) {
                return Err(bad(format!("source `{s}` is in two folds")));
            }
        }
        Ok(folds)
    }

    pub(crate) fn fold_of(&self, stem: &str) -> Option<usize> {
        self.folds.iter().position(|f| f.iter().any(|s| s == stem))
    }

    /// The fold of every row's source; a source in no fold is an error.
    fn of_rows(&self, rows: &[SimpRow]) -> Result<Vec<usize>> {
        rows.iter()
            .map(|r| {
                self.fold_of(&r.source).ok_or_else(|| Error::Data {
                    path: r.source.clone(),
                    line: 0,
                    column: "-".into(),
                    reason: "source is in no fold of the folds file".into(),
                })
            })
            .collect()
    }
}

/// What a calibration run measured, on the held-out folds.
#[derive(Debug, Clone)]
pub struct CalibrationRun {
    /// The manifest entry: the served fit and one fit per fold.
    pub spec: CalibrationSpec<SimpCalibration>,
    /// SIMP uncalibrated, every frame.
    pub raw: SimpMetrics,
    /// SIMP with each frame's held-out calibration.
    pub held_out: SimpMetrics,
    /// Frames per fold.
    pub fold_rows: Vec<usize>,
}

/// Labels every event of `prepared`, fits one calibration per fold on the other folds and one
/// on everything (with the linear feature term if `linear`), and scores the held-out fits.
pub fn calibrate(
    prepared: &Path,
    models: &ModelSet,
    folds: &Folds,
    linear: bool,
) -> Result<CalibrationRun> {
    let LabelledData {
        summary, simp_rows, ..
    } = label_prepared(prepared, SplitFilter::All, None)?;
    let row_fold = folds.of_rows(&simp_rows)?;
    let feats: Vec<_> = simp_rows.iter().map(|r| r.features).collect();
    let raw = super::predict_raw_chunked(models, &feats)?;
    let fit_rows: Vec<FitRow> = simp_rows
        .iter()
        .zip(raw)
        .map(|(r, raw)| FitRow {
            raw,
            mask: r.mask,
            area: r.area,
            y_s: r.y_s,
            y_t: r.y_t,
        })
        .collect();
    let k = folds.folds.len();
    let fits = fit_per_fold(&fit_rows, &row_fold, k, linear);
    let fold_rows: Vec<usize> = (0..k)
        .map(|f| row_fold.iter().filter(|&&x| x == f).count())
        .collect();
    // SIMP's metrics with fold f's frames under calibration `per_fold[f]`.
    let score = |per_fold: &[&SimpCalibration]| -> SimpMetrics {
        let outs: Vec<SimpOutput> = fit_rows
            .iter()
            .zip(&row_fold)
            .map(|(r, &f)| per_fold[f].apply(r.raw.clone(), &r.mask))
            .collect();
        simp_metrics(&simp_rows, &outs, None, &SamplerOptions::default())
    };
    let identity = SimpCalibration::default();
    let raw_metrics = score(&vec![&identity; k]);
    let held_out = score(&fits[..k].iter().collect::<Vec<_>>());
    let sources: BTreeSet<&str> = simp_rows
        .iter()
        .map(|r: &SimpRow| r.source.as_str())
        .collect();
    let spec = CalibrationSpec::from_fits(
        fitted_on(
            prepared,
            sources.len(),
            simp_rows.len(),
            folds,
            linear,
            &fits[k],
        ),
        summary.data_sha256,
        &folds.folds,
        fits[..k].to_vec(),
        fits[k].clone(),
    );
    Ok(CalibrationRun {
        spec,
        raw: raw_metrics,
        held_out,
        fold_rows,
    })
}

/// One calibration per held-out fold, then (last) the served one fitted on every fold.
fn fit_per_fold(
    fit_rows: &[FitRow],
    row_fold: &[usize],
    k: usize,
    linear: bool,
) -> Vec<SimpCalibration> {
    let progress = Progress::new("calibrate", k as u64 + 1);
    let fits = (0..=k)
        .into_par_iter()
        .map(|held| {
            // held == k: every fold (the served fit).
            let train: Vec<&FitRow> = fit_rows
                .iter()
                .zip(row_fold)
                .filter(|(_, f)| **f != held)
                .map(|(r, _)| r)
                .collect();
            let fit = simp_calibration::fit(&train, linear);
            progress.inc(1);
            fit
        })
        .collect();
    progress.finish();
    fits
}

/// The manifest's account of what the served calibration was fitted on.
fn fitted_on(
    prepared: &Path,
    sources: usize,
    frames: usize,
    folds: &Folds,
    linear: bool,
    served: &SimpCalibration,
) -> String {
    format!(
        "{}: {sources} sources, {frames} frames, {}-fold over disjoint window groups{}{}{}",
        prepared.display(),
        folds.folds.len(),
        if folds.note.is_empty() {
            String::new()
        } else {
            format!(" ({})", folds.note)
        },
        if linear {
            "; temperature, biases and linear feature term"
        } else {
            "; temperature and biases only"
        },
        served.speed_support.map_or(String::new(), |s| format!(
            "; applied in full at {:.1}-{:.1} m/s, fading to none at {:.1} and {:.1} m/s",
            s.full_from, s.full_to, s.min, s.max
        ))
    )
}

/// A short Markdown table of the run: uncalibrated against held-out calibrated SIMP.
pub fn summary_table(run: &CalibrationRun) -> String {
    let line = |name: &str, m: &SimpMetrics| {
        let keep = scenecast_core::areas::Area::Keep.index();
        format!(
            "| {name} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {} | {:.3} |\n",
            m.accuracy,
            m.brier,
            m.ece,
            m.late_top_share().unwrap_or(0.0),
            m.late_sampled_share().unwrap_or(0.0),
            m.ttlc_recent
                .rmse()
                .map_or("-".into(), |v| format!("{v:.2}")),
            m.truth_passes_final_check[keep] as f64 / m.rows_per_area[keep].max(1) as f64,
        )
    };
    let m = &run.raw;
    let mut s = String::from(
        "| SIMP | area accuracy | Brier | ECE | top area right, last 1.5 s | true area sampled, \
         last 1.5 s | TTLC RMSE, last 3 s (s) | keep truth passes final check |\n\
         |---|---|---|---|---|---|---|---|\n",
    );
    s += &line("uncalibrated", m);
    s += &line("calibrated, held-out folds", &run.held_out);
    s += &format!(
        "| always keep | {:.3} | {:.3} | - | 0 | 0 | - | - |\n",
        m.keep_accuracy, m.keep_brier
    );
    s
}
