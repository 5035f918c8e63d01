//! The whole flow for one request: scene -> areas and features -> SIMP -> Algorithm 1 with the
//! CVAE decoders -> response. The server and the `predict` CLI both call [`Predictor::predict`].

use crate::api::{
    AreaPrediction, Distribution1, Field, OutputOptions, PredictResponse, Reference, Sample,
    TargetPrediction, Track, ValidRequest,
};
use crate::areas::{self, Agent, InsertionArea, MotionModel, N_AREAS, Neighbours};
use crate::cancel::Cancel;
use crate::error::{Error, Result};
use crate::features::{self, SCHEMA_VERSION};
use crate::models::ModelSet;
use crate::out_of_distribution::OutOfRange;
use crate::sampler::{self, AreaSamples, AreaTask, DT, Redraws, StepSummary, Trajectory};
use crate::simp::SimpOutput;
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

/// A target's areas and SIMP output, before sampling.
struct TargetPlan {
    id: u64,
    lane: u32,
    pred: Agent,
    areas: [InsertionArea; N_AREAS],
    simp: SimpOutput,
    n: Vec<usize>,
}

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
    /// Four phases: `plan` (areas, features, one SIMP call, samples per area), `pack` and
    /// `schedule` (groups sharing decoder calls, longest first), the workers' `run`, and
    /// `assemble` (the response).
    pub fn predict_until(&self, req: &ValidRequest, cancel: &Cancel) -> Result<PredictResponse> {
        let started = Instant::now();
        let (plans, flagged) = self.plan(req)?;
        let groups = pack(&plans);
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
        let plans = prepared
            .into_iter()
            .zip(outs)
            .map(|((p, areas), simp)| {
                let n = sampler::allocate(&simp.weights, req.samples, req.sampler.min_weight);
                TargetPlan {
                    id: p.id,
                    lane: p.lane,
                    pred: Agent::of(p),
                    areas,
                    simp,
                    n,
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
        let group_out: Vec<Mutex<Option<Result<Vec<SampledArea>>>>> =
            groups.iter().map(|_| Mutex::new(None)).collect();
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
        collect(plans, groups, group_out, described)
    }

    /// Samples one group of (target, area) tasks with `sampler::sample_group`; the response
    /// parts made of the samples are built here, on the worker, so that they are balanced with
    /// the sampling rather than left to a serial tail.
    fn run_group(
        &self,
        req: &ValidRequest,
        plans: &[TargetPlan],
        group: &[(usize, usize)],
        cancel: &Cancel,
    ) -> Result<Vec<SampledArea>> {
        let (t0, a0) = group[0];
        let decoders = sampler::Decoders {
            area: self.models.decoder(plans[t0].areas[a0].area.model())?,
            keep: self.models.decoder(MotionModel::Keep)?,
        };
        let group_tasks: Vec<AreaTask> = group
            .iter()
            .map(|&(t, a)| {
                let plan = &plans[t];
                AreaTask {
                    area: &plan.areas[a],
                    gmm: &plan.simp.gmms[a],
                    pred: plan.pred,
                    n: plan.n[a],
                    horizon_steps: req.horizon_steps,
                    seed: sampler::task_seed(req.seed, t, a),
                }
            })
            .collect();
        Ok(
            sampler::sample_group(&group_tasks, decoders, &req.sampler, cancel)?
                .iter()
                .map(|s| sampled_area(Some(s), &req.output))
                .collect(),
        )
    }
}

/// The workers' results in request order: per target and area its samples, per target its
/// areas' descriptions; an empty slot means a worker stopped.
fn collect(
    plans: &[TargetPlan],
    groups: &[Group],
    group_out: Vec<Mutex<Option<Result<Vec<SampledArea>>>>>,
    described: Vec<Mutex<Option<Vec<AreaPrediction>>>>,
) -> Result<(Sampled, Vec<Vec<AreaPrediction>>)> {
    let stopped = || Error::Inference("a sampling worker stopped".into());
    let mut sampled: Sampled = plans
        .iter()
        .map(|_| (0..N_AREAS).map(|_| None).collect())
        .collect();
    for (group, slot) in groups.iter().zip(group_out) {
        let r = slot.into_inner().ok().flatten().ok_or_else(stopped)?;
        for (&(t, a), s) in group.iter().zip(r?) {
            sampled[t][a] = Some(s);
        }
    }
    let described = described
        .into_iter()
        .map(|slot| slot.into_inner().ok().flatten().ok_or_else(stopped))
        .collect::<Result<_>>()?;
    Ok((sampled, described))
}

/// (target, area) tasks whose samples share every decoder call.
type Group = Vec<(usize, usize)>;

/// Per target and area, what its group produced (`None`: no samples).
type Sampled = Vec<Vec<Option<SampledArea>>>;

/// One task per (target, area) with samples, packed into groups of one motion model and at most
/// `GROUP_ROWS` samples. The packing depends only on the request, never on the worker count, so
/// neither do the results.
fn pack(plans: &[TargetPlan]) -> Vec<Group> {
    let mut tasks: Vec<(usize, usize)> = plans
        .iter()
        .enumerate()
        .flat_map(|(t, plan)| {
            (0..N_AREAS)
                .filter(move |&a| plan.n[a] > 0)
                .map(move |a| (t, a))
        })
        .collect();
    tasks.sort_by_key(|&(t, a)| (plans[t].areas[a].area.model(), t, a));
    let mut groups: Vec<Group> = Vec::new();
    let mut rows = 0;
    for &(t, a) in &tasks {
        let model = plans[t].areas[a].area.model();
        let fits = groups.last().is_some_and(|g| {
            let (t0, a0) = g[0];
            plans[t0].areas[a0].area.model() == model && rows + plans[t].n[a] <= GROUP_ROWS
        });
        if !fits {
            groups.push(Vec::new());
            rows = 0;
        }
        rows += plans[t].n[a];
        if let Some(g) = groups.last_mut() {
            g.push((t, a));
        }
    }
    groups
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
/// time are the caller's).
fn assemble(
    req: &ValidRequest,
    plans: &[TargetPlan],
    sampled: Sampled,
    described: Vec<Vec<AreaPrediction>>,
    flagged: Vec<Vec<OutOfRange>>,
) -> PredictResponse {
    let mut predictions = Vec::with_capacity(plans.len());
    let mut total = Redraws::default();
    for (((plan, mut areas), samples), ood) in plans.iter().zip(described).zip(sampled).zip(flagged)
    {
        let mut redraws = Redraws::default();
        for (p, s) in areas.iter_mut().zip(samples) {
            if !p.exists {
                continue;
            }
            // An existing area without samples reports empty ones.
            let s = s.unwrap_or_else(|| sampled_area(None, &req.output));
            redraws.add(&s.redraws);
            p.redraws = Some(s.redraws);
            p.summary = s.summary;
            p.samples = s.samples;
        }
        total.add(&redraws);
        predictions.push(TargetPrediction {
            id: plan.id,
            lane: plan.lane,
            areas,
            redraws,
            out_of_distribution: ood,
        });
    }
    PredictResponse {
        model_version: String::new(),
        schema_version: SCHEMA_VERSION,
        seed: req.seed,
        dt: DT,
        horizon: req.horizon_steps as f64 * DT,
        samples: req.samples,
        predictions,
        redraws: total,
        compute_ms: 0.0,
    }
}

/// Decoder rows a group is expected to cost.
fn group_cost(plans: &[TargetPlan], group: &Group, horizon_steps: usize) -> f64 {
    group
        .iter()
        .map(|&(t, a)| expected_rows(&plans[t], a, horizon_steps))
        .sum()
}

/// Decoder rows a task is expected to cost: every sample rolls out the whole horizon, a pass
/// with two rows per step after its insertion (at the mean TTLC).
fn expected_rows(plan: &TargetPlan, a: usize, horizon_steps: usize) -> f64 {
    let h = horizon_steps as f64;
    let after_pass = match plan.areas[a].area.model() {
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
        model: area.area.model().name().to_string(),
        exists: area.exists,
        reason: area.reason.map(str::to_string),
        weight: plan.simp.weights[a],
        n_samples: plan.n[a],
        reference: None,
        ttlc: None,
        destination: None,
        gmm: None,
        redraws: None,
        summary: None,
        samples: None,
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
        let groups = pack(&plans);
        let mut seen = BTreeSet::new();
        for g in &groups {
            let model = |&(t, a): &(usize, usize)| plans[t].areas[a].area.model();
            assert!(g.iter().all(|x| model(x) == model(&g[0])));
            let rows: usize = g.iter().map(|&(t, a)| plans[t].n[a]).sum();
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
                    .map(move |a| (t, a))
            })
            .collect();
        assert_eq!(seen, want);
        // 30 targets x 128 samples need more than one group per motion model.
        assert!(groups.len() > 3, "{} groups", groups.len());
    }

    #[test]
    fn the_schedule_runs_the_costliest_groups_first_then_describes_every_target() {
        let p = predictor();
        let req = request(64);
        let (plans, _) = p.plan(&req).unwrap();
        let groups = pack(&plans);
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
