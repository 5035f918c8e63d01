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
    pub fn predict_until(&self, req: &ValidRequest, cancel: &Cancel) -> Result<PredictResponse> {
        let started = Instant::now();
        let scene = &req.scene;
        // Areas and features for every target, then one batched SIMP call.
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
        let plans: Vec<TargetPlan> = prepared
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

        // One task per (target, area) with samples. Tasks of the same motion model are packed
        // into groups of at most GROUP_ROWS samples that share every decoder call; the packing
        // depends only on the request, never on the worker count, so neither do the results.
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
        let mut groups: Vec<Vec<(usize, usize)>> = Vec::new();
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
        // Longest groups first, each worker taking the next one when it is free (greedy
        // longest-processing-time): the keep group of a single target, which rolls out the whole
        // horizon, starts at once instead of queueing behind short lane-change groups.
        let cost: Vec<f64> = groups
            .iter()
            .map(|g| {
                g.iter()
                    .map(|&(t, a)| expected_rows(&plans[t], a, req.horizon_steps))
                    .sum()
            })
            .collect();
        let mut order: Vec<usize> = (0..groups.len()).collect();
        order.sort_by(|&i, &j| cost[j].total_cmp(&cost[i]).then(i.cmp(&j)));
        // The queue: the groups longest first, then one job per target describing its areas
        // (distributions, quantiles), which needs no samples and fills the gap while the last
        // groups finish.
        let jobs: Vec<Job> = order
            .iter()
            .map(|&g| Job::Group(g))
            .chain((0..plans.len()).map(Job::Describe))
            .collect();
        let next = AtomicUsize::new(0);
        let group_out: Vec<Mutex<Option<Result<Vec<SampledArea>>>>> =
            groups.iter().map(|_| Mutex::new(None)).collect();
        let described: Vec<Mutex<Option<Vec<AreaPrediction>>>> =
            plans.iter().map(|_| Mutex::new(None)).collect();
        let run_group = |group: &[(usize, usize)]| -> Result<Vec<SampledArea>> {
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
            // The response parts made of the samples are built here, on the worker, so that
            // they are balanced with the sampling rather than left to a serial tail.
            Ok(
                sampler::sample_group(&group_tasks, decoders, &req.sampler, cancel)?
                    .iter()
                    .map(|s| sampled_area(Some(s), &req.output))
                    .collect(),
            )
        };
        let drain = || {
            while let Some(job) = jobs.get(next.fetch_add(1, Ordering::Relaxed)) {
                if cancel.is_cancelled() {
                    // Leave the slots empty; the caller reports the cancellation.
                    return;
                }
                match *job {
                    Job::Group(g) => {
                        let r = run_group(&groups[g]);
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
        let stopped = || Error::Inference("a sampling worker stopped".into());
        let mut sampled: Vec<Vec<Option<SampledArea>>> = plans
            .iter()
            .map(|_| (0..N_AREAS).map(|_| None).collect())
            .collect();
        for (group, slot) in groups.iter().zip(group_out) {
            let r = slot.into_inner().ok().flatten().ok_or_else(stopped)?;
            for (&(t, a), s) in group.iter().zip(r?) {
                sampled[t][a] = Some(s);
            }
        }
        let mut predictions = Vec::with_capacity(plans.len());
        let mut total = Redraws::default();
        for (((plan, slot), samples), ood) in plans.iter().zip(described).zip(sampled).zip(flagged)
        {
            let mut areas = slot.into_inner().ok().flatten().ok_or_else(stopped)?;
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
        Ok(PredictResponse {
            model_version: self.models.manifest.model_version.clone(),
            schema_version: SCHEMA_VERSION,
            seed: req.seed,
            dt: DT,
            horizon: req.horizon_steps as f64 * DT,
            samples: req.samples,
            predictions,
            redraws: total,
            compute_ms: started.elapsed().as_secs_f64() * 1e3,
        })
    }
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
