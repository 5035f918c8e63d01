//! Algorithm 1 of the paper: sample joint trajectories of P and its reference vehicle.
//!
//! For each area with `n_a > 0` samples ([`allocate`]), every sample draws T from the area's
//! TTLC distribution and rolls out the whole horizon: with the area's decoder until it inserts
//! (at the first step at or after T where P's centre is past the lane mark; the
//! pass-without-time ablation, which does not see T, at the first step past the mark), then
//! with the keep decoder in the target lane — behind the reference for yield; for pass behind
//! the reference's leader (virtual if none), the reference now following P. Infeasible actions
//! are redrawn, and a sample is redrawn whole when its state at step T has density below
//! epsilon under p(y_s | y_t = T) or its vehicles still overlap. All rows of one decoder go
//! through it together, one call per step (plus one per redraw round of the rows that
//! failed). Every redo is bounded and counted. See docs/motion-models.md.
//!
//! Randomness comes from one ChaCha stream per (target, area) task seeded from the request seed,
//! so results do not depend on how tasks are spread over worker threads.

use crate::areas::{Agent, InsertionArea, LaneGeometry, MotionModel, NEIGHBOUR_RANGE_M};
use crate::cancel::Cancel;
use crate::cvae::{Decoder, DecoderSession};
use crate::ego_plan::EgoPath;
use crate::error::Result;
use crate::features::{
    self, ActionKind, JointState, N_ACTION, Observed, StateLayout, VehicleState,
};
use crate::gmm::{Gmm1, Gmm2};
use crate::kinematics::{self, Footprints, Limits};
use crate::scene::{DEFAULT_LENGTH_M, DEFAULT_WIDTH_M};
use rand::{RngExt, SeedableRng};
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

pub use crate::kinematics::{DT, SAMPLING_RATE_HZ};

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

/// One sampled joint trajectory; point k is at time (k + 1) * dt, over the whole horizon.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    /// The sampled time to lane change T (s); for keep, the horizon.
    pub ttlc: f64,
    /// Whether T falls within the horizon (the final-state check applied at step T).
    pub reached: bool,
    /// Index of the first point after the insertion into the target lane (points before it
    /// come from the lane-change model, from it on from the keep model); `None` for keep and
    /// for samples that did not insert within the horizon.
    pub insertion_step: Option<usize>,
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

/// Samples of one area.
#[derive(Debug, Clone, Default)]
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

/// The decoders a group of areas rolls out with.
#[derive(Clone, Copy)]
pub struct Decoders<'a> {
    /// The areas' motion model (the keep decoder itself for keep areas).
    pub area: &'a Decoder,
    /// The keep decoder, which carries lane-change samples on after their insertion; it must
    /// have the area decoder's layout.
    pub keep: &'a Decoder,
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
    /// Stream seed ([`task_seed`]).
    pub seed: u64,
    /// The ego's planned path, when the ego takes part in this area (as its reference, an
    /// observed vehicle, or the leader after a pass): the ego then follows it.
    pub ego: Option<&'a EgoPath>,
    /// T for every sample instead of a draw (a what-if).
    pub fixed_ttlc: Option<f64>,
    /// Whether the final-state check applies; off when a what-if forces the motion model, since
    /// SIMP's destination distribution describes the area's own model.
    pub final_check: bool,
}

/// Which motion a sample is in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    /// Changing lane with the area's decoder.
    Change,
    /// Keeping its lane behind the reference (keep areas; yield after the insertion).
    BehindReference,
    /// After a pass: P behind its new leader, the reference behind P.
    BehindNewLeader,
}

/// A decoder row: which pair of vehicles it moves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Role {
    /// P and the reference, with the area's decoder.
    Change,
    /// P behind the reference (keep decoder).
    PredBehindReference,
    /// P behind its new leader (keep decoder).
    PredBehindLeader,
    /// The reference behind P (keep decoder); only the follower's part of the action is used.
    ReferenceBehindPred,
}

impl Role {
    /// The (predicted, reference) pair of this row, picked from P's, the reference's and the
    /// new leader's values of anything (states, footprints).
    fn pair<T: Copy>(self, p: T, r: T, l: T) -> (T, T) {
        match self {
            Role::Change | Role::PredBehindReference => (p, r),
            Role::PredBehindLeader => (p, l),
            Role::ReferenceBehindPred => (r, p),
        }
    }
}

/// Why a trajectory must be drawn again.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Failure {
    Overlap,
    FinalState,
}

/// Per-sample roll-out bookkeeping.
struct Rollout {
    ttlc: f64,
    /// Step at which T falls (the final-state check), when within the horizon.
    check_step: Option<usize>,
    attempt: u32,
    step_redraws: u32,
    phase: Phase,
    p: VehicleState,
    r: VehicleState,
    /// P's new leader after a pass.
    l: VehicleState,
    /// Whether that leader is the ego, following its plan.
    leader_is_ego: bool,
    inserted: Option<usize>,
    failure: Option<Failure>,
    /// Stopped early to be drawn again.
    stopped: bool,
    pred: Vec<[f32; 3]>,
    reference: Vec<[f32; 3]>,
}

impl Rollout {
    fn joint(&self, role: Role) -> JointState {
        let (pred, reference) = role.pair(self.p, self.r, self.l);
        JointState { pred, reference }
    }

    fn apply(&mut self, role: Role, next: &JointState) {
        match role {
            Role::Change | Role::PredBehindReference => {
                self.p = next.pred;
                self.r = next.reference;
            }
            Role::PredBehindLeader => {
                self.p = next.pred;
                self.l = next.reference;
            }
            Role::ReferenceBehindPred => self.r = next.pred,
        }
    }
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
    /// P's leader after a pass: the reference's leader (None: a virtual one).
    new_leader: Option<Agent>,
    /// Whether the reference is the ego, following its plan.
    ego_ref: bool,
    /// Whether each observed vehicle is the ego.
    ego_obs: [bool; 2],
    /// Footprints of P, the reference and the new leader.
    fp_pred: (f64, f64),
    fp_ref: (f64, f64),
    fp_leader: (f64, f64),
    keep_geometry: LaneGeometry,
    ttlc: Gmm1,
    rng: ChaCha8Rng,
    redraws: Redraws,
    done: Vec<Option<Rollout>>,
    pending: Vec<usize>,
    roll: Vec<Rollout>,
}

impl TaskRun<'_, '_> {
    /// Draws T for one sample: the TTLC marginal, redrawn outside [dt, max_ttlc], then clamped.
    /// Keep has no lane change: T is the horizon.
    fn draw_ttlc(&mut self, keep: bool, horizon: f64, opts: &SamplerOptions) -> f64 {
        if keep {
            return horizon;
        }
        if let Some(t) = self.task.fixed_ttlc {
            return t;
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

    /// The lane geometry a row's condition and actions are expressed in: the area's for the
    /// lane change, the target lane's (unmirrored) for the keep rows after it.
    fn geometry(&self, role: Role) -> LaneGeometry {
        if role == Role::Change {
            self.task.area.geometry()
        } else {
            self.keep_geometry
        }
    }

    fn footprints(&self, role: Role) -> Footprints {
        let (pred, reference) = role.pair(self.fp_pred, self.fp_ref, self.fp_leader);
        Footprints {
            pred,
            reference,
            road: self.task.area.road_edges,
        }
    }

    /// P's new leader when a pass inserts at step `k`: the reference's leader (at constant
    /// speed, or on its plan if it is the ego) if it is still ahead of P, else a virtual one
    /// [`NEIGHBOUR_RANGE_M`] ahead; and whether it is the ego.
    fn leader_at(&self, p: &VehicleState, k: usize) -> (VehicleState, bool) {
        if let Some(path) = self.task.ego.filter(|_| self.ego_obs[1]) {
            let e = path.at(k);
            if e.y > p.y {
                return (e, true);
            }
        }
        let t = k as f64 * DT;
        let l = match self.new_leader {
            Some(a) if a.y + a.speed * t > p.y => VehicleState {
                x: a.x,
                y: a.y + a.speed * t,
                v: a.speed,
                vx: 0.0,
            },
            _ => VehicleState {
                x: self.keep_geometry.centre,
                y: p.y + NEIGHBOUR_RANGE_M,
                v: p.v,
                vx: 0.0,
            },
        };
        (l, false)
    }

    /// The next state (at step `k`) of a row's second vehicle when the ego's plan fixes it:
    /// the reference that is the ego, or the new leader that is.
    fn fixed_partner(&self, roll: &Rollout, role: Role, k: usize) -> Option<VehicleState> {
        let path = self.task.ego?;
        match role {
            Role::Change | Role::PredBehindReference if self.ego_ref => Some(path.at(k)),
            Role::PredBehindLeader if roll.leader_is_ego => Some(path.at(k)),
            _ => None,
        }
    }
}

/// One batch row: (task, roll-out index, role).
type Row = (usize, usize, Role);

/// One decoder's rows of a step and the buffers they go through, reused step after step.
#[derive(Default)]
struct Batch {
    rows: Vec<Row>,
    input: Vec<f32>,
    actions: Vec<f32>,
    next: Vec<Option<JointState>>,
    bad: Vec<usize>,
    again: Vec<f32>,
    redrawn: Vec<f32>,
}

/// Charges one decoder call to every task that has a row in it (rows are task-major).
fn charge_call(runs: &mut [TaskRun], tasks: impl Iterator<Item = usize>) {
    let mut last = usize::MAX;
    for t in tasks {
        if t != last {
            runs[t].redraws.decoder_calls += 1;
            last = t;
        }
    }
}

/// How one step's actions are read and checked: the decoder's layout and action kind under the
/// request's limits, into step `next_step`.
struct StepCheck<'a> {
    layout: StateLayout,
    kind: ActionKind,
    opts: &'a SamplerOptions,
    next_step: usize,
}

impl StepCheck<'_> {
    /// A row's action `a` (the decoder's output), in road coordinates.
    fn action(&self, (t, _, role): Row, a: &[f32], runs: &[TaskRun]) -> [f32; N_ACTION] {
        let a: [f32; N_ACTION] = std::array::from_fn(|c| a[c]);
        features::action_to_road(self.layout, runs[t].geometry(role).side, &a)
    }

    /// The row's next state if its action `a` is feasible.
    fn check(&self, row: Row, a: &[f32], runs: &[TaskRun]) -> Option<JointState> {
        let (t, i, role) = row;
        let a = self.action(row, a, runs);
        let run = &runs[t];
        let roll = &run.roll[i];
        let fixed = run.fixed_partner(roll, role, self.next_step);
        self.opts
            .limits
            .check_with(
                &roll.joint(role),
                &a,
                self.kind,
                DT,
                &run.footprints(role),
                fixed.as_ref(),
            )
            .ok()
    }
}

/// Row `k`'s action in a buffer of actions.
fn action_of(actions: &[f32], k: usize) -> &[f32] {
    &actions[k * N_ACTION..(k + 1) * N_ACTION]
}

impl Batch {
    /// Decodes this step's rows, redraws infeasible actions, clamps what is left, and leaves the
    /// next joint state of every row in `self.next`.
    fn run(
        &mut self,
        decoder: &Decoder,
        session: &mut DecoderSession<'_>,
        runs: &mut [TaskRun],
        j: usize,
        opts: &SamplerOptions,
        cancel: &Cancel,
    ) -> Result<()> {
        self.fill_conditions(decoder, runs, j);
        session.decode_into(self.rows.len(), &self.input, &mut self.actions)?;
        charge_call(runs, self.rows.iter().map(|r| r.0));
        let step = StepCheck {
            layout: decoder.layout(),
            kind: decoder.action_kind(),
            opts,
            next_step: j + 1,
        };
        self.next.clear();
        self.bad.clear();
        for (k, &row) in self.rows.iter().enumerate() {
            let next = step.check(row, action_of(&self.actions, k), runs);
            if next.is_none() {
                self.bad.push(k);
            }
            self.next.push(next);
        }
        self.redraw(decoder, session, runs, &step, cancel)?;
        self.clamp_the_rest(runs, &step);
        Ok(())
    }

    /// Writes every row's decoder input: its condition at step `j`, then a fresh z.
    fn fill_conditions(&mut self, decoder: &Decoder, runs: &mut [TaskRun], j: usize) {
        let t_now = j as f64 * DT;
        let (model, layout) = (decoder.kind(), decoder.layout());
        let (cl, rl) = (decoder.cond_len(), decoder.row_len());
        self.input.clear();
        self.input.resize(self.rows.len() * rl, 0.0);
        let mut last_task = usize::MAX;
        let mut observed: [Option<Observed>; 2] = [None, None];
        for (k, &(t, i, role)) in self.rows.iter().enumerate() {
            let run = &mut runs[t];
            if t != last_task {
                // The other vehicles, propagated at constant speed to this step; the ego on its
                // plan.
                observed = run.task.area.observed.map(|o| {
                    o.map(|o| Observed {
                        y: o.y + o.speed * t_now,
                        speed: o.speed,
                    })
                });
                if let Some(path) = run.task.ego {
                    for (o, is_ego) in observed.iter_mut().zip(run.ego_obs) {
                        if is_ego {
                            let e = path.at(j);
                            *o = Some(Observed { y: e.y, speed: e.v });
                        }
                    }
                }
                last_task = t;
            }
            let r = &run.roll[i];
            let geometry = run.geometry(role);
            let (cond, z) = self.input[k * rl..(k + 1) * rl].split_at_mut(cl);
            features::cvae_condition(
                model,
                layout,
                &r.joint(role),
                &geometry,
                &observed,
                // Past T the decoder keeps seeing one step left until P has crossed.
                (r.ttlc - t_now).max(DT),
                cond,
            );
            draw_z(&mut run.rng, z);
        }
    }

    /// Redraws the infeasible rows' actions (same conditions, fresh z) up to the step redraw
    /// bound; what stays infeasible is left in `self.bad`.
    fn redraw(
        &mut self,
        decoder: &Decoder,
        session: &mut DecoderSession<'_>,
        runs: &mut [TaskRun],
        step: &StepCheck<'_>,
        cancel: &Cancel,
    ) -> Result<()> {
        let (cl, rl) = (decoder.cond_len(), decoder.row_len());
        let mut attempt = 0;
        while !self.bad.is_empty() && attempt < step.opts.max_step_redraws {
            cancel.check()?;
            attempt += 1;
            self.again.clear();
            self.again.resize(self.bad.len() * rl, 0.0);
            for (q, &k) in self.bad.iter().enumerate() {
                let (t, i, _) = self.rows[k];
                let run = &mut runs[t];
                run.redraws.step += 1;
                run.roll[i].step_redraws += 1;
                let (cond, z) = self.again[q * rl..(q + 1) * rl].split_at_mut(cl);
                cond.copy_from_slice(&self.input[k * rl..k * rl + cl]);
                draw_z(&mut run.rng, z);
            }
            session.decode_into(self.bad.len(), &self.again, &mut self.redrawn)?;
            charge_call(runs, self.bad.iter().map(|&k| self.rows[k].0));
            for (q, &k) in self.bad.iter().enumerate() {
                self.actions[k * N_ACTION..(k + 1) * N_ACTION]
                    .copy_from_slice(action_of(&self.redrawn, q));
            }
            let (rows, actions, next) = (&self.rows, &self.actions, &mut self.next);
            self.bad.retain(|&k| {
                next[k] = step.check(rows[k], action_of(actions, k), runs);
                next[k].is_none()
            });
        }
        Ok(())
    }

    /// Redraws ran out: clamps what is left into the limits; an overlap that remains marks the
    /// whole trajectory for the outer redraw.
    fn clamp_the_rest(&mut self, runs: &mut [TaskRun], step: &StepCheck<'_>) {
        for &k in &self.bad {
            let (t, i, role) = self.rows[k];
            let a = step.action(self.rows[k], action_of(&self.actions, k), runs);
            let run = &mut runs[t];
            run.redraws.step_clamped += 1;
            let s = run.roll[i].joint(role);
            let fp = run.footprints(role);
            let clamped = step.opts.limits.clamp(&s, &a, step.kind, DT, &fp);
            let mut n = kinematics::step(&s, &clamped, step.kind, DT);
            if let Some(fixed) = run.fixed_partner(&run.roll[i], role, step.next_step) {
                n.reference = fixed;
            }
            if kinematics::overlaps(&n, &fp) {
                run.roll[i].failure.get_or_insert(Failure::Overlap);
            }
            self.next[k] = Some(n);
        }
    }
}

/// Runs Algorithm 1 for one area.
pub fn sample_area(
    task: &AreaTask<'_>,
    decoders: Decoders<'_>,
    opts: &SamplerOptions,
    cancel: &Cancel,
) -> Result<AreaSamples> {
    let mut out = sample_group(std::slice::from_ref(task), decoders, opts, cancel)?;
    Ok(out.pop().unwrap_or_default())
}

/// Runs Algorithm 1 for several areas that share a motion model, in lockstep: at every step
/// the rows of all their samples go through each decoder in one call. Each task keeps its own
/// random stream and draws in the same order as it would alone, so the result of a task does
/// not depend on which tasks share its group. Stops with `Error::Cancelled` within a step once
/// `cancel` is raised.
///
/// Rounds of whole-trajectory draws (at most `1 + max_sample_redraws`): `Group::start_round`
/// draws T and starts every pending sample; each step `Group::collect_rows` lists the decoder
/// rows, the two batches decode them, `Group::record_step` stores the points and checks the
/// final state and the insertion; `Group::end_round` keeps what passed and queues the rest
/// again; `Group::finish` returns the samples in task order.
pub fn sample_group(
    tasks: &[AreaTask<'_>],
    decoders: Decoders<'_>,
    opts: &SamplerOptions,
    cancel: &Cancel,
) -> Result<Vec<AreaSamples>> {
    let mut group = Group::new(tasks, decoders.area.kind());
    let mut area_session = decoders.area.session()?;
    let mut keep_session = if group.is_keep {
        None
    } else {
        Some(decoders.keep.session()?)
    };
    for round in 0..=opts.max_sample_redraws {
        if group.runs.iter().all(|r| r.pending.is_empty()) {
            break;
        }
        let last_round = round == opts.max_sample_redraws;
        let max_steps = group.start_round(round, opts);
        for j in 0..max_steps {
            cancel.check()?;
            group.collect_rows(j);
            if !group.change.rows.is_empty() {
                group.change.run(
                    decoders.area,
                    &mut area_session,
                    &mut group.runs,
                    j,
                    opts,
                    cancel,
                )?;
            }
            if !group.follow.rows.is_empty() {
                let session = keep_session.as_mut().unwrap_or(&mut area_session);
                group
                    .follow
                    .run(decoders.keep, session, &mut group.runs, j, opts, cancel)?;
            }
            group.record_step(j, last_round, opts);
        }
        group.end_round(last_round);
    }
    Ok(group.finish(tasks))
}

/// The tasks of one [`sample_group`] call and the two batches their rows go through.
struct Group<'t, 'a> {
    model: MotionModel,
    is_keep: bool,
    /// One per task that has a reference vehicle, in task order.
    runs: Vec<TaskRun<'t, 'a>>,
    /// Rows of the area's decoder (lane changes).
    change: Batch,
    /// Rows of the keep decoder (keep areas, and lane changes after their insertion).
    follow: Batch,
}

impl<'t, 'a> Group<'t, 'a> {
    fn new(tasks: &'t [AreaTask<'a>], model: MotionModel) -> Group<'t, 'a> {
        let is_keep = model == MotionModel::Keep;
        let footprint = |a: &Agent| (a.length, a.width);
        let runs = tasks
            .iter()
            .filter_map(|task| {
                let reference = task.area.reference?;
                let is_ego = |a: &Agent| task.ego.is_some_and(|e| a.is(e.id));
                Some(TaskRun {
                    task,
                    reference,
                    ego_ref: is_ego(&reference),
                    ego_obs: task.area.observed.map(|o| o.as_ref().is_some_and(is_ego)),
                    new_leader: task.area.observed[1].filter(|_| !is_keep),
                    fp_pred: footprint(&task.pred),
                    fp_ref: footprint(&reference),
                    fp_leader: task.area.observed[1]
                        .map(|a| footprint(&a))
                        .unwrap_or((DEFAULT_LENGTH_M, DEFAULT_WIDTH_M)),
                    keep_geometry: LaneGeometry {
                        side: 1.0,
                        centre: task.area.target_lane_centre,
                        mark: None,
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
        Group {
            model,
            is_keep,
            runs,
            change: Batch::default(),
            follow: Batch::default(),
        }
    }

    /// Draws T for every pending sample and starts its roll-out from the scene; returns the
    /// longest horizon (in steps) among the tasks that roll out this round.
    fn start_round(&mut self, round: u32, opts: &SamplerOptions) -> usize {
        let is_keep = self.is_keep;
        for run in self.runs.iter_mut() {
            let h = run.task.horizon_steps;
            let mut roll = Vec::with_capacity(run.pending.len());
            for _ in 0..run.pending.len() {
                let ttlc = run.draw_ttlc(is_keep, h as f64 * DT, opts);
                let t_steps = if is_keep { h } else { ttlc_steps(ttlc) };
                roll.push(Rollout {
                    ttlc,
                    check_step: (t_steps <= h).then_some(t_steps),
                    attempt: round + 1,
                    step_redraws: 0,
                    phase: if is_keep {
                        Phase::BehindReference
                    } else {
                        Phase::Change
                    },
                    p: VehicleState::of(&run.task.pred),
                    r: VehicleState::of(&run.reference),
                    l: VehicleState::default(),
                    leader_is_ego: false,
                    inserted: None,
                    failure: None,
                    stopped: false,
                    pred: Vec::with_capacity(h),
                    reference: Vec::with_capacity(h),
                });
            }
            run.roll = roll;
        }
        self.runs
            .iter()
            .filter(|r| !r.roll.is_empty())
            .map(|r| r.task.horizon_steps)
            .max()
            .unwrap_or(0)
    }

    /// The decoder rows of step `j`: a lane change's with the area's decoder until its
    /// insertion, then the keep decoder's (after a pass, two rows: P behind its new leader and
    /// the reference behind P).
    fn collect_rows(&mut self, j: usize) {
        self.change.rows.clear();
        self.follow.rows.clear();
        for (t, run) in self.runs.iter().enumerate() {
            if j >= run.task.horizon_steps {
                continue;
            }
            for (i, r) in run.roll.iter().enumerate().filter(|(_, r)| !r.stopped) {
                match r.phase {
                    Phase::Change => self.change.rows.push((t, i, Role::Change)),
                    Phase::BehindReference => {
                        self.follow.rows.push((t, i, Role::PredBehindReference))
                    }
                    Phase::BehindNewLeader => {
                        self.follow.rows.push((t, i, Role::PredBehindLeader));
                        // A reference that is the ego follows its plan, not the keep decoder.
                        if !run.ego_ref {
                            self.follow.rows.push((t, i, Role::ReferenceBehindPred));
                        }
                    }
                }
            }
        }
    }

    /// Applies the decoded states of step `j`, stores the points, checks the final state at T
    /// and the insertion, and stops failed samples unless this is their last round.
    fn record_step(&mut self, j: usize, last_round: bool, opts: &SamplerOptions) {
        for batch in [&self.change, &self.follow] {
            for (k, &(t, i, role)) in batch.rows.iter().enumerate() {
                if let Some(n) = batch.next[k] {
                    self.runs[t].roll[i].apply(role, &n);
                }
            }
        }
        let model = self.model;
        let step = j + 1;
        for run in self.runs.iter_mut() {
            if j >= run.task.horizon_steps {
                continue;
            }
            let geometry = run.task.area.geometry();
            let ego_ref = run.task.ego.filter(|_| run.ego_ref);
            let mut roll = std::mem::take(&mut run.roll);
            for r in roll.iter_mut().filter(|r| !r.stopped) {
                if let Some(path) = ego_ref {
                    r.r = path.at(step);
                }
                r.pred.push([r.p.x as f32, r.p.y as f32, r.p.v as f32]);
                r.reference.push([r.r.x as f32, r.r.y as f32, r.r.v as f32]);
                if run.task.final_check && r.check_step == Some(step) {
                    let ys = r.p.y - r.r.y;
                    if run.task.gmm.conditional_density_s_given_t(ys, r.ttlc)
                        < opts.final_density_epsilon
                    {
                        r.failure.get_or_insert(Failure::FinalState);
                    }
                }
                if r.phase == Phase::Change {
                    let timed = !model.uses_time() || r.check_step.is_some_and(|c| step >= c);
                    let crossed = geometry
                        .mark
                        .is_some_and(|m| geometry.side * (r.p.x - m) >= 0.0);
                    if timed && crossed {
                        r.inserted = Some(step);
                        if model == MotionModel::Yield {
                            r.phase = Phase::BehindReference;
                        } else {
                            r.phase = Phase::BehindNewLeader;
                            (r.l, r.leader_is_ego) = run.leader_at(&r.p, step);
                        }
                    }
                }
                // A failed sample stops at once unless this is its last chance.
                if r.failure.is_some() && !last_round {
                    r.stopped = true;
                }
            }
            run.roll = roll;
        }
    }

    /// Keeps the samples that passed (or ran out of rounds) and queues the others again.
    fn end_round(&mut self, last_round: bool) {
        for run in self.runs.iter_mut() {
            let mut still = Vec::new();
            let roll = std::mem::take(&mut run.roll);
            let pending = std::mem::take(&mut run.pending);
            for (r, slot) in roll.into_iter().zip(pending) {
                match r.failure {
                    Some(f) if !last_round => {
                        match f {
                            Failure::Overlap => run.redraws.overlap += 1,
                            Failure::FinalState => run.redraws.final_state += 1,
                        }
                        still.push(slot);
                    }
                    f => {
                        run.redraws.exhausted += f.is_some() as u64;
                        run.done[slot] = Some(r);
                    }
                }
            }
            run.pending = still;
        }
    }

    /// The samples of every task, in task order (none for a task without a reference).
    fn finish(self, tasks: &[AreaTask<'_>]) -> Vec<AreaSamples> {
        let mut runs_iter = self.runs.into_iter();
        let mut out = Vec::with_capacity(tasks.len());
        for task in tasks {
            if task.area.reference.is_none() {
                out.push(AreaSamples::default());
                continue;
            }
            let Some(run) = runs_iter.next() else { break };
            let samples = run
                .done
                .into_iter()
                .flatten()
                .map(|r| Trajectory {
                    ttlc: r.ttlc,
                    reached: r.check_step.is_some(),
                    insertion_step: r.inserted,
                    pred: r.pred,
                    reference: r.reference,
                    attempts: r.attempt,
                    step_redraws: r.step_redraws,
                })
                .collect();
            out.push(AreaSamples {
                samples,
                redraws: run.redraws,
            });
        }
        out.resize_with(tasks.len(), AreaSamples::default);
        out
    }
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
            insertion_step: None,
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
