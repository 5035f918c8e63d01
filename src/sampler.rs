//! Algorithm 1 of the paper: sample joint trajectories of P and its reference vehicle.
//!
//! For each area with `n_a > 0` samples ([`allocate`]), every sample draws T from the area's
//! TTLC distribution, rolls out `min(T, horizon)` seconds with the area's decoder, redrawing
//! infeasible actions, and is redrawn whole when its final state has density below epsilon
//! under p(y_s | y_t = T). All samples of an area go through the decoder together, one call per
//! step (plus one per redraw round of the rows that failed). Every redo is bounded and counted.
//!
//! Randomness comes from one ChaCha stream per (target, area) task seeded from the request seed,
//! so results do not depend on how tasks are spread over worker threads.

use crate::areas::{Agent, InsertionArea, MotionModel};
use crate::cvae::Decoder;
use crate::error::Result;
use crate::features::{self, JointState, N_ACTION, Observed};
use crate::gmm::{Gmm1, Gmm2};
use crate::kinematics::{self, Footprints, Limits};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

/// Knobs of Algorithm 1, all documented in the API.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SamplerOptions {
    /// Areas whose weight is below this get no samples; the rest share N_s.
    pub min_weight: f64,
    /// Final-state check: redraw a trajectory if p(y_s | y_t = T) at its end is below this
    /// density (1/m).
    pub final_density_epsilon: f64,
    /// Redraws of an infeasible action before it is clamped into the limits.
    pub max_step_redraws: u32,
    /// Whole-trajectory redraws (failed final-state check or unresolved overlap) per sample.
    pub max_sample_redraws: u32,
    /// Redraws of a TTLC outside [dt, max_ttlc] before it is clamped.
    pub max_ttlc_redraws: u32,
    /// Longest TTLC accepted from the distribution (s).
    pub max_ttlc: f64,
    /// Physical limits of the feasibility check.
    pub limits: Limits,
}

impl Default for SamplerOptions {
    fn default() -> Self {
        SamplerOptions {
            min_weight: 0.01,
            final_density_epsilon: 1e-4,
            max_step_redraws: 10,
            max_sample_redraws: 5,
            max_ttlc_redraws: 20,
            max_ttlc: 10.0,
            limits: Limits::default(),
        }
    }
}

/// Data sampling rate f_s of NGSIM and of every model here (Hz).
pub const SAMPLING_RATE_HZ: f64 = 10.0;
/// Step length (s).
pub const DT: f64 = 1.0 / SAMPLING_RATE_HZ;

/// Counters of every bounded redo, per area.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Redraws {
    /// TTLC draws refused (outside [dt, max_ttlc]).
    pub ttlc: u64,
    /// TTLC draws clamped after the redraws ran out.
    pub ttlc_clamped: u64,
    /// Actions redrawn because they were infeasible.
    pub step: u64,
    /// Actions clamped into the limits after the redraws ran out.
    pub step_clamped: u64,
    /// Trajectories redrawn whole because the two vehicles overlapped.
    pub overlap: u64,
    /// Trajectories redrawn whole because the final state failed the density check.
    pub final_state: u64,
    /// Samples kept although their last permitted attempt still failed a check.
    pub exhausted: u64,
    /// Decoder calls that carried rows of this area (areas of one motion model share calls).
    pub decoder_calls: u64,
}

impl Redraws {
    /// Adds another set of counters.
    pub fn add(&mut self, o: &Redraws) {
        self.ttlc += o.ttlc;
        self.ttlc_clamped += o.ttlc_clamped;
        self.step += o.step;
        self.step_clamped += o.step_clamped;
        self.overlap += o.overlap;
        self.final_state += o.final_state;
        self.exhausted += o.exhausted;
        self.decoder_calls += o.decoder_calls;
    }

    /// Whole-trajectory redraws.
    pub fn trajectories(&self) -> u64 {
        self.overlap + self.final_state
    }
}

/// One sampled joint trajectory; point k is at time (k + 1) * dt.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    /// The sampled time to lane change T (s); for keep, the horizon.
    pub ttlc: f64,
    /// Whether T falls within the horizon (the trajectory ends at the crossing).
    pub reached: bool,
    /// P's (x, y, speed) per step.
    pub pred: Vec<[f32; 3]>,
    /// The reference vehicle's (x, y, speed) per step.
    pub reference: Vec<[f32; 3]>,
    /// Attempts at the whole trajectory (1 when it passed the first time).
    pub attempts: u32,
    /// Actions of this attempt that were redrawn as infeasible.
    pub step_redraws: u32,
}

impl Trajectory {
    /// Whether anything of this sample had to be redrawn or clamped.
    pub fn redrawn(&self) -> bool {
        self.attempts > 1 || self.step_redraws > 0
    }
}

/// How long each roll-out runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum RolloutLength {
    /// Algorithm 1 as served: min(T, horizon); the final state is checked at T.
    #[default]
    UntilTtlc,
    /// The paper's evaluation protocol: the whole horizon whatever T is, the decoder's time
    /// input floored at one step once T has passed; the final-state check applies at step T
    /// when T falls within the horizon.
    Horizon,
}

/// Samples of one area.
#[derive(Debug, Clone)]
pub struct AreaSamples {
    /// The trajectories, in draw order.
    pub samples: Vec<Trajectory>,
    /// What had to be redone.
    pub redraws: Redraws,
}

/// Splits N_s over the areas (paper: n_a = N_s * w_a). Areas below `min_weight` get none; the
/// others' weights are renormalised and rounded by largest remainder (ties to the lower area
/// index), so the counts sum to exactly N_s whenever some area qualifies.
pub fn allocate(weights: &[f64], n_samples: usize, min_weight: f64) -> Vec<usize> {
    let kept: Vec<f64> = weights
        .iter()
        .map(|&w| if w >= min_weight && w > 0.0 { w } else { 0.0 })
        .collect();
    let total: f64 = kept.iter().sum();
    if total <= 0.0 {
        return vec![0; weights.len()];
    }
    let exact: Vec<f64> = kept.iter().map(|w| w / total * n_samples as f64).collect();
    let mut n: Vec<usize> = exact.iter().map(|e| e.floor() as usize).collect();
    let mut left = n_samples - n.iter().sum::<usize>();
    let mut order: Vec<usize> = (0..weights.len()).filter(|&a| kept[a] > 0.0).collect();
    order.sort_by(|&a, &b| {
        (exact[b] - exact[b].floor())
            .total_cmp(&(exact[a] - exact[a].floor()))
            .then(a.cmp(&b))
    });
    for &a in order.iter().cycle() {
        if left == 0 {
            break;
        }
        n[a] += 1;
        left -= 1;
    }
    n
}

/// A stream seed for one (target, area) task, mixed with SplitMix64 so neighbouring seeds
/// give unrelated streams.
pub fn task_seed(seed: u64, target_index: usize, area_index: usize) -> u64 {
    let mut z =
        seed ^ ((target_index as u64) << 8 | area_index as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Steps until T (at least one).
fn ttlc_steps(ttlc: f64) -> usize {
    ((ttlc / DT - 1e-9).ceil() as usize).max(1)
}

/// Everything the sampler needs for one area of one target.
pub struct AreaTask<'a> {
    /// The area, with its reference and observed vehicles.
    pub area: &'a InsertionArea,
    /// SIMP's GMM over [y_s, y_t] for this area.
    pub gmm: &'a Gmm2,
    /// The predicted vehicle.
    pub pred: Agent,
    /// Number of samples n_a.
    pub n: usize,
    /// Horizon in steps.
    pub horizon_steps: usize,
    /// Roll-out length rule.
    pub length: RolloutLength,
    /// Stream seed ([`task_seed`]).
    pub seed: u64,
}

/// Per-sample rollout bookkeeping.
struct Rollout {
    ttlc: f64,
    steps: usize,
    reached: bool,
    attempt: u32,
    step_redraws: u32,
    state: JointState,
    overlapped: bool,
    pred: Vec<[f32; 3]>,
    reference: Vec<[f32; 3]>,
}

fn draw_z(rng: &mut ChaCha8Rng, out: &mut [f32]) {
    for v in out {
        *v = rng.sample::<f32, _>(StandardNormal);
    }
}

/// The running state of one task inside a group.
struct TaskRun<'t, 'a> {
    task: &'t AreaTask<'a>,
    reference: Agent,
    footprints: Footprints,
    ttlc: Gmm1,
    rng: ChaCha8Rng,
    redraws: Redraws,
    done: Vec<Option<Rollout>>,
    pending: Vec<usize>,
    roll: Vec<Rollout>,
}

/// Charges one decoder call to every task that has a row in it (rows are task-major).
fn charge_call(runs: &mut [TaskRun], rows: impl Iterator<Item = usize>) {
    let mut last = usize::MAX;
    for t in rows {
        if t != last {
            runs[t].redraws.decoder_calls += 1;
            last = t;
        }
    }
}

impl TaskRun<'_, '_> {
    /// Draws T for one sample: the TTLC marginal, redrawn outside [dt, max_ttlc], then clamped.
    /// Keep has no lane change and rolls out the whole horizon.
    fn draw_ttlc(&mut self, model: MotionModel, horizon: f64, opts: &SamplerOptions) -> f64 {
        if model == MotionModel::Keep {
            return horizon;
        }
        for _ in 0..=opts.max_ttlc_redraws {
            let t = self.ttlc.sample(&mut self.rng);
            if (DT..=opts.max_ttlc).contains(&t) {
                return t;
            }
            self.redraws.ttlc += 1;
        }
        self.redraws.ttlc_clamped += 1;
        self.ttlc.mean().clamp(DT, opts.max_ttlc)
    }
}

/// Runs Algorithm 1 for one area.
pub fn sample_area(
    task: &AreaTask<'_>,
    decoder: &Decoder,
    opts: &SamplerOptions,
) -> Result<AreaSamples> {
    let mut out = sample_group(std::slice::from_ref(task), decoder, opts)?;
    Ok(out.remove(0))
}

/// Runs Algorithm 1 for several areas that share a motion model, in lockstep: at every step
/// the rows of all their samples go through the decoder in one call. Each task keeps its own
/// random stream and draws in the same order as it would alone, so the result of a task does
/// not depend on which tasks share its group.
pub fn sample_group(
    tasks: &[AreaTask<'_>],
    decoder: &Decoder,
    opts: &SamplerOptions,
) -> Result<Vec<AreaSamples>> {
    let model = decoder.kind();
    let cl = decoder.cond_len();
    let rl = decoder.row_len();
    let mut session = decoder.session()?;
    let mut runs: Vec<TaskRun> = tasks
        .iter()
        .filter_map(|task| {
            let reference = task.area.reference?;
            Some(TaskRun {
                task,
                reference,
                footprints: Footprints {
                    pred: (task.pred.length, task.pred.width),
                    reference: (reference.length, reference.width),
                },
                ttlc: task.gmm.marginal_t(),
                rng: ChaCha8Rng::seed_from_u64(task.seed),
                redraws: Redraws::default(),
                done: (0..task.n).map(|_| None).collect(),
                pending: (0..task.n).collect(),
                roll: Vec::new(),
            })
        })
        .collect();

    // Buffers reused by every step of every round. Rows of the combined batch are
    // (task, rollout), task-major; decoder input rows are the condition, then z.
    let mut rows: Vec<(usize, usize)> = Vec::new();
    let mut input: Vec<f32> = Vec::new();
    let mut actions: Vec<f32> = Vec::new();
    let mut next: Vec<Option<JointState>> = Vec::new();
    let mut bad: Vec<usize> = Vec::new();
    let mut again: Vec<f32> = Vec::new();
    let mut redrawn: Vec<f32> = Vec::new();
    for round in 0..=opts.max_sample_redraws {
        if runs.iter().all(|r| r.pending.is_empty()) {
            break;
        }
        for run in runs.iter_mut() {
            let horizon = run.task.horizon_steps as f64 * DT;
            let mut roll = Vec::with_capacity(run.pending.len());
            for _ in 0..run.pending.len() {
                let ttlc = run.draw_ttlc(model, horizon, opts);
                let steps = match run.task.length {
                    RolloutLength::UntilTtlc => ttlc_steps(ttlc).min(run.task.horizon_steps),
                    RolloutLength::Horizon => run.task.horizon_steps,
                };
                roll.push(Rollout {
                    ttlc,
                    steps,
                    reached: ttlc <= horizon + 1e-9,
                    attempt: round + 1,
                    step_redraws: 0,
                    state: JointState::new(&run.task.pred, &run.reference),
                    overlapped: false,
                    pred: Vec::with_capacity(steps),
                    reference: Vec::with_capacity(steps),
                });
            }
            run.roll = roll;
        }
        let max_steps = runs
            .iter()
            .flat_map(|r| r.roll.iter().map(|x| x.steps))
            .max()
            .unwrap_or(0);
        for j in 0..max_steps {
            let t_now = j as f64 * DT;
            rows.clear();
            for (t, run) in runs.iter().enumerate() {
                rows.extend(
                    (0..run.roll.len())
                        .filter(|&i| run.roll[i].steps > j)
                        .map(|i| (t, i)),
                );
            }
            input.clear();
            input.resize(rows.len() * rl, 0.0);
            let mut last_task = usize::MAX;
            let mut observed: [Option<Observed>; 2] = [None, None];
            for (k, &(t, i)) in rows.iter().enumerate() {
                let run = &mut runs[t];
                if t != last_task {
                    // The other vehicles, propagated at constant speed to this step.
                    observed = run.task.area.observed.map(|o| {
                        o.map(|o| Observed {
                            y: o.y + o.speed * t_now,
                            speed: o.speed,
                        })
                    });
                    last_task = t;
                }
                let r = &run.roll[i];
                let (cond, z) = input[k * rl..(k + 1) * rl].split_at_mut(cl);
                features::cvae_condition(
                    model,
                    &r.state,
                    &observed,
                    // Past T (evaluation roll-outs only) the decoder keeps seeing one step left.
                    if r.ttlc > t_now { r.ttlc - t_now } else { DT },
                    cond,
                );
                draw_z(&mut run.rng, z);
            }
            session.decode_into(rows.len(), &input, &mut actions)?;
            charge_call(&mut runs, rows.iter().map(|r| r.0));
            next.clear();
            next.resize(rows.len(), None);
            let check =
                |k: usize, actions: &[f32], next: &mut [Option<JointState>], runs: &[TaskRun]| {
                    let (t, i) = rows[k];
                    let a: [f32; N_ACTION] = std::array::from_fn(|c| actions[k * N_ACTION + c]);
                    match opts
                        .limits
                        .check(&runs[t].roll[i].state, &a, DT, &runs[t].footprints)
                    {
                        Ok(s) => {
                            next[k] = Some(s);
                            true
                        }
                        Err(_) => false,
                    }
                };
            bad.clear();
            bad.extend((0..rows.len()).filter(|&k| !check(k, &actions, &mut next, &runs)));
            let mut attempt = 0;
            while !bad.is_empty() && attempt < opts.max_step_redraws {
                attempt += 1;
                // The same conditions with fresh z.
                again.clear();
                again.resize(bad.len() * rl, 0.0);
                for (r, &k) in bad.iter().enumerate() {
                    let (t, i) = rows[k];
                    let run = &mut runs[t];
                    run.redraws.step += 1;
                    run.roll[i].step_redraws += 1;
                    let (cond, z) = again[r * rl..(r + 1) * rl].split_at_mut(cl);
                    cond.copy_from_slice(&input[k * rl..k * rl + cl]);
                    draw_z(&mut run.rng, z);
                }
                session.decode_into(bad.len(), &again, &mut redrawn)?;
                charge_call(&mut runs, bad.iter().map(|&k| rows[k].0));
                for (r, &k) in bad.iter().enumerate() {
                    actions[k * N_ACTION..(k + 1) * N_ACTION]
                        .copy_from_slice(&redrawn[r * N_ACTION..(r + 1) * N_ACTION]);
                }
                bad.retain(|&k| !check(k, &actions, &mut next, &runs));
            }
            for &k in &bad {
                // Redraws ran out: clamp into the limits; an overlap that remains marks the whole
                // trajectory for the outer redraw.
                let (t, i) = rows[k];
                let run = &mut runs[t];
                run.redraws.step_clamped += 1;
                let a: [f32; N_ACTION] = std::array::from_fn(|c| actions[k * N_ACTION + c]);
                let r = &mut run.roll[i];
                let a = opts.limits.clamp(&r.state, &a, DT);
                let s = kinematics::step(&r.state, &a, DT);
                let fp = run.footprints;
                if kinematics::overlap(s.x_pred, s.y_pred, fp.pred, s.x_ref, s.y_ref, fp.reference)
                {
                    r.overlapped = true;
                }
                next[k] = Some(s);
            }
            for (k, &(t, i)) in rows.iter().enumerate() {
                let r = &mut runs[t].roll[i];
                let s = next[k].unwrap_or(r.state);
                r.state = s;
                r.pred
                    .push([s.x_pred as f32, s.y_pred as f32, s.v_pred as f32]);
                r.reference
                    .push([s.x_ref as f32, s.y_ref as f32, s.v_ref as f32]);
            }
        }
        let last_round = round == opts.max_sample_redraws;
        for run in runs.iter_mut() {
            let mut still = Vec::new();
            let roll = std::mem::take(&mut run.roll);
            let pending = std::mem::take(&mut run.pending);
            for (r, slot) in roll.into_iter().zip(pending) {
                let fails_final = r.reached && {
                    // The state at step T: the last one, unless the roll-out ran past T.
                    let k = ttlc_steps(r.ttlc).min(r.pred.len()) - 1;
                    let ys = (r.pred[k][1] - r.reference[k][1]) as f64;
                    run.task.gmm.conditional_density_s_given_t(ys, r.ttlc)
                        < opts.final_density_epsilon
                };
                if (r.overlapped || fails_final) && !last_round {
                    if r.overlapped {
                        run.redraws.overlap += 1;
                    } else {
                        run.redraws.final_state += 1;
                    }
                    still.push(slot);
                } else {
                    if r.overlapped || fails_final {
                        run.redraws.exhausted += 1;
                    }
                    run.done[slot] = Some(r);
                }
            }
            run.pending = still;
        }
    }
    let mut by_task: Vec<Option<AreaSamples>> = tasks.iter().map(|_| None).collect();
    let mut runs_iter = runs.into_iter();
    for (slot, task) in by_task.iter_mut().zip(tasks) {
        if task.area.reference.is_none() {
            *slot = Some(AreaSamples {
                samples: vec![],
                redraws: Redraws::default(),
            });
            continue;
        }
        let Some(run) = runs_iter.next() else { break };
        let redraws = run.redraws;
        let samples = run
            .done
            .into_iter()
            .flatten()
            .map(|r| Trajectory {
                ttlc: r.ttlc,
                reached: r.reached,
                pred: r.pred,
                reference: r.reference,
                attempts: r.attempt,
                step_redraws: r.step_redraws,
            })
            .collect();
        *slot = Some(AreaSamples { samples, redraws });
    }
    Ok(by_task
        .into_iter()
        .map(|s| {
            s.unwrap_or(AreaSamples {
                samples: vec![],
                redraws: Redraws::default(),
            })
        })
        .collect())
}

/// Per-step mean and covariance of P's position over the samples still running at that step.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StepSummary {
    /// Time of each step (s).
    pub t: Vec<f32>,
    /// Samples contributing at each step.
    pub n: Vec<u32>,
    /// Mean lateral position.
    pub x: Vec<f32>,
    /// Mean longitudinal position.
    pub y: Vec<f32>,
    /// Covariance [xx, xy, yy] (population, divisor n).
    pub cov: Vec<[f32; 3]>,
}

/// Summarises P's position per step.
pub fn summarise(samples: &[Trajectory]) -> StepSummary {
    let steps = samples.iter().map(|s| s.pred.len()).max().unwrap_or(0);
    let mut out = StepSummary::default();
    for k in 0..steps {
        // Two passes over the samples still running at step k: means, then centred sums.
        let pts = || {
            samples
                .iter()
                .filter_map(move |s| s.pred.get(k))
                .map(|p| (p[0] as f64, p[1] as f64))
        };
        let (mut n, mut sx, mut sy) = (0usize, 0.0, 0.0);
        for (x, y) in pts() {
            n += 1;
            sx += x;
            sy += y;
        }
        let n_f = n as f64;
        let (mx, my) = (sx / n_f, sy / n_f);
        let (mut xx, mut xy, mut yy) = (0.0, 0.0, 0.0);
        for (x, y) in pts() {
            xx += (x - mx) * (x - mx);
            xy += (x - mx) * (y - my);
            yy += (y - my) * (y - my);
        }
        out.t.push(((k + 1) as f64 * DT) as f32);
        out.n.push(n as u32);
        out.x.push(mx as f32);
        out.y.push(my as f32);
        out.cov
            .push([(xx / n_f) as f32, (xy / n_f) as f32, (yy / n_f) as f32]);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn allocation_sums_to_ns_and_respects_threshold() {
        assert_eq!(
            allocate(&[0.5, 0.25, 0.0, 0.0, 0.25], 128, 0.01),
            vec![64, 32, 0, 0, 32]
        );
        // 1/3 each: 42.67 -> two areas get 43, by lower index on ties.
        assert_eq!(
            allocate(&[1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0, 0.0, 0.0], 128, 0.01),
            vec![43, 43, 42, 0, 0]
        );
        // 0.005 is under the threshold: its share goes to the others.
        let n = allocate(&[0.005, 0.495, 0.0, 0.0, 0.5], 100, 0.01);
        assert_eq!(n, vec![0, 50, 0, 0, 50]);
        for ns in [1usize, 7, 128, 1000] {
            let w = [0.11, 0.07, 0.31, 0.2, 0.31];
            let n = allocate(&w, ns, 0.01);
            assert_eq!(n.iter().sum::<usize>(), ns);
            for a in 0..5 {
                assert!((n[a] as f64 - w[a] * ns as f64).abs() < 1.0 + 1e-9);
            }
        }
        assert_eq!(allocate(&[0.0; 5], 128, 0.01), vec![0; 5]);
    }

    #[test]
    fn task_seeds_differ() {
        let mut seen = std::collections::HashSet::new();
        for t in 0..16 {
            for a in 0..5 {
                assert!(seen.insert(task_seed(42, t, a)));
            }
        }
        assert_ne!(task_seed(1, 0, 0), task_seed(2, 0, 0));
    }

    #[test]
    fn summary_by_hand() {
        let t = |xs: &[(f32, f32)]| Trajectory {
            ttlc: 1.0,
            reached: true,
            pred: xs.iter().map(|&(x, y)| [x, y, 0.0]).collect(),
            reference: vec![],
            attempts: 1,
            step_redraws: 0,
        };
        let s = summarise(&[t(&[(0.0, 0.0), (1.0, 2.0)]), t(&[(2.0, 2.0)])]);
        assert_eq!(s.n, vec![2, 1]);
        assert_eq!(s.x, vec![1.0, 1.0]);
        assert_eq!(s.y, vec![1.0, 2.0]);
        assert_eq!(s.cov[0], [1.0, 1.0, 1.0]);
        assert_eq!(s.cov[1], [0.0, 0.0, 0.0]);
    }
}
