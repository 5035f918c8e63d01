//! Scoring against the truth: each case's samples and the baselines' predictions set against
//! the smoothed trajectory (Table I's errors, minADE/minFDE, NLL, redraws), SIMP's metrics,
//! the served prediction's scores, the tables and the verdict against the best baseline.

use crate::baselines::{self, Baseline, Crossing, Start};
use crate::metrics::{self, BinnedError, Calibration, SquaredError};
use crate::protocol::{Case, Predictors, ServiceKey, SimpRow};
use crate::{
    BaselineCell, BaselineTable, EvalOptions, HORIZONS, LATE_S, ModelCell, ModelTable, Row,
    ServedCell, SimpMetrics, TTLC_RMSE_S, Verdict, VerdictCell, row_key,
};
use rayon::prelude::*;
use scenecast_core::api::{Field, OutputOptions, ValidRequest};
use scenecast_core::areas::{Agent, Area, MotionModel, N_AREAS};
use scenecast_core::cancel::Cancel;
use scenecast_core::error::Result;
use scenecast_core::features::StateLayout;
use scenecast_core::models::ModelSet;
use scenecast_core::sampler::{self, AreaSamples, AreaTask, DT, SamplerOptions};
use scenecast_core::simp::SimpOutput;
use scenecast_data::progress::Progress;
use std::collections::BTreeMap;

/// Every cell of one model row against min(constant velocity, constant acceleration).
pub(crate) fn verdict(
    row: Row,
    models: &BTreeMap<String, Vec<Option<ModelCell>>>,
    baselines: &BTreeMap<String, BTreeMap<String, Vec<Option<BaselineCell>>>>,
) -> Verdict {
    let events = row.events();
    let mut v = Verdict::default();
    let Some(ours) = models.get(row_key(row)) else {
        return v;
    };
    for (q, vehicle, quantity) in [
        (0, "pred", "lateral"),
        (1, "ref", "lateral"),
        (2, "pred", "speed"),
        (3, "ref", "speed"),
    ] {
        for (h, &horizon) in HORIZONS.iter().enumerate() {
            let Some(o) = ours[h].as_ref().and_then(|c| c.errors.rmse()[q]) else {
                continue;
            };
            let best = [Baseline::ConstantVelocity, Baseline::ConstantAcceleration]
                .into_iter()
                .filter_map(|b| {
                    let cell = baselines.get(b.key())?.get(events)?[h].as_ref()?;
                    Some((cell.errors.rmse()[q]?, b))
                })
                .min_by(|a, b| a.0.total_cmp(&b.0));
            let Some((baseline, b)) = best else { continue };
            let ours_better = o <= baseline;
            v.better += ours_better as usize;
            v.cells.push(VerdictCell {
                vehicle,
                quantity,
                horizon,
                ours: o,
                baseline,
                baseline_name: b.label(),
                ours_better,
            });
        }
    }
    v
}

/// A sampled (case index, row) and its scores.
pub(crate) type Scored = ((usize, Row), ModelCell);

/// Table I's cells of our models: one sampling task per (case, row) — the case's served row and
/// its ablations, where the model directory has their decoders — packed into groups that share
/// decoder calls, sampled in parallel and scored against the truth.
pub(crate) fn model_cells(
    case_models: &[&ModelSet],
    case_fold: &[Option<usize>],
    cases: &[Case],
    case_row: &[usize],
    simp_out: &[SimpOutput],
    opts: &EvalOptions,
) -> Result<BTreeMap<(Row, usize), ModelCell>> {
    let mut tasks: Vec<(usize, Row)> = Vec::new();
    for (i, c) in cases.iter().enumerate() {
        let models = case_models[i];
        for &r in c.row.sampled_for() {
            if models.decoder_in(r.model(), r.layout()).is_ok()
                && models.decoder_in(MotionModel::Keep, r.layout()).is_ok()
            {
                tasks.push((i, r));
            }
        }
    }
    // A group shares one row and one fold's decoders.
    tasks.sort_by_key(|&(i, r)| (r, case_fold[i], i));
    let per_group = (256 / opts.samples.max(1)).max(1);
    let mut groups: Vec<Vec<(usize, Row)>> = Vec::new();
    for &(i, r) in &tasks {
        match groups.last_mut() {
            Some(g) if g[0].1 == r && case_fold[g[0].0] == case_fold[i] && g.len() < per_group => {
                g.push((i, r))
            }
            _ => groups.push(vec![(i, r)]),
        }
    }
    let progress = Progress::new("sample", tasks.len() as u64);
    let sampled: Vec<Result<Vec<Scored>>> = groups
        .par_iter()
        .map(|g| {
            let row = g[0].1;
            let models = case_models[g[0].0];
            // A T fixed from the truth is given, as a what-if's is: the service rolls it out
            // with the given-T decoder where there is one, and so does this.
            let area = if opts.ttlc_from_truth.is_some() && row.layout() == StateLayout::Lateral {
                models.decoder_for(row.model(), true)?
            } else {
                models.decoder_in(row.model(), row.layout())?
            };
            let decoders = sampler::Decoders {
                area,
                keep: models.decoder_in(MotionModel::Keep, row.layout())?,
            };
            let area_tasks: Vec<AreaTask> = g
                .iter()
                .map(|&(i, r)| {
                    let c = &cases[i];
                    let a = c.lab.area.index();
                    AreaTask {
                        area: &c.lab.areas[a],
                        gmm: &simp_out[case_row[i]].gmms[a],
                        pred: Agent::of(&c.lab.pred),
                        n: opts.samples,
                        horizon_steps: c.steps,
                        seed: sampler::task_seed(opts.seed, i, r as usize),
                        ego: None,
                        fixed_ttlc: opts
                            .ttlc_from_truth
                            .filter(|_| c.lab.area != Area::Keep)
                            .map(|d| (c.lab.y_t + d).max(DT)),
                        final_check: true,
                    }
                })
                .collect();
            let out =
                sampler::sample_group(&area_tasks, decoders, &opts.sampler, &Cancel::never())?;
            progress.inc(g.len() as u64);
            Ok(g.iter()
                .zip(out)
                .map(|(&(i, r), s)| ((i, r), score_case(&cases[i], &s, opts)))
                .collect())
        })
        .collect();
    progress.finish();
    let mut model_cells: BTreeMap<(Row, usize), ModelCell> = BTreeMap::new();
    for g in sampled {
        for ((i, r), cell) in g? {
            model_cells
                .entry((r, cases[i].horizon))
                .or_default()
                .merge(&cell);
        }
    }
    Ok(model_cells)
}

/// The kinematic baselines' cells on the same cases (lane-change rows also pooled).
pub(crate) fn baseline_cells(
    cases: &[Case],
) -> BTreeMap<(Baseline, &'static str, usize), BaselineCell> {
    let mut baseline_cells: BTreeMap<(Baseline, &'static str, usize), BaselineCell> =
        BTreeMap::new();
    for c in cases {
        for b in Baseline::ALL {
            let cell = score_baseline(c, b);
            baseline_cells
                .entry((b, row_key(c.row), c.horizon))
                .or_default()
                .merge(&cell);
            if c.row != Row::Keep {
                baseline_cells
                    .entry((b, "lane_changes", c.horizon))
                    .or_default()
                    .merge(&cell);
            }
        }
    }
    baseline_cells
}

/// The report's tables: per row key and horizon, our cells and each baseline's.
pub(crate) fn tables(
    model_cells: &BTreeMap<(Row, usize), ModelCell>,
    baseline_cells: &BTreeMap<(Baseline, &'static str, usize), BaselineCell>,
) -> (ModelTable, BaselineTable) {
    let mut models_out: BTreeMap<String, Vec<Option<ModelCell>>> = BTreeMap::new();
    for r in Row::ALL {
        models_out.insert(
            row_key(r).into(),
            (0..HORIZONS.len())
                .map(|h| model_cells.get(&(r, h)).cloned())
                .collect(),
        );
    }
    let mut baselines_out: BTreeMap<String, BTreeMap<String, Vec<Option<BaselineCell>>>> =
        BTreeMap::new();
    for b in Baseline::ALL {
        let key = b.key().to_string();
        let per: BTreeMap<String, Vec<Option<BaselineCell>>> =
            ["keep", "yield", "pass", "lane_changes"]
                .iter()
                .map(|g| {
                    (
                        g.to_string(),
                        (0..HORIZONS.len())
                            .map(|h| baseline_cells.get(&(b, *g, h)).copied())
                            .collect(),
                    )
                })
                .collect();
        baselines_out.insert(key, per);
    }

    (models_out, baselines_out)
}

/// Weights renormalised over the areas that exist.
pub(crate) fn masked(w: &[f64; N_AREAS], mask: &[bool; N_AREAS]) -> [f64; N_AREAS] {
    let total: f64 = (0..N_AREAS).filter(|&a| mask[a]).map(|a| w[a]).sum();
    std::array::from_fn(|a| {
        if mask[a] && total > 0.0 {
            w[a] / total
        } else {
            0.0
        }
    })
}

pub(crate) fn simp_metrics(
    rows: &[SimpRow],
    outs: &[SimpOutput],
    prior: Option<&[f64; N_AREAS]>,
    sampler: &SamplerOptions,
) -> SimpMetrics {
    let n = rows.len().max(1) as f64;
    let keep = Area::Keep.index();
    let mut m = SimpMetrics {
        rows: rows.len() as u64,
        rows_per_area: [0; N_AREAS],
        accuracy: 0.0,
        brier: 0.0,
        keep_accuracy: 0.0,
        keep_brier: 0.0,
        brier_sum_per_area: [0.0; N_AREAS],
        prior_accuracy: prior.map(|_| 0.0),
        prior_brier: prior.map(|_| 0.0),
        confusion: [[0; N_AREAS]; N_AREAS],
        calibration: Calibration::new(10),
        ece: 0.0,
        ttlc_error: BinnedError::new(vec![0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 5.0, 6.0]),
        truth_passes_final_check: [0; N_AREAS],
        final_density_epsilon: sampler.final_density_epsilon,
        late_rows: 0,
        late_top_hits: 0,
        late_true_sampled: 0,
        min_weight: sampler.min_weight,
        ttlc_recent: SquaredError::default(),
    };
    let one_keep: [f64; N_AREAS] = std::array::from_fn(|a| (a == keep) as u8 as f64);
    for (r, o) in rows.iter().zip(outs) {
        m.rows_per_area[r.area] += 1;
        let best = metrics::argmax(&o.weights);
        m.confusion[r.area][best] += 1;
        m.accuracy += (best == r.area) as u8 as f64 / n;
        let brier = metrics::brier(&o.weights, r.area);
        m.brier += brier / n;
        m.brier_sum_per_area[r.area] += brier;
        m.keep_accuracy += (r.area == keep) as u8 as f64 / n;
        m.keep_brier += metrics::brier(&one_keep, r.area) / n;
        if let (Some(p), Some(acc), Some(br)) =
            (prior, m.prior_accuracy.as_mut(), m.prior_brier.as_mut())
        {
            let w = masked(p, &r.mask);
            *acc += (metrics::argmax(&w) == r.area) as u8 as f64 / n;
            *br += metrics::brier(&w, r.area) / n;
        }
        for a in (0..N_AREAS).filter(|&a| r.mask[a]) {
            m.calibration.add(o.weights[a], a == r.area);
        }
        let truth_density = o.gmms[r.area].conditional_s_given_t(r.y_t).density(r.y_s);
        m.truth_passes_final_check[r.area] +=
            (truth_density >= sampler.final_density_epsilon) as u64;
        if r.lane_change {
            let t = o.gmms[r.area].marginal_t().mean();
            m.ttlc_error.add(r.y_t, t - r.y_t);
            if r.y_t <= TTLC_RMSE_S + 1e-9 {
                m.ttlc_recent.add(t - r.y_t);
            }
            if r.y_t <= LATE_S + 1e-9 {
                m.late_rows += 1;
                m.late_top_hits += (best == r.area) as u64;
                m.late_true_sampled += (o.weights[r.area] >= sampler.min_weight) as u64;
            }
        }
    }
    m.ece = m.calibration.ece();
    m
}

/// Table I errors and the extra metrics of one case's samples.
pub(crate) fn score_case(c: &Case, s: &AreaSamples, opts: &EvalOptions) -> ModelCell {
    let mut cell = ModelCell {
        cases: 1,
        cases_with_reference: c.truth_ref.is_some() as u64,
        samples: s.samples.len() as u64,
        redrawn: s.samples.iter().filter(|t| t.redrawn()).count() as u64,
        redraws: s.redraws,
        ..Default::default()
    };
    let lateral_speed = |p: &[f32; 3]| [p[0] as f64, p[2] as f64];
    for t in &s.samples {
        let pred = t.pred.iter().take(c.steps).map(lateral_speed);
        cell.errors.add_pred(pred, &c.truth_pred);
        if let Some(tr) = &c.truth_ref {
            cell.errors
                .add_ref(t.reference.iter().take(c.steps).map(lateral_speed), tr);
        }
    }
    let truth: Vec<[f64; 2]> = c.truth_pred.iter().map(|p| [p[0], p[1]]).collect();
    let paths: Vec<Vec<[f64; 2]>> = s
        .samples
        .iter()
        .map(|t| t.pred.iter().map(|p| [p[0] as f64, p[1] as f64]).collect())
        .collect();
    let k = opts.k.min(paths.len());
    if let Some((ade, fde)) = metrics::min_ade_fde(&paths[..k], &truth) {
        cell.min_ade_sum = ade;
        cell.min_fde_sum = fde;
        cell.misses = (fde > opts.miss_threshold_m) as u64;
    }
    if !paths.is_empty() {
        let nll: f64 = (0..c.steps)
            .map(|j| {
                let pts: Vec<[f64; 2]> = paths.iter().filter_map(|p| p.get(j).copied()).collect();
                metrics::gaussian_nll(&pts, truth[j], opts.nll_regularisation)
            })
            .sum::<f64>()
            / c.steps as f64;
        cell.nll_sum = nll;
    }
    cell
}

/// The response a score needs: every sample's positions of P, nothing else.
pub(crate) fn positions_only() -> OutputOptions {
    OutputOptions {
        samples_per_area: None,
        fields: vec![Field::X, Field::Y],
        include_reference: false,
        summaries: false,
        decimals: None,
    }
}

/// A vehicle's start for the baselines.
pub(crate) fn start_of(a: &Agent) -> Start {
    Start {
        x: a.x,
        y: a.y,
        lateral_velocity: a.lateral_velocity,
        speed: a.speed,
        acceleration: a.acceleration,
    }
}

/// A baseline's prediction of P on one case: (x, y, speed) per step.
pub(crate) fn baseline_pred(c: &Case, b: Baseline) -> Vec<[f64; 3]> {
    let crossing = c.lab.areas[c.lab.area.index()]
        .crossing_mark
        .filter(|_| c.row != Row::Keep)
        .map(|mark| Crossing {
            mark,
            time: c.steps as f64 * DT,
        });
    baselines::predict(b, &start_of(&Agent::of(&c.lab.pred)), crossing, c.steps, DT)
}

/// A baseline's errors on one case.
pub(crate) fn score_baseline(c: &Case, b: Baseline) -> BaselineCell {
    let mut cell = BaselineCell {
        cases: 1,
        ..Default::default()
    };
    let lateral_speed = |p: [f64; 3]| [p[0], p[2]];
    cell.errors.add_pred(
        baseline_pred(c, b).into_iter().map(lateral_speed),
        &c.truth_pred,
    );
    if let Some(tr) = &c.truth_ref {
        // The reference keeps its lane: the lane-change baseline holds its lateral position.
        let r = baselines::predict(b, &start_of(&c.lab.reference), None, c.steps, DT);
        cell.errors.add_ref(r.into_iter().map(lateral_speed), tr);
    }
    cell
}

/// What a planner gets: the service asked for K samples over the case's horizon (every area,
/// N_s split by SIMP's weights, full-horizon roll-outs), scored against the truth, beside
/// constant velocity and constant acceleration on the same cases.
pub(crate) fn served_scores(
    predictors: &Predictors,
    cases: &[Case],
    case_key: &[ServiceKey],
    opts: &EvalOptions,
) -> Result<BTreeMap<String, Vec<Option<ServedCell>>>> {
    let mut cells: BTreeMap<(Row, usize), ServedCell> = BTreeMap::new();
    for (i, c) in cases.iter().enumerate() {
        let req = ValidRequest {
            scene: c.lab.scene.clone(),
            targets: vec![c.lab.pred.id],
            samples: opts.k,
            horizon_steps: c.steps,
            seed: sampler::task_seed(opts.seed, i, N_AREAS),
            sampler: opts.sampler,
            ego: None,
            what_if: vec![],
            output: positions_only(),
        };
        let resp = predictors.of(case_key[i]).predict(&req)?;
        let mut cell = ServedCell {
            cases: 1,
            ..Default::default()
        };
        let truth: Vec<[f64; 2]> = c.truth_pred.iter().map(|p| [p[0], p[1]]).collect();
        let mut paths: Vec<Vec<[f64; 2]>> = Vec::new();
        let true_number = c.lab.area.number();
        for t in &resp.predictions {
            let best = t
                .areas
                .iter()
                .max_by(|a, b| a.weight.total_cmp(&b.weight))
                .map(|a| a.area);
            cell.top_area_hits += (best == Some(true_number)) as u64;
            for a in &t.areas {
                for smp in a.samples.iter().flatten() {
                    cell.samples += 1;
                    cell.true_area_samples += (a.area == true_number) as u64;
                    if let (Some(x), Some(y)) = (&smp.pred.x, &smp.pred.y) {
                        paths.push(
                            x.iter()
                                .zip(y)
                                .map(|(&x, &y)| [x as f64, y as f64])
                                .collect(),
                        );
                    }
                }
            }
        }
        // Each sample against the truth (every sample covers the whole horizon).
        let scored: Vec<(f64, f64)> = paths
            .iter()
            .filter(|p| !p.is_empty())
            .map(|p| metrics::ade_fde(p, &truth[..p.len().min(truth.len())]))
            .collect();
        let xy =
            |b| -> Vec<[f64; 2]> { baseline_pred(c, b).iter().map(|p| [p[0], p[1]]).collect() };
        (cell.cv_ade_sum, cell.cv_fde_sum) =
            metrics::ade_fde(&xy(Baseline::ConstantVelocity), &truth);
        (cell.ca_ade_sum, cell.ca_fde_sum) =
            metrics::ade_fde(&xy(Baseline::ConstantAcceleration), &truth);
        if let (Some(ade), Some(fde)) = (
            scored.iter().map(|s| s.0).reduce(f64::min),
            scored.iter().map(|s| s.1).reduce(f64::min),
        ) {
            cell.min_ade_sum = ade;
            cell.min_fde_sum = fde;
            cell.misses = (fde > opts.miss_threshold_m) as u64;
        }
        cells.entry((c.row, c.horizon)).or_default().merge(&cell);
    }
    Ok([Row::Keep, Row::Yield, Row::Pass]
        .iter()
        .map(|&r| {
            (
                row_key(r).to_string(),
                (0..HORIZONS.len())
                    .map(|h| cells.get(&(r, h)).copied())
                    .collect(),
            )
        })
        .collect())
}
