//! `scenecast calibrate`, the spread part: fits the samples' spread calibration
//! (`core::spread_calibration`) on prepared real data, k-fold over the same disjoint window
//! groups as SIMP's calibration, and measures it on the held-out folds.
//!
//! Every full-horizon case is posted once, as the evaluation posts it, to the service of its
//! fold (that fold's decoders and SIMP calibration, the samples as drawn); then, per axis and
//! knot time, the (scale, width) of a grid that gives the lowest mean CRPS of the calibrated
//! mixture on the other folds' cases is the fold's fit, and the one on every case is served.
//! The offsets use the draws the service will use, so a fit scores exactly what it serves.

use crate::full_horizon::{Paths, area_samples, request_of};
use crate::metrics::{crps_sorted, quantile_sorted};
use crate::protocol::{Case, LabelledData, label_prepared};
use crate::{EvalOptions, SplitFilter, calibrate::Folds};
use rayon::prelude::*;
use scenecast_core::api::RequestLimits;
use scenecast_core::areas::N_AREAS;
use scenecast_core::error::{Error, Result};
use scenecast_core::manifest::CalibrationSpec;
use scenecast_core::models::ModelSet;
use scenecast_core::net::NetLoader;
use scenecast_core::predictor::Predictor;
use scenecast_core::sampler::{self, DT};
use scenecast_core::simp_calibration::SimpCalibration;
use scenecast_core::spread_calibration::{KNOTS_S, Knot, SpreadCalibration};
use scenecast_data::progress::Progress;
use std::path::Path;
use std::sync::Arc;

/// Factors on the deviations from each area's mean tried per knot.
const SCALES: [f64; 10] = [1.0, 1.25, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0, 8.0];
/// Widths of the whole-trajectory offset tried laterally (m).
const LATERAL_SIGMAS: [f64; 13] = [
    0.0, 0.025, 0.05, 0.075, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5, 0.6, 0.8,
];
/// ... and longitudinally (m).
const LONGITUDINAL_SIGMAS: [f64; 13] = [
    0.0, 0.05, 0.1, 0.2, 0.3, 0.4, 0.6, 0.8, 1.2, 1.6, 2.4, 3.2, 4.8,
];

/// One case at one knot on one axis: each area's samples (their mean, the values and the
/// offsets' draws) and the truth.
struct AtKnot {
    areas: Vec<(f64, Vec<(f64, f64)>)>,
    truth: f64,
}

impl AtKnot {
    /// The calibrated mixture's CRPS and whether its central 90 % interval holds the truth.
    fn score(&self, k: Knot) -> (f64, bool) {
        let mut xs: Vec<f64> = self
            .areas
            .iter()
            .flat_map(|(m, vals)| {
                vals.iter()
                    .map(move |(v, z)| m + k.scale * (v - m) + z * k.sigma)
            })
            .collect();
        xs.sort_by(f64::total_cmp);
        let (lo, hi) = (quantile_sorted(&xs, 0.05), quantile_sorted(&xs, 0.95));
        (
            crps_sorted(&xs, self.truth),
            lo <= self.truth && self.truth <= hi,
        )
    }
}

/// One case: its fold and, per knot and axis, what the fit scores (`None`: no truth then).
struct FitCase {
    fold: usize,
    knots: Vec<[Option<AtKnot>; 2]>,
}

/// Mean CRPS (m) and 90 % interval coverage of a mixture over cases.
pub type Scores = (f64, f64);

/// What a spread calibration run measured on the held-out folds.
#[derive(Debug, Clone)]
pub struct SpreadRun {
    /// The manifest entry: the served fit and one fit per fold.
    pub spec: CalibrationSpec<SpreadCalibration>,
    /// Per knot and axis: the samples as drawn, and with each case's held-out fit.
    pub held_out: Vec<[(Scores, Scores); 2]>,
    /// Cases scored.
    pub cases: usize,
}

/// Posts every case of `prepared` to its fold's service (the decoders of `models`' decoder
/// folds where the manifest has them for this data; SIMP under `simp`'s fold calibration, fitted
/// on the same folds, or else the served one) and fits the spread calibration per fold and on
/// everything.
pub fn calibrate(
    prepared: &Path,
    models: &Arc<ModelSet>,
    loader: &dyn NetLoader,
    folds: &Folds,
    simp: Option<&CalibrationSpec<SimpCalibration>>,
) -> Result<SpreadRun> {
    let LabelledData { summary, cases, .. } = label_prepared(prepared, SplitFilter::All, None)?;
    let k = folds.folds.len();
    let decoder_sets = match &models.manifest.decoder_folds {
        Some(d) if d.data_sha256 == summary.data_sha256 => models.decoder_fold_sets(loader)?,
        _ => vec![],
    };
    let predictors: Vec<Predictor> = (0..k)
        .map(|f| {
            let base = decoder_sets.get(f).unwrap_or(models);
            let simp_fold = simp.and_then(|s| s.folds.get(f)).map_or_else(
                || models.simp.calibration().clone(),
                |c| c.calibration.clone(),
            );
            let set = base
                .with_simp_calibration(simp_fold)
                .with_spread_calibration(None);
            Predictor::new(Arc::new(set), 2)
        })
        .collect::<Result<_>>()?;
    let fit_cases = collect(&cases, folds, &predictors)?;
    let fits: Vec<SpreadCalibration> = (0..=k)
        .into_par_iter()
        .map(|held| fit(fit_cases.iter().filter(|c| c.fold != held)))
        .collect();
    let held_out = (0..KNOTS_S.len())
        .map(|ki| {
            std::array::from_fn(|axis| {
                let (mut raw, mut cal, mut n) = ((0.0, 0.0), (0.0, 0.0), 0.0);
                for c in &fit_cases {
                    let Some(at) = &c.knots[ki][axis] else {
                        continue;
                    };
                    let fitted = if axis == 0 {
                        fits[c.fold].lateral[ki]
                    } else {
                        fits[c.fold].longitudinal[ki]
                    };
                    let (r, rc) = at.score(Knot::IDENTITY);
                    let (f, fc) = at.score(fitted);
                    raw = (raw.0 + r, raw.1 + rc as u8 as f64);
                    cal = (cal.0 + f, cal.1 + fc as u8 as f64);
                    n += 1.0;
                }
                let n = f64::max(n, 1.0);
                ((raw.0 / n, raw.1 / n), (cal.0 / n, cal.1 / n))
            })
        })
        .collect();
    let spec = CalibrationSpec::from_fits(
        format!(
            "{}: {} full-horizon cases (128 samples, 4 s, each posted to the service of its fold), \
             {k}-fold over disjoint window groups{}; per axis and knot the (scale, width) of the \
             lowest mean CRPS",
            prepared.display(),
            fit_cases.len(),
            if folds.note.is_empty() {
                String::new()
            } else {
                format!(" ({})", folds.note)
            },
        ),
        summary.data_sha256,
        &folds.folds,
        fits[..k].to_vec(),
        fits[k].clone(),
    );
    Ok(SpreadRun {
        spec,
        held_out,
        cases: fit_cases.len(),
    })
}

/// Each case posted to its fold's service; the samples at every knot with the draws the
/// calibration will use for them.
fn collect(cases: &[Case], folds: &Folds, predictors: &[Predictor]) -> Result<Vec<FitCase>> {
    let opts = EvalOptions::default();
    let limits = RequestLimits::default();
    let progress = Progress::new("spread", cases.len() as u64);
    let mut out = Vec::with_capacity(cases.len());
    for (i, c) in cases.iter().enumerate() {
        progress.inc(1);
        let fold = folds.fold_of(&c.source).ok_or_else(|| Error::Data {
            path: c.source.clone(),
            line: 0,
            column: "-".into(),
            reason: "source is in no fold of the folds file".into(),
        })?;
        // The evaluation's own request for this case, so the fit sees what it will score.
        let seed = sampler::task_seed(opts.seed, i, N_AREAS + 1);
        let Ok(valid) = request_of(c, opts.full_samples, seed, &opts).validate(&limits) else {
            continue;
        };
        let resp = predictors[fold].predict(&valid)?;
        let areas: Vec<(usize, Paths, Vec<[f64; 2]>)> = area_samples(&resp)
            .into_iter()
            .map(|(a, paths)| {
                // The target is the request's first: the calibration's stream is (0, area).
                let z = SpreadCalibration::draws(sampler::task_seed(seed, 0, a), paths.len());
                (a, paths, z)
            })
            .collect();
        let knots = KNOTS_S
            .iter()
            .map(|&t| {
                let step = (t / DT).round() as usize - 1;
                std::array::from_fn(|axis| {
                    let truth = c.truth_full.get(step).copied().flatten()?[axis];
                    let areas = areas
                        .iter()
                        .map(|(_, paths, z)| {
                            let vals: Vec<(f64, f64)> = paths
                                .iter()
                                .zip(z)
                                .map(|(p, z)| {
                                    let track = if axis == 0 { &p.0 } else { &p.1 };
                                    (track[step] as f64, z[axis])
                                })
                                .collect();
                            let m = vals.iter().map(|v| v.0).sum::<f64>() / vals.len() as f64;
                            (m, vals)
                        })
                        .collect();
                    Some(AtKnot { areas, truth })
                })
            })
            .collect();
        out.push(FitCase { fold, knots });
    }
    progress.finish();
    Ok(out)
}

/// Per axis and knot, the grid point of the lowest mean CRPS over `cases`.
fn fit<'a>(cases: impl Iterator<Item = &'a FitCase> + Clone) -> SpreadCalibration {
    let best = |ki: usize, axis: usize| -> Knot {
        let sigmas: &[f64] = if axis == 0 {
            &LATERAL_SIGMAS
        } else {
            &LONGITUDINAL_SIGMAS
        };
        let grid: Vec<Knot> = SCALES
            .iter()
            .flat_map(|&scale| sigmas.iter().map(move |&sigma| Knot { scale, sigma }))
            .collect();
        grid.into_iter()
            .map(|k| {
                let crps: f64 = cases
                    .clone()
                    .filter_map(|c| c.knots[ki][axis].as_ref())
                    .map(|at| at.score(k).0)
                    .sum();
                (crps, k)
            })
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map_or(Knot::IDENTITY, |b| b.1)
    };
    SpreadCalibration {
        lateral: (0..KNOTS_S.len()).map(|ki| best(ki, 0)).collect(),
        longitudinal: (0..KNOTS_S.len()).map(|ki| best(ki, 1)).collect(),
    }
}

/// A Markdown table of the run: per knot and axis, CRPS and coverage as drawn and held out.
pub fn summary_table(run: &SpreadRun) -> String {
    let mut s = String::from(
        "| t | axis | CRPS as drawn | held-out fit | 90 % coverage as drawn | held-out fit | served scale, width |\n\
         |---|---|---|---|---|---|---|\n",
    );
    for (ki, t) in KNOTS_S.iter().enumerate() {
        for (axis, name) in [(0, "lateral"), (1, "longitudinal")] {
            let ((rc, rv), (fc, fv)) = run.held_out[ki][axis];
            let k = if axis == 0 {
                run.spec.served.lateral[ki]
            } else {
                run.spec.served.longitudinal[ki]
            };
            s += &format!(
                "| {t} s | {name} | {rc:.3} | {fc:.3} | {rv:.3} | {fv:.3} | {:.2}, {:.3} m |\n",
                k.scale, k.sigma
            );
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fit_widens_a_spread_that_is_too_narrow() {
        // One area whose samples sit at +-0.1 around the truth's mean while the truths scatter
        // +-1: the fit must widen it, and lower the CRPS.
        let case = |truth: f64, fold| FitCase {
            fold,
            knots: (0..KNOTS_S.len())
                .map(|_| {
                    std::array::from_fn(|_| {
                        let vals: Vec<(f64, f64)> = (0..64)
                            .map(|i| {
                                let u = (i as f64 + 0.5) / 64.0;
                                (0.2 * u - 0.1, 2.0 * u - 1.0)
                            })
                            .collect();
                        Some(AtKnot {
                            areas: vec![(0.0, vals)],
                            truth,
                        })
                    })
                })
                .collect(),
        };
        let cases: Vec<FitCase> = (0..40)
            .map(|i| {
                case(
                    if i % 2 == 0 { 1.0 } else { -1.0 } * (i as f64 / 40.0),
                    i % 2,
                )
            })
            .collect();
        let c = fit(cases.iter());
        assert!(c.check().is_ok());
        let k = c.lateral[2];
        assert!(k.scale > 1.0 || k.sigma > 0.0, "{k:?}");
        let crps = |k: Knot| -> f64 {
            cases
                .iter()
                .map(|c| c.knots[2][0].as_ref().unwrap().score(k).0)
                .sum()
        };
        assert!(crps(k) < crps(Knot::IDENTITY));
    }
}
