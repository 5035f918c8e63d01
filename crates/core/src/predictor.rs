//! The whole flow for one request: scene -> areas and features -> SIMP -> Algorithm 1 with the
//! CVAE decoders -> response. The server and the `predict` CLI both call [`Predictor::predict`].

use crate::api::{
    AreaPrediction, Distribution1, Field, OutputOptions, PlanPrediction, PredictResponse,
    Reference, Sample, TargetPrediction, Track, TrackedState, ValidRequest,
};
use crate::areas::{self, Agent, InsertionArea, MotionModel, N_AREAS, Neighbours};
use crate::cancel::Cancel;
use crate::error::{Error, Result};
use crate::features::{self, SCHEMA_VERSION};
use crate::models::ModelSet;
use crate::out_of_distribution::OutOfRange;
use crate::sampler::{self, AreaSamples, AreaTask, DT, Redraws, StepSummary, Trajectory};
use crate::simp::SimpOutput;
use crate::what_if::WhatIf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

/// Most samples whose rows share one decoder call. Measured on 16 targets: 256 beats 128
/// (more calls, each with tract's fixed cost) and 512 or 1,024 (fewer groups to balance over
/// the workers).
const GROUP_ROWS: usize = 256;

/// Sampling threads for a requested count: the count, or one per core when it is 0 (the rule
/// of `serve --workers` and `predict --workers`).
pub fn worker_count(requested: usize) -> usize {
    if requested > 0 {
        requested
    } else {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    }
}

/// Loaded models plus the worker pool that samples with them.
pub struct Predictor {
    models: Arc<ModelSet>,
    pool: rayon::ThreadPool,
}

/// A target's areas and SIMP output, before sampling: shared by every prediction set.
struct TargetPlan {
    id: u64,
    lane: u32,
    pred: Agent,
    /// The areas as sampled (a forced model's observed vehicles are its own).
    areas: [InsertionArea; N_AREAS],
    /// The motion model of each area: its own, or the one a what-if forces.
    models: [MotionModel; N_AREAS],
    simp: SimpOutput,
    /// The weights sampled by: SIMP's, or a what-if's.
    weights: [f64; N_AREAS],
    n: Vec<usize>,
    what_if: WhatIf,
    /// Whether the ego takes part in each area (reference or observed vehicle).
    ego_in: [bool; N_AREAS],
    state: Option<TrackedState>,
    /// How much of the spread calibration applies (none without one).
    spread_strength: Option<f64>,
}

/// One sampling task: (prediction set, target, area). Set 0 is the prediction without a plan,
/// set k the one given plan k - 1.
type Task = (usize, usize, usize);

impl Predictor {
    /// A predictor over `models` with `workers` sampling threads.
    pub fn new(models: Arc<ModelSet>, workers: usize) -> Result<Predictor> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(workers.max(1))
            .thread_name(|i| format!("sampler-{i}"))
            .build()
            .map_err(|e| Error::Model(format!("cannot start worker pool: {e}")))?;
        Ok(Predictor { models, pool })
    }

    /// The models in use.
    pub fn models(&self) -> &ModelSet {
        &self.models
    }

    /// Predicts every target of a validated request.
    pub fn predict(&self, req: &ValidRequest) -> Result<PredictResponse> {
        self.predict_until(req, &Cancel::never())
    }

    /// [`Predictor::predict`] that stops with `Error::Cancelled` soon after `cancel` is raised:
    /// no worker starts a job, and running jobs stop at their next roll-out step.
    ///
    /// Four phases: `plan` (areas, features, one SIMP call, samples per area, shared by every
    /// prediction set), `pack` and `schedule` (groups sharing decoder calls, longest first; a
    /// plan's set samples only the areas the ego takes part in), the workers' `run`, and
    /// `assemble` (the response).
    pub fn predict_until(&self, req: &ValidRequest, cancel: &Cancel) -> Result<PredictResponse> {
        let started = Instant::now();
        let (plans, flagged) = self.plan(req)?;
        let groups = pack(&plans, req.prediction_sets() as usize);
        let jobs = schedule(&plans, &groups, req.horizon_steps);
        let (sampled, described) = self.run(req, &plans, &groups, &jobs, cancel)?;
        let mut response = assemble(req, &plans, sampled, described, flagged);
        response.model_version = self.models.manifest.model_version.clone();
        response.compute_ms = started.elapsed().as_secs_f64() * 1e3;
        Ok(response)
    }

    /// Areas and features of every target, one batched SIMP call, the out-of-distribution flags
    /// and the samples of each area.
    fn plan(&self, req: &ValidRequest) -> Result<(Vec<TargetPlan>, Vec<Vec<OutOfRange>>)> {
        let scene = &req.scene;
        let mut feats = Vec::with_capacity(req.targets.len());
        let mut masks = Vec::with_capacity(req.targets.len());
        let mut prepared = Vec::with_capacity(req.targets.len());
        for id in &req.targets {
            let p = scene
                .get(*id)
                .ok_or_else(|| Error::field("targets", format!("no vehicle with id {id}")))?;
            let n = Neighbours::find(scene, p);
            let areas = areas::insertion_areas(scene, p, &n);
            feats.push(features::simp_features(&scene.road, p, &n));
            masks.push(std::array::from_fn(|a| areas[a].exists));
            prepared.push((p, areas));
        }
        let outs = self.models.simp.predict(&feats, &masks)?;
        let flagged: Vec<Vec<OutOfRange>> = match &self.models.manifest.training_ranges {
            Some(r) => feats.iter().map(|x| r.flag(x)).collect(),
            None => vec![vec![]; feats.len()],
        };
        let ego = req.ego.as_ref().map(|e| e.id);
        let plans = prepared
            .into_iter()
            .zip(outs)
            .enumerate()
            .map(|(t, ((p, mut areas), simp))| {
                let what_if = req.what_if.get(t).unwrap_or(&WhatIf::NONE);
                let weights = what_if.weights(&simp.weights);
                let n = sampler::allocate(&weights, req.samples, req.sampler.min_weight);
                let models = what_if.force_models(&mut areas);
                let ego_in = std::array::from_fn(|a| ego.is_some_and(|id| areas[a].involves(id)));
                TargetPlan {
                    id: p.id,
                    lane: p.lane,
                    pred: Agent::of(p),
                    models,
                    areas,
                    simp,
                    weights,
                    n,
                    what_if: what_if.clone(),
                    ego_in,
                    state: p.tracked.then_some(TrackedState {
                        x: p.x,
                        y: p.y,
                        speed: p.speed,
                        lateral_velocity: p.lateral_velocity,
                        acceleration: p.acceleration,
                    }),
                    // Fitted at every speed of its windows and applied in full (for now).
                    spread_strength: self.models.spread.as_ref().map(|_| 1.0),
                }
            })
            .collect();
        Ok((plans, flagged))
    }

    /// Runs the jobs on the worker pool: each group's samples and each target's description.
    fn run(
        &self,
        req: &ValidRequest,
        plans: &[TargetPlan],
        groups: &[Group],
        jobs: &[Job],
        cancel: &Cancel,
    ) -> Result<(Sampled, Vec<Vec<AreaPrediction>>)> {
        let next = AtomicUsize::new(0);
        let group_out: GroupSlots = groups.iter().map(|_| Mutex::new(None)).collect();
        let described: Vec<Mutex<Option<Vec<AreaPrediction>>>> =
            plans.iter().map(|_| Mutex::new(None)).collect();
        let drain = || {
            while let Some(job) = jobs.get(next.fetch_add(1, Ordering::Relaxed)) {
                if cancel.is_cancelled() {
                    // Leave the slots empty; the caller reports the cancellation.
                    return;
                }
                match *job {
                    Job::Group(g) => {
                        let r = self.run_group(req, plans, &groups[g], cancel);
                        if let Ok(mut slot) = group_out[g].lock() {
                            *slot = Some(r);
                        }
                    }
                    Job::Describe(t) => {
                        let areas = (0..N_AREAS).map(|a| describe_area(&plans[t], a)).collect();
                        if let Ok(mut slot) = described[t].lock() {
                            *slot = Some(areas);
                        }
                    }
                }
            }
        };
        // One drainer per worker; a drainer that starts after the queue is empty returns at
        // once, so a request never waits for a worker busy with another request.
        self.pool.scope(|s| {
            for _ in 0..self.pool.current_num_threads().min(jobs.len()) {
                s.spawn(|_| drain());
            }
        });
        cancel.check()?;
        collect(
            plans,
            req.prediction_sets() as usize,
            groups,
            group_out,
            described,
        )
    }

    /// Samples one group of (target, area) tasks with `sampler::sample_group`; the response
    /// parts made of the samples are built here, on the worker, so that they are balanced with
    /// the sampling rather than left to a serial tail.
    fn run_group(
        &self,
        req: &ValidRequest,
        plans: &[TargetPlan],
        group: &[Task],
        cancel: &Cancel,
    ) -> Result<Vec<SampledArea>> {
        let (_, t0, a0) = group[0];
        let (model, given_t) = decoder_key(&plans[t0], a0);
        let decoders = sampler::Decoders {
            area: self.models.decoder_for(model, given_t)?,
            keep: self.models.decoder(MotionModel::Keep)?,
        };
        let group_tasks: Vec<AreaTask> = group
            .iter()
            .map(|&(set, t, a)| {
                let plan = &plans[t];
                AreaTask {
                    area: &plan.areas[a],
                    gmm: &plan.simp.gmms[a],
                    pred: plan.pred,
                    n: plan.n[a],
                    horizon_steps: req.horizon_steps,
                    // Every set draws from the same stream: a plan's samples do not depend on
                    // the other plans, and plans are compared on common random numbers.
                    seed: sampler::task_seed(req.seed, t, a),
                    ego: set
                        .checked_sub(1)
                        .and_then(|k| req.ego.as_ref().map(|e| &e.plans[k].path)),
                    fixed_ttlc: plan.what_if.ttlc[a],
                    final_check: plan.models[a] == plan.areas[a].area.model(),
                }
            })
            .collect();
        let mut sampled = sampler::sample_group(&group_tasks, decoders, &req.sampler, cancel)?;
        if let Some(spread) = &self.models.spread {
            for (s, &(set, t, a)) in sampled.iter_mut().zip(group) {
                // Fitted on the served mixture: an area whose model or T a what-if fixes, or
                // that follows one of the ego's plans, is a conditional question, answered with
                // the samples as drawn (and the ego's track stays its plan).
                let plan = &plans[t];
                let forced =
                    plan.what_if.ttlc[a].is_some() || plan.models[a] != plan.areas[a].area.model();
                if forced || (set > 0 && plan.ego_in[a]) {
                    continue;
                }
                // Each (target, area) from a stream of its own, as its samples are: the same in
                // every prediction set and on any worker.
                let (mut pred, mut reference): (Vec<_>, Vec<_>) = s
                    .samples
                    .iter_mut()
                    .map(|x| (x.pred.as_mut_slice(), x.reference.as_mut_slice()))
                    .unzip();
                let seed = sampler::task_seed(req.seed, t, a);
                spread.apply(&mut pred, &mut reference, seed, DT);
            }
        }
        Ok(sampled
            .iter()
            .map(|s| sampled_area(Some(s), &req.output))
            .collect())
    }
}

/// Each group's result slot, filled by the worker that ran it.
type GroupSlots = Vec<Mutex<Option<Result<Vec<SampledArea>>>>>;

/// The workers' results in request order: per set, target and area its samples, per target its
/// areas' descriptions; an empty slot means a worker stopped.
fn collect(
    plans: &[TargetPlan],
    sets: usize,
    groups: &[Group],
    group_out: GroupSlots,
    described: Vec<Mutex<Option<Vec<AreaPrediction>>>>,
) -> Result<(Sampled, Vec<Vec<AreaPrediction>>)> {
    let stopped = || Error::Inference("a sampling worker stopped".into());
    let mut sampled: Sampled = (0..sets)
        .map(|_| {
            plans
                .iter()
                .map(|_| (0..N_AREAS).map(|_| None).collect())
                .collect()
        })
        .collect();
    for (group, slot) in groups.iter().zip(group_out) {
        let r = slot.into_inner().ok().flatten().ok_or_else(stopped)?;
        for (&(set, t, a), s) in group.iter().zip(r?) {
            sampled[set][t][a] = Some(s);
        }
    }
    let described = described
        .into_iter()
        .map(|slot| slot.into_inner().ok().flatten().ok_or_else(stopped))
        .collect::<Result<_>>()?;
    Ok((sampled, described))
}

/// Tasks whose samples share every decoder call.
type Group = Vec<Task>;

/// Per set, target and area, what its group produced (`None`: no samples).
type Sampled = Vec<Vec<Vec<Option<SampledArea>>>>;

/// One task per (target, area) with samples in set 0, and per plan one for each of those the
/// ego takes part in; packed into groups of one motion model and at most `GROUP_ROWS` samples.
/// The packing depends only on the request, never on the worker count, so neither do the
/// results.
fn pack(plans: &[TargetPlan], sets: usize) -> Vec<Group> {
    let mut tasks: Vec<Task> = (0..sets)
        .flat_map(|set| {
            plans.iter().enumerate().flat_map(move |(t, plan)| {
                (0..N_AREAS)
                    .filter(move |&a| plan.n[a] > 0 && (set == 0 || plan.ego_in[a]))
                    .map(move |a| (set, t, a))
            })
        })
        .collect();
    let key = |t: usize, a: usize| decoder_key(&plans[t], a);
    tasks.sort_by_key(|&(set, t, a)| (key(t, a), set, t, a));
    let mut groups: Vec<Group> = Vec::new();
    let mut rows = 0;
    for &(set, t, a) in &tasks {
        let fits = groups.last().is_some_and(|g| {
            let (_, t0, a0) = g[0];
            key(t0, a0) == key(t, a) && rows + plans[t].n[a] <= GROUP_ROWS
        });
        if !fits {
            groups.push(Vec::new());
            rows = 0;
        }
        rows += plans[t].n[a];
        if let Some(g) = groups.last_mut() {
            g.push((set, t, a));
        }
    }
    groups
}

/// What picks an area's decoder (`ModelSet::decoder_for`): its motion model, and whether a
/// what-if gives its T. Tasks of one group share it, since they share every decoder call.
fn decoder_key(plan: &TargetPlan, a: usize) -> (MotionModel, bool) {
    (plan.models[a], plan.what_if.ttlc[a].is_some())
}

/// The queue: the groups longest first, each worker taking the next one when it is free
/// (greedy longest-processing-time: the keep group of a single target, which rolls out the
/// whole horizon, starts at once instead of queueing behind short lane-change groups); then one
/// job per target describing its areas (distributions, quantiles), which needs no samples and
/// fills the gap while the last groups finish.
fn schedule(plans: &[TargetPlan], groups: &[Group], horizon_steps: usize) -> Vec<Job> {
    let cost: Vec<f64> = groups
        .iter()
        .map(|g| group_cost(plans, g, horizon_steps))
        .collect();
    let mut order: Vec<usize> = (0..groups.len()).collect();
    order.sort_by(|&i, &j| cost[j].total_cmp(&cost[i]).then(i.cmp(&j)));
    order
        .into_iter()
        .map(Job::Group)
        .chain((0..plans.len()).map(Job::Describe))
        .collect()
}

/// The response from the plans, the samples and the descriptions (model version and compute
/// time are the caller's): set 0 as `predictions`, then one entry of `plans` per plan, whose
/// areas without the ego carry set 0's samples.
fn assemble(
    req: &ValidRequest,
    plans: &[TargetPlan],
    mut sampled: Sampled,
    described: Vec<Vec<AreaPrediction>>,
    flagged: Vec<Vec<OutOfRange>>,
) -> PredictResponse {
    let mut total = Redraws::default();
    let mut plan_sets = Vec::new();
    if let Some(ego) = &req.ego {
        let (base, rest) = sampled.split_at_mut(1);
        for (plan, set) in ego.plans.iter().zip(rest.iter_mut()) {
            for (t, target) in set.iter_mut().enumerate() {
                for a in (0..N_AREAS).filter(|&a| !plans[t].ego_in[a]) {
                    target[a] = base[0][t][a].clone();
                }
            }
            let predictions =
                target_predictions(req, plans, &described, std::mem::take(set), &flagged, true);
            plan_sets.push(PlanPrediction {
                name: plan.name.clone(),
                ego: track(&plan.path.points(), &req.output),
                predictions,
            });
        }
    }
    let base = sampled.swap_remove(0);
    let predictions = target_predictions(req, plans, &described, base, &flagged, false);
    // The work done, once: set 0, and of each plan's set the areas sampled for it.
    for p in &predictions {
        total.add(&p.redraws);
    }
    for p in plan_sets.iter().flat_map(|s| &s.predictions) {
        for a in p.areas.iter().filter(|a| a.conditioned_on_plan) {
            total.add(&a.redraws.unwrap_or_default());
        }
    }
    PredictResponse {
        model_version: String::new(),
        schema_version: SCHEMA_VERSION,
        seed: req.seed,
        dt: DT,
        horizon: req.horizon_steps as f64 * DT,
        samples: req.samples,
        predictions,
        plans: plan_sets,
        redraws: total,
        compute_ms: 0.0,
    }
}

/// One prediction set's targets from its samples; `with_plan` marks the areas whose samples
/// follow the plan.
fn target_predictions(
    req: &ValidRequest,
    plans: &[TargetPlan],
    described: &[Vec<AreaPrediction>],
    sampled: Vec<Vec<Option<SampledArea>>>,
    flagged: &[Vec<OutOfRange>],
    with_plan: bool,
) -> Vec<TargetPrediction> {
    let mut predictions = Vec::with_capacity(plans.len());
    for (((plan, areas), samples), ood) in plans.iter().zip(described).zip(sampled).zip(flagged) {
        let mut areas = areas.clone();
        let mut redraws = Redraws::default();
        for (a, (p, s)) in areas.iter_mut().zip(samples).enumerate() {
            if !p.exists {
                continue;
            }
            // An existing area without samples reports empty ones.
            let s = s.unwrap_or_else(|| sampled_area(None, &req.output));
            redraws.add(&s.redraws);
            p.redraws = Some(s.redraws);
            p.summary = s.summary;
            p.samples = s.samples;
            p.conditioned_on_plan = with_plan && plan.ego_in[a];
        }
        predictions.push(TargetPrediction {
            id: plan.id,
            lane: plan.lane,
            areas,
            redraws,
            out_of_distribution: ood.clone(),
            calibration_strength: plan.simp.calibration_strength,
            spread_calibration_strength: plan.spread_strength,
            state: plan.state,
        });
    }
    predictions
}

/// Decoder rows a group is expected to cost.
fn group_cost(plans: &[TargetPlan], group: &Group, horizon_steps: usize) -> f64 {
    group
        .iter()
        .map(|&(_, t, a)| expected_rows(&plans[t], a, horizon_steps))
        .sum()
}

/// Decoder rows a task is expected to cost: every sample rolls out the whole horizon, a pass
/// with two rows per step after its insertion (at the mean TTLC).
fn expected_rows(plan: &TargetPlan, a: usize, horizon_steps: usize) -> f64 {
    let h = horizon_steps as f64;
    let after_pass = match plan.models[a] {
        MotionModel::Pass | MotionModel::PassNoTime => {
            h - (plan.simp.gmms[a].marginal_t().mean() / DT).clamp(0.0, h)
        }
        _ => 0.0,
    };
    plan.n[a] as f64 * (h + after_pass)
}

/// A job of the worker queue.
#[derive(Clone, Copy)]
enum Job {
    /// Sample group `g`.
    Group(usize),
    /// Describe the areas of target `t`.
    Describe(usize),
}

/// The parts of an area's response made of its samples.
#[derive(Clone)]
struct SampledArea {
    redraws: Redraws,
    summary: Option<StepSummary>,
    samples: Option<Vec<Sample>>,
}

fn sampled_area(s: Option<&AreaSamples>, out: &OutputOptions) -> SampledArea {
    let samples: &[Trajectory] = s.map(|s| s.samples.as_slice()).unwrap_or(&[]);
    let keep = out
        .samples_per_area
        .unwrap_or(usize::MAX)
        .min(samples.len());
    SampledArea {
        redraws: s.map(|s| s.redraws).unwrap_or_default(),
        summary: out.summaries.then(|| sampler::summarise(samples)),
        samples: (out.samples_per_area != Some(0)).then(|| {
            samples[..keep]
                .iter()
                .map(|t| sample_json(t, out))
                .collect()
        }),
    }
}

/// Everything about an area that does not depend on its samples.
fn describe_area(plan: &TargetPlan, a: usize) -> AreaPrediction {
    let area = &plan.areas[a];
    let mut p = AreaPrediction {
        area: area.area.number(),
        name: area.area.name().to_string(),
        model: plan.models[a].name().to_string(),
        exists: area.exists,
        reason: area.reason.map(str::to_string),
        weight: plan.weights[a],
        n_samples: plan.n[a],
        reference: None,
        ttlc: None,
        destination: None,
        gmm: None,
        redraws: None,
        summary: None,
        samples: None,
        overridden: if area.exists {
            plan.what_if.overridden(a)
        } else {
            vec![]
        },
        conditioned_on_plan: false,
    };
    if !area.exists {
        return p;
    }
    let gmm = &plan.simp.gmms[a];
    p.reference = area.reference.map(|r| Reference {
        id: r.id,
        is_virtual: r.is_virtual(),
        x: r.x,
        y: r.y,
        speed: r.speed,
    });
    p.ttlc = Some(Distribution1::from(&gmm.marginal_t()));
    p.destination = Some(Distribution1::from(&gmm.marginal_s()));
    p.gmm = Some(gmm.components.clone());
    p
}

fn track(points: &[[f32; 3]], out: &OutputOptions) -> Track {
    // Rounded in f64 so that the f32 nearest the rounded value prints with at most
    // `decimals` places (JSON writes the shortest form that reads back as the same f32).
    let scale = out.decimals.map(|d| 10f64.powi(d as i32));
    let round = |v: f32| match scale {
        Some(s) => ((v as f64 * s).round() / s) as f32,
        None => v,
    };
    let col = |f: Field, i: usize| {
        out.fields
            .contains(&f)
            .then(|| points.iter().map(|p| round(p[i])).collect())
    };
    Track {
        x: col(Field::X, 0),
        y: col(Field::Y, 1),
        speed: col(Field::Speed, 2),
    }
}

fn sample_json(t: &Trajectory, out: &OutputOptions) -> Sample {
    Sample {
        ttlc: t.ttlc as f32,
        reached: t.reached,
        insertion_step: t.insertion_step.map(|k| k as u32),
        pred: track(&t.pred, out),
        reference: out.include_reference.then(|| track(&t.reference, out)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cvae::Decoder;
    use crate::features::{N_ACTION, N_LATENT, N_SIMP_FEATURES, StateLayout};
    use crate::net::RowFn;
    use crate::simp::Simp;
    use std::collections::{BTreeMap, BTreeSet};

    /// A predictor on function nets: SIMP weights every area alike (TTLC 2 s), the decoders do
    /// nothing.
    fn predictor() -> Predictor {
        let simp = RowFn::new(
            N_SIMP_FEATURES,
            crate::simp::output_width(1),
            |_x: &[f32], y: &mut [f32]| {
                y.fill(0.0);
                for a in 0..N_AREAS {
                    y[N_AREAS + a * 6 + 2] = 2.0;
                }
            },
        );
        let simp = Simp::new(Arc::new(simp), 1, Default::default()).unwrap();
        let decoders = [MotionModel::Yield, MotionModel::Pass, MotionModel::Keep]
            .into_iter()
            .map(|m| {
                let w = features::condition_len(m, StateLayout::Lateral) + N_LATENT;
                let net = RowFn::new(w, N_ACTION, |_x: &[f32], y: &mut [f32]| y.fill(0.0));
                (
                    m,
                    Decoder::new(m, StateLayout::Lateral, Arc::new(net)).unwrap(),
                )
            })
            .collect::<BTreeMap<_, _>>();
        let models = ModelSet::from_nets("fn", simp, decoders);
        Predictor::new(Arc::new(models), 2).unwrap()
    }

    /// 30 vehicles over five lanes, every one a target, `samples` each.
    fn request(samples: usize) -> ValidRequest {
        let vehicles: Vec<serde_json::Value> = (0..30)
            .map(|i| {
                let lane = (i % 5) as f64;
                serde_json::json!({"id": i + 1, "x": 1.8 + 3.6 * lane,
                                   "y": 10.0 * (i / 5) as f64 + 2.0 * lane, "speed": 15.0})
            })
            .collect();
        let body = serde_json::json!({
            "scene": {"road": {"lane_markings": [0.0, 3.6, 7.2, 10.8, 14.4, 18.0]}, "vehicles": vehicles},
            "samples": samples, "seed": 1});
        crate::api::PredictRequest::from_json(&serde_json::to_vec(&body).unwrap())
            .unwrap()
            .validate(&Default::default())
            .unwrap()
    }

    #[test]
    fn groups_hold_one_motion_model_each_task_once_and_at_most_group_rows() {
        let p = predictor();
        let req = request(128);
        let (plans, _) = p.plan(&req).unwrap();
        let groups = pack(&plans, 1);
        let mut seen = BTreeSet::new();
        for g in &groups {
            let model = |&(_, t, a): &Task| plans[t].models[a];
            assert!(g.iter().all(|x| model(x) == model(&g[0])));
            let rows: usize = g.iter().map(|&(_, t, a)| plans[t].n[a]).sum();
            // A single task larger than a group is a group of its own.
            assert!(
                rows <= GROUP_ROWS || g.len() == 1,
                "{rows} rows in {} tasks",
                g.len()
            );
            for &x in g {
                assert!(seen.insert(x), "{x:?} twice");
            }
        }
        let want: BTreeSet<_> = plans
            .iter()
            .enumerate()
            .flat_map(|(t, pl)| {
                (0..N_AREAS)
                    .filter(move |&a| pl.n[a] > 0)
                    .map(move |a| (0, t, a))
            })
            .collect();
        assert_eq!(seen, want);
        // 30 targets x 128 samples need more than one group per motion model.
        assert!(groups.len() > 3, "{} groups", groups.len());
    }

    #[test]
    fn a_given_t_groups_apart_from_drawn_ones_of_the_same_model() {
        let p = predictor();
        let req = request(32);
        let (mut plans, _) = p.plan(&req).unwrap();
        // Give T to every sampled lane-change area of the first three targets.
        let mut given = BTreeSet::new();
        for (t, plan) in plans.iter_mut().enumerate().take(3) {
            for a in 0..N_AREAS {
                if plan.n[a] > 0 && plan.models[a] != MotionModel::Keep {
                    plan.what_if.ttlc[a] = Some(1.0);
                    given.insert((0, t, a));
                }
            }
        }
        assert!(!given.is_empty());
        let groups = pack(&plans, 1);
        for g in &groups {
            let is_given = |x: &Task| given.contains(x);
            assert!(
                g.iter().all(|x| is_given(x) == is_given(&g[0])),
                "a group mixes given and drawn T: {g:?}"
            );
        }
    }

    #[test]
    fn the_schedule_runs_the_costliest_groups_first_then_describes_every_target() {
        let p = predictor();
        let req = request(64);
        let (plans, _) = p.plan(&req).unwrap();
        let groups = pack(&plans, 1);
        let jobs = schedule(&plans, &groups, req.horizon_steps);
        assert_eq!(jobs.len(), groups.len() + plans.len());
        let cost = |g: usize| group_cost(&plans, &groups[g], req.horizon_steps);
        let order: Vec<usize> = jobs
            .iter()
            .take(groups.len())
            .map(|j| match j {
                Job::Group(g) => *g,
                Job::Describe(_) => panic!("a describe job before the groups"),
            })
            .collect();
        assert!(order.windows(2).all(|w| cost(w[0]) >= cost(w[1])));
        let described: Vec<usize> = jobs[groups.len()..]
            .iter()
            .map(|j| match j {
                Job::Describe(t) => *t,
                Job::Group(_) => panic!("a group after the describe jobs"),
            })
            .collect();
        assert_eq!(described, (0..plans.len()).collect::<Vec<_>>());
    }
}
