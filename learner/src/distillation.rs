//! The teacher-student step (paper Sec. III-E and V-D) as an algorithm, after rsl_rl's
//! `algorithms/distillation.py`: DAgger (Ross et al. 2011) trains the student
//! pi_s(a | o_prop history) ([`warl_policy::Student`]) to output the WARL teacher's mean
//! joint action in the states the student itself visits.
//!
//! Per iteration the caller steps its robots `steps_per_iteration` times, each step through
//! [`Distillation::act`] (the teacher's action with probability beta, 1 -> 0 over
//! `beta_iterations`, else the student's; every visited state is recorded with the
//! teacher's label), then calls [`Distillation::update`]: the rows of the last
//! `dataset_iterations` iterations are regressed on with Adam, squared error, zero where
//! student and teacher both lie beyond eq. (2)'s saturation on the same side. The
//! environment stays with the caller (`warl distill`), as rsl_rl's runner keeps it.

use std::collections::VecDeque;

use candle_core::{Device, Tensor};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use warl_policy::mlp::with_slice;
use warl_policy::student::MAX_HISTORY;
use warl_policy::{OdometrySource, Student, StudentDims};

use crate::adam::Adam;
use crate::error::{check_len, LearnerError, Result};

/// Sanity bound for the config (a crafted file must not allocate terabytes).
const MAX_ENVS: usize = 65536;

/// `[distill]` in the training config: the teacher-student step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DistillConfig {
    /// o_prop steps the student sees, newest last (1: the paper's pi_s(a | o_prop) as
    /// written; a history lets it infer what o_priv held, e.g. the base velocity).
    pub history: usize,
    pub hidden: Vec<usize>,
    pub learning_rate: f32,
    /// DAgger iterations, each `steps_per_iteration` policy steps of every robot.
    pub iterations: u64,
    pub steps_per_iteration: usize,
    pub envs: usize,
    /// Passes over the dataset per iteration, in minibatches of `minibatch` rows.
    pub epochs: usize,
    pub minibatch: usize,
    /// The dataset keeps the rows of the last this many iterations (DAgger aggregates; a
    /// window bounds the memory).
    pub dataset_iterations: usize,
    /// DAgger's beta: the probability that a robot executes the teacher's action instead of
    /// the student's falls linearly from 1 to 0 over this many iterations (0: the student
    /// acts from the start).
    pub beta_iterations: u64,
    /// The student is told the episode's command (`warl_sim::task::COMMAND_DIM`: the goal
    /// offset, 0 when staying in place), as a real robot is. Without it the stay-in-place
    /// episodes and the goal ones start from the same o_prop history with opposite labels.
    pub command: bool,
    /// The student carries an estimator of the base linear velocity (o_priv's last entries,
    /// which o_prop lacks), trained by regression beside the policy and fed to it (Ji et al.
    /// 2022); see [`warl_policy::Student`].
    pub estimator: bool,
    /// The estimator's hidden layers.
    pub estimator_hidden: Vec<usize>,
    /// What the command slot holds after the start: `off` (the paper: no position signal;
    /// the start's goal offset throughout), `measured` (the offset to p* from odometry on
    /// the measured base velocity, [`warl_policy::odometry`]; a deviation, needs `command`)
    /// or `pose` (that offset, then the attitude error to q* from the same integrator: the
    /// command slot grows to 6; a deviation, needs `command`).
    pub odometry: OdometrySource,
    /// Uniform noise on the o_prop the student reads while it is distilled (never on the
    /// teacher's observation, the estimator's target or the odometry): this level times
    /// legged_gym's `noise_scales` per segment (`warl distill`'s `O_PROP_NOISE`: 0.2 rad/s on
    /// the body rates, 0.05 on the projected gravity, 0.01 rad on the joint positions, 1.5
    /// rad/s on the joint velocities). 0, the default, is the paper's (silent) rule; a
    /// deviation for sim2sim (docs/deviations.md, "Teacher-student").
    pub observation_noise: f32,
    /// A per-episode offset on the joint positions the student reads while it is distilled:
    /// every joint's reading is shifted by one draw, uniform in +-this (rad), held for the
    /// episode and drawn anew at each start (an encoder's calibration error, where
    /// `observation_noise` is fresh every step and averages out over the history). The two
    /// engines' settled stances differ by ~0.045 rad RMS per joint with both robots still
    /// (results/sim2sim/README.md, session 42), which per-step noise of +-0.02 rad never
    /// showed the student. 0, the default, is the paper's rule; a deviation for sim2sim
    /// (docs/deviations.md, "Teacher-student").
    pub joint_offset_rad: f32,
    /// The student reads the measured base linear velocity (body frame, m/s, as a robot's
    /// state estimator reports it: o_priv's last segment, raw) after the command, with
    /// uniform noise of +-0.1 m/s times `observation_noise` (legged_gym's `lin_vel` scale).
    /// false, the default, is the paper's pi_s(a | o_prop); a deviation for sim2sim
    /// (docs/deviations.md, "Teacher-student"). Excludes `estimator` (which infers it).
    pub measured_velocity: bool,
    /// lambda_T of CAPS's temporal smoothness (Mysore et al. 2021): the loss adds lambda_T
    /// times the mean squared change of the student's joint action between consecutive steps
    /// of one robot (each action clamped to eq. (2)'s bound first, as the targets are). The
    /// teachers alternate their targets every step at the stand, which MuJoCo's soft
    /// contacts turn into a rocking base (results/sim2sim/README.md, "The stance chatter");
    /// a student asked to be smooth need not copy that. 0, the default, is the paper's plain
    /// imitation; a deviation for sim2sim (docs/deviations.md, "Teacher-student").
    /// With an estimator the previous step's action reads the estimator's output for that
    /// step; the estimator still learns from its own target only.
    pub temporal_smoothness: f32,
}

impl Default for DistillConfig {
    fn default() -> Self {
        Self {
            history: 25,
            hidden: vec![512, 256, 128],
            learning_rate: 5e-4,
            iterations: 300,
            steps_per_iteration: 48,
            envs: 256,
            epochs: 1,
            minibatch: 4096,
            dataset_iterations: 16,
            beta_iterations: 60,
            command: true,
            estimator: false,
            estimator_hidden: vec![256, 128],
            odometry: OdometrySource::Off,
            observation_noise: 0.0,
            joint_offset_rad: 0.0,
            measured_velocity: false,
            temporal_smoothness: 0.0,
        }
    }
}

impl DistillConfig {
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, why: &str| {
            Err(LearnerError::InvalidInput(format!(
                "distill.{field}: {why}"
            )))
        };
        if !(1..=MAX_HISTORY).contains(&self.history) {
            return bad("history", &format!("must be in 1..={MAX_HISTORY}"));
        }
        if self.envs > MAX_ENVS {
            return bad("envs", &format!("must be at most {MAX_ENVS}"));
        }
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            return bad("hidden", "needs at least one layer, each of width > 0");
        }
        if self.estimator
            && (self.estimator_hidden.is_empty() || self.estimator_hidden.contains(&0))
        {
            return bad(
                "estimator_hidden",
                "needs at least one layer, each of width > 0",
            );
        }
        if !self.odometry.is_off() && !self.command {
            return bad(
                "odometry",
                "the odometry's offset to p* goes into the command slot: needs `command = true`",
            );
        }
        if self.measured_velocity && self.estimator {
            return bad(
                "measured_velocity",
                "the student is given the velocity the estimator would infer: set `estimator = false`",
            );
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return bad("learning_rate", "must be finite and > 0");
        }
        if !(self.temporal_smoothness.is_finite()
            && (0.0..=100.0).contains(&self.temporal_smoothness))
        {
            return bad("temporal_smoothness", "must be in [0, 100]");
        }
        if !(self.observation_noise.is_finite() && (0.0..=5.0).contains(&self.observation_noise)) {
            return bad(
                "observation_noise",
                "must be in [0, 5] (a level on legged_gym's scales)",
            );
        }
        if !(self.joint_offset_rad.is_finite() && (0.0..=0.5).contains(&self.joint_offset_rad)) {
            return bad("joint_offset_rad", "must be in [0, 0.5] rad");
        }
        for (f, v) in [
            ("iterations", self.iterations as usize),
            ("steps_per_iteration", self.steps_per_iteration),
            ("envs", self.envs),
            ("epochs", self.epochs),
            ("minibatch", self.minibatch),
            ("dataset_iterations", self.dataset_iterations),
        ] {
            if v == 0 {
                return bad(f, "must be at least 1");
            }
        }
        Ok(())
    }

    /// DAgger's beta at `iteration` (eq. of Ross et al. 2011 with a linear schedule).
    pub fn beta(&self, iteration: u64) -> f32 {
        if iteration >= self.beta_iterations {
            0.0
        } else {
            1.0 - iteration as f32 / self.beta_iterations as f32
        }
    }
}

/// One DAgger iteration's figures, from [`Distillation::update`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DistillStats {
    /// Mean squared error to the teacher over this iteration's new rows, before training on
    /// them (the student's error on the states it just visited: DAgger's test error).
    pub loss_new: f32,
    /// Mean training loss over this iteration's minibatches.
    pub loss_train: f32,
    /// Rows in the aggregated dataset after this iteration's were added.
    pub dataset_rows: usize,
    /// The estimator's mean squared error over this iteration's new rows, before training
    /// on them (None: no estimator).
    pub estimate_loss_new: Option<f32>,
    /// The student's mean squared action change between consecutive steps over this
    /// iteration's new rows, before training (the quantity `temporal_smoothness` weighs;
    /// measured whether or not it is on).
    pub action_change_new: f32,
}

/// Rows of one iteration: student inputs, teacher labels, estimator targets, and each row's
/// predecessor (the same robot's row one step earlier in this iteration, [`NO_PREV`] at the
/// iteration's first step and after an episode ended).
#[derive(Debug, Default)]
struct Rows {
    x: Vec<f32>,
    y: Vec<f32>,
    v: Vec<f32>,
    prev: Vec<u32>,
}

/// A row without a predecessor.
const NO_PREV: u32 = u32::MAX;

/// DAgger: the student, its optimiser, the aggregated dataset and the mixing of actions.
#[derive(Debug)]
pub struct Distillation {
    cfg: DistillConfig,
    student: Student,
    adam: Adam,
    saturation: Option<f32>,
    /// This iteration's rows, not yet trained on.
    pending: Rows,
    /// Where the last [`Self::act`]'s rows start in `pending`, and for how many robots.
    last_act: Option<(usize, usize)>,
    /// Robots whose episode ended since the last [`Self::act`] ([`Self::episodes_ended`]).
    ended: Vec<bool>,
    dataset: VecDeque<Rows>,
    /// One stream for the mixing and the minibatch shuffles, in that order.
    rng: ChaCha8Rng,
    iteration: u64,
}

impl Distillation {
    /// A fresh student of `dims` (weights seeded by `seed`). `saturation`: the action
    /// magnitude beyond which the environment saturates (eq. (2): |lambda a| = 1, so
    /// `1 / lambda`). With it the regression error is `y - clamp(t)`, and 0 where student
    /// and teacher are both beyond the bound on the same side: they command the same joint
    /// target. Clipping the labels alone made the fitted means fall short of the bound
    /// exactly where the teacher pushes hardest (the jump), and the student stopped jumping.
    pub fn new(
        cfg: DistillConfig,
        dims: StudentDims,
        saturation: Option<f32>,
        seed: u64,
    ) -> Result<Self> {
        cfg.validate()?;
        let student = Student::new(dims, &cfg.hidden, &cfg.estimator_hidden, seed)?;
        Ok(Self {
            adam: Adam::new(cfg.learning_rate),
            cfg,
            student,
            saturation,
            pending: Rows::default(),
            last_act: None,
            ended: Vec::new(),
            dataset: VecDeque::new(),
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x5EED),
            iteration: 0,
        })
    }

    /// Continues from `student`, an earlier distillation's (`warl distill --init`), as if
    /// `iteration` DAgger iterations had passed: beta resumes its schedule there. Its dims
    /// and every layer's size must be this one's. Adam restarts and the dataset starts empty
    /// (a student file keeps neither): the first iterations re-aggregate states.
    pub fn warm_start(&mut self, student: Student, iteration: u64) -> Result<()> {
        let shapes = |s: &Student| -> Result<Vec<(usize, usize)>> {
            let mut v: Vec<(usize, usize)> =
                s.layers()?.iter().map(|l| (l.in_dim, l.out_dim)).collect();
            v.extend(s.estimator_layers()?.iter().map(|l| (l.in_dim, l.out_dim)));
            Ok(v)
        };
        let (have, want) = (shapes(&student)?, shapes(&self.student)?);
        if student.dims() != self.student.dims() || have != want {
            return Err(LearnerError::InvalidInput(format!(
                "warm start: the student has dims {:?} and layers {have:?}, this distillation {:?} and {want:?} (history, command, estimator or hidden sizes differ)",
                student.dims(),
                self.student.dims()
            )));
        }
        self.student = student;
        self.iteration = iteration;
        Ok(())
    }

    pub fn config(&self) -> &DistillConfig {
        &self.cfg
    }

    pub fn student(&self) -> &Student {
        &self.student
    }

    /// Iterations completed ([`Self::update`] calls).
    pub fn iteration(&self) -> u64 {
        self.iteration
    }

    /// This iteration's beta.
    pub fn beta(&self) -> f32 {
        self.cfg.beta(self.iteration)
    }

    /// One policy step of `n` robots: records each robot's student input row (`inputs`,
    /// `n x input_dim`) with the teacher's label (`teacher`, `n x num_joints`) and the
    /// estimator's target (`estimate`, `n x estimate_dim`: empty without an estimator), and
    /// returns the actions to execute, robot by robot the teacher's with probability beta,
    /// else the student's.
    pub fn act(
        &mut self,
        inputs: &[f32],
        teacher: &[f32],
        estimate: &[f32],
        n: usize,
    ) -> Result<Vec<f32>> {
        let d = self.student.dims();
        check_len("teacher actions", teacher.len(), n * d.num_joints)?;
        check_len("estimator targets", estimate.len(), n * d.estimate_dim)?;
        let nj = d.num_joints;
        let beta = self.beta();
        let mut actions = self.student.act(inputs, n)?;
        let start = self.pending.y.len() / nj;
        for i in 0..n {
            let prev = match self.last_act {
                Some((s, m)) if m == n && !self.ended.get(i).copied().unwrap_or(false) => {
                    (s + i) as u32
                }
                _ => NO_PREV,
            };
            self.pending.prev.push(prev);
        }
        self.last_act = Some((start, n));
        self.ended.clear();
        self.pending.x.extend_from_slice(inputs);
        self.pending.y.extend_from_slice(teacher);
        self.pending.v.extend_from_slice(estimate);
        for i in 0..n {
            if beta > 0.0 && self.rng.random::<f32>() < beta {
                actions[i * nj..(i + 1) * nj].copy_from_slice(&teacher[i * nj..(i + 1) * nj]);
            }
        }
        Ok(actions)
    }

    /// Robots whose episode ended in the step after the last [`Self::act`] (`ended[i]`):
    /// their next row has no predecessor for the temporal smoothness.
    pub fn episodes_ended(&mut self, ended: &[bool]) {
        self.ended.clear();
        self.ended.extend_from_slice(ended);
    }

    /// Ends the iteration: adds its rows to the dataset (dropping the oldest iteration
    /// beyond `dataset_iterations`) and trains `epochs` passes over it in shuffled
    /// minibatches of `minibatch` rows.
    pub fn update(&mut self) -> Result<DistillStats> {
        let d = self.student.dims();
        let (din, nj, ed) = (d.input_dim(), d.num_joints, d.estimate_dim);
        let new = std::mem::take(&mut self.pending);
        let rows = new.y.len() / nj;
        if rows == 0 {
            return Err(LearnerError::InvalidInput(
                "distillation update: no rows recorded since the last one (call act first)".into(),
            ));
        }
        self.last_act = None;
        // One forward over the new rows for both figures (as `loss` computes it).
        let y = self.student.act(&new.x, rows)?;
        let loss_new = mse(&y, &new.y, self.saturation);
        let pairs: Vec<(usize, usize)> = (0..rows)
            .filter(|&r| new.prev[r] != NO_PREV)
            .map(|r| (r, new.prev[r] as usize))
            .collect();
        let action_change_new = action_change(&y, &pairs, nj, self.saturation);
        let estimate_loss_new = self.estimate_loss(&new.x, &new.v, rows)?;
        self.dataset.push_back(new);
        while self.dataset.len() > self.cfg.dataset_iterations {
            self.dataset.pop_front();
        }
        let mut index: Vec<(usize, usize)> = self
            .dataset
            .iter()
            .enumerate()
            .flat_map(|(k, b)| (0..b.y.len() / nj).map(move |r| (k, r)))
            .collect();
        let dataset_rows = index.len();
        let (mut loss_sum, mut batches) = (0.0f64, 0usize);
        let mut batch = Rows::default();
        let smooth = self.cfg.temporal_smoothness > 0.0;
        let (mut x_prev, mut linked) = (Vec::new(), Vec::new());
        for _ in 0..self.cfg.epochs {
            index.shuffle(&mut self.rng);
            for chunk in index.chunks(self.cfg.minibatch) {
                batch.x.clear();
                batch.y.clear();
                batch.v.clear();
                x_prev.clear();
                linked.clear();
                for (j, &(k, r)) in chunk.iter().enumerate() {
                    let b = &self.dataset[k];
                    batch.x.extend_from_slice(&b.x[r * din..(r + 1) * din]);
                    batch.y.extend_from_slice(&b.y[r * nj..(r + 1) * nj]);
                    batch.v.extend_from_slice(&b.v[r * ed..(r + 1) * ed]);
                    if smooth && b.prev[r] != NO_PREV {
                        let p = b.prev[r] as usize;
                        x_prev.extend_from_slice(&b.x[p * din..(p + 1) * din]);
                        linked.push(j);
                    }
                }
                let prev = smooth.then_some((&x_prev[..], &linked[..]));
                loss_sum +=
                    self.train_step_with(&batch.x, &batch.y, &batch.v, chunk.len(), prev)? as f64;
                batches += 1;
            }
        }
        self.iteration += 1;
        Ok(DistillStats {
            loss_new,
            loss_train: (loss_sum / batches.max(1) as f64) as f32,
            dataset_rows,
            estimate_loss_new,
            action_change_new,
        })
    }

    /// Mean squared error to `target` (`n x num_joints`), without a step.
    pub fn loss(&self, x: &[f32], target: &[f32], n: usize) -> Result<f32> {
        check_len(
            "student target",
            target.len(),
            n * self.student.dims().num_joints,
        )?;
        let y = self.student.act(x, n)?;
        Ok(mse(&y, target, self.saturation))
    }

    /// The estimator's mean squared error to `target` (`n x estimate_dim`), without a step
    /// (None: no estimator).
    pub fn estimate_loss(&self, x: &[f32], target: &[f32], n: usize) -> Result<Option<f32>> {
        if self.student.estimator().is_none() {
            return Ok(None);
        }
        let d = self.student.dims();
        check_len("estimator target", target.len(), n * d.estimate_dim)?;
        Ok(Some(mse(&self.student.estimate(x, n)?, target, None)))
    }

    /// One Adam step on the mean squared error to `target` (and, with an estimator, on its
    /// error to `estimate`); returns the action loss before it. The policy reads the
    /// estimator's output as it acts, so it learns to act on the estimate it will get; the
    /// estimator learns from its own target only (no gradient from the action loss).
    pub fn train_step(
        &mut self,
        x: &[f32],
        target: &[f32],
        estimate: &[f32],
        n: usize,
    ) -> Result<f32> {
        self.train_step_with(x, target, estimate, n, None)
    }

    /// [`Self::train_step`], and with `prev` (`(x_prev, linked)`: the inputs one step
    /// earlier of the rows `linked` names, in that order) the temporal smoothness term,
    /// `temporal_smoothness` times the mean squared clamped action change of those pairs,
    /// its gradient through both steps' forward passes (CAPS's L_T).
    pub fn train_step_with(
        &mut self,
        x: &[f32],
        target: &[f32],
        estimate: &[f32],
        n: usize,
        prev: Option<(&[f32], &[usize])>,
    ) -> Result<f32> {
        let d = self.student.dims();
        if let Some((xp, linked)) = prev {
            check_len("previous inputs", xp.len(), linked.len() * d.input_dim())?;
            if let Some(&j) = linked.iter().find(|&&j| j >= n) {
                return Err(LearnerError::InvalidInput(format!(
                    "temporal smoothness: linked row {j} of a batch of {n}"
                )));
            }
        }
        let nj = d.num_joints;
        check_len("student target", target.len(), n * nj)?;
        check_len("estimator target", estimate.len(), n * d.estimate_dim)?;
        for (what, t) in [("student target", target), ("estimator target", estimate)] {
            if let Some(i) = t.iter().position(|v| !v.is_finite()) {
                return Err(LearnerError::InvalidInput(format!(
                    "{what}: non-finite value at {i}"
                )));
            }
        }
        let mut params = Vec::new();
        let mut grads = Vec::new();
        let input = match self.student.estimator() {
            None => self.student.input(x, n)?,
            Some(est) => {
                let (v, tape) = est.forward_train(&self.student.history_input(x, n)?)?;
                let v = with_slice(&v, |s| s.to_vec())?;
                let k = 2.0 / v.len().max(1) as f32;
                let dv: Vec<f32> = v.iter().zip(estimate).map(|(a, b)| k * (a - b)).collect();
                let dv = Tensor::from_vec(dv, (n, d.estimate_dim), &Device::Cpu)?;
                push_grads(&mut grads, est.backward(&tape, &dv)?)?;
                params.extend(
                    est.named_vars()
                        .into_iter()
                        .map(|(name, var)| (format!("estimator.{name}"), var)),
                );
                self.student.policy_input(x, &v, n)?
            }
        };
        let mlp = self.student.mlp();
        // With the smoothness term the previous steps' rows ride in the same pass, after
        // this batch's: one forward, one backward.
        let (input, m) = match prev {
            Some((xp, linked)) if !linked.is_empty() => {
                let m = linked.len();
                let before = match self.student.estimator() {
                    None => self.student.input(xp, m)?,
                    Some(_) => self
                        .student
                        .policy_input(xp, &self.student.estimate(xp, m)?, m)?,
                };
                (Tensor::cat(&[&input, &before], 0)?, m)
            }
            _ => (input, 0),
        };
        let (y, tape) = mlp.forward_train(&input)?;
        let y = with_slice(&y, |s| s.to_vec())?;
        let loss = mse(&y[..n * nj], target, self.saturation);
        // d/dy mean((y - t)^2) = 2 (y - t) / (n * num_joints).
        let k = 2.0 / (n * nj) as f32;
        let mut dy: Vec<f32> = y[..n * nj]
            .iter()
            .zip(target)
            .map(|(a, b)| k * err(*a, *b, self.saturation))
            .collect();
        dy.resize((n + m) * nj, 0.0);
        if let Some((_, linked)) = prev.filter(|_| m > 0) {
            // lambda_T mean((c(y_t) - c(y_{t-1}))^2), c the clamp to the bound: the gradient
            // flows where an action is inside it.
            let (lam, sat) = (self.cfg.temporal_smoothness, self.saturation);
            let k = 2.0 * lam / (m * nj) as f32;
            for (q, &j) in linked.iter().enumerate() {
                for a in 0..nj {
                    let (now, before) = (y[j * nj + a], y[(n + q) * nj + a]);
                    let diff = clamp(now, sat) - clamp(before, sat);
                    dy[j * nj + a] += k * diff * inside(now, sat);
                    dy[(n + q) * nj + a] -= k * diff * inside(before, sat);
                }
            }
        }
        let dy = Tensor::from_vec(dy, (n + m, nj), &Device::Cpu)?;
        push_grads(&mut grads, mlp.backward(&tape, &dy)?)?;
        params.extend(mlp.named_vars());
        self.adam.step(&params, &grads)?;
        Ok(loss)
    }
}

/// Appends each layer's weight and bias gradients, in [`warl_policy::mlp::Mlp::named_vars`]'s
/// order (what [`Adam::step`] pairs them with).
fn push_grads(grads: &mut Vec<Vec<f32>>, layers: Vec<warl_policy::mlp::LayerGrad>) -> Result<()> {
    for g in layers {
        grads.push(with_slice(&g.weight, |s| s.to_vec())?);
        grads.push(g.bias);
    }
    Ok(())
}

/// The DAgger loss: mean squared student-minus-teacher action error, zero where both lie
/// beyond `saturation` on the same side (eq. (2) clips them to the same target). Public so
/// that `warl eval --teacher` measures a student's imitation error in the same units.
pub fn mse(y: &[f32], t: &[f32], saturation: Option<f32>) -> f32 {
    let s: f64 = y
        .iter()
        .zip(t)
        .map(|(a, b)| (err(*a, *b, saturation) as f64).powi(2))
        .sum();
    (s / y.len().max(1) as f64) as f32
}

/// Mean squared clamped action change over `pairs` (row, its predecessor) of `y`
/// (`rows x nj`); 0 without pairs.
fn action_change(y: &[f32], pairs: &[(usize, usize)], nj: usize, saturation: Option<f32>) -> f32 {
    let s: f64 = pairs
        .iter()
        .flat_map(|&(r, p)| {
            (0..nj).map(move |a| {
                (clamp(y[r * nj + a], saturation) - clamp(y[p * nj + a], saturation)) as f64
            })
        })
        .map(|d| d * d)
        .sum();
    (s / (pairs.len() * nj).max(1) as f64) as f32
}

/// An action clamped to the saturation bound (unchanged without one).
fn clamp(y: f32, saturation: Option<f32>) -> f32 {
    saturation.map_or(y, |m| y.clamp(-m, m))
}

/// 1 where the clamp passes the gradient (inside the bound), else 0.
fn inside(y: f32, saturation: Option<f32>) -> f32 {
    match saturation {
        Some(m) if y.abs() >= m => 0.0,
        _ => 1.0,
    }
}

/// Student output minus label, saturation-aware (see [`Distillation::new`]).
fn err(y: f32, t: f32, saturation: Option<f32>) -> f32 {
    match saturation {
        Some(m) if (t >= m && y >= m) || (t <= -m && y <= -m) => 0.0,
        Some(m) => y - t.clamp(-m, m),
        None => y - t,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dims() -> StudentDims {
        StudentDims {
            prop_dim: 3,
            history: 2,
            num_joints: 2,
            command_dim: 0,
            estimate_dim: 0,
            velocity_dim: 0,
        }
    }

    fn trainer(d: StudentDims, hidden: &[usize], lr: f32, saturation: Option<f32>) -> Distillation {
        let cfg = DistillConfig {
            hidden: hidden.to_vec(),
            learning_rate: lr,
            ..Default::default()
        };
        Distillation::new(cfg, d, saturation, 0).unwrap()
    }

    /// `n` input rows of `d`, uniform in [-1, 1).
    fn random_inputs(seed: u64, n: usize, d: StudentDims) -> Vec<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n * d.input_dim())
            .map(|_| rng.random_range(-1.0..1.0))
            .collect()
    }

    #[test]
    fn a_warm_start_keeps_the_trained_student_and_resumes_beta() {
        let (n, d) = (64, dims());
        let x = random_inputs(5, n, d);
        let t: Vec<f32> = x
            .chunks(d.input_dim())
            .flat_map(|r| [r[0], -r[1]])
            .collect();
        let mut first = trainer(d, &[16], 3e-3, None);
        for _ in 0..50 {
            first.train_step(&x, &t, &[], n).unwrap();
        }
        let trained = first.loss(&x, &t, n).unwrap();
        let copy = || {
            Student::from_safetensors_bytes(&first.student().to_safetensors_bytes().unwrap())
                .unwrap()
        };
        // Another seed: its own fresh weights, until the warm start replaces them.
        let cfg = DistillConfig {
            hidden: vec![16],
            learning_rate: 3e-3,
            ..Default::default()
        };
        let mut next = Distillation::new(cfg.clone(), d, None, 9).unwrap();
        assert_ne!(next.loss(&x, &t, n).unwrap(), trained);
        assert_eq!(next.beta(), 1.0);
        next.warm_start(copy(), cfg.beta_iterations + 3).unwrap();
        assert_eq!(next.loss(&x, &t, n).unwrap(), trained);
        assert_eq!(next.iteration(), cfg.beta_iterations + 3);
        assert_eq!(next.beta(), 0.0);
        // Another shape is refused, naming what differs.
        let mut wide = trainer(d, &[32], 3e-3, None);
        let e = wide.warm_start(copy(), 0).unwrap_err().to_string();
        assert!(e.contains("warm start") && e.contains("hidden"), "{e}");
        let mut other = trainer(StudentDims { history: 3, ..d }, &[16], 3e-3, None);
        assert!(other.warm_start(copy(), 0).is_err());
    }

    /// A teacher that flips its action every step (as the teachers do at the stand) and
    /// inputs that tell the parity: the plain student copies the flip, the one with
    /// `temporal_smoothness` flips far less but still leans the teacher's way; rows after an
    /// ended episode have no predecessor.
    #[test]
    fn temporal_smoothness_damps_a_teacher_that_flips_every_step() {
        let (n, steps) = (32, 20);
        let run = |lambda: f32, end_every_step: bool, estimator: bool| {
            let d = StudentDims {
                estimate_dim: usize::from(estimator),
                ..dims()
            };
            let cfg = DistillConfig {
                estimator,
                estimator_hidden: vec![8],
                hidden: vec![32],
                learning_rate: 3e-3,
                beta_iterations: 0,
                temporal_smoothness: lambda,
                epochs: 4,
                minibatch: 128,
                ..Default::default()
            };
            let mut s = Distillation::new(cfg, d, Some(1.0), 3).unwrap();
            let mut rng = ChaCha8Rng::seed_from_u64(7);
            let mut last = None;
            for _ in 0..40 {
                for k in 0..steps {
                    let parity = if k % 2 == 0 { 1.0f32 } else { -1.0 };
                    let x: Vec<f32> = (0..n * d.input_dim())
                        .map(|j| {
                            if j % d.input_dim() == 0 {
                                parity
                            } else {
                                rng.random_range(-0.1..0.1)
                            }
                        })
                        .collect();
                    let t = vec![0.5 * parity; n * d.num_joints];
                    let v = vec![parity; n * d.estimate_dim];
                    s.act(&x, &t, &v, n).unwrap();
                    if end_every_step {
                        s.episodes_ended(&vec![true; n]);
                    }
                }
                last = Some(s.update().unwrap());
            }
            let x: Vec<f32> = (0..d.input_dim())
                .map(|j| if j == 0 { 1.0 } else { 0.0 })
                .collect();
            (
                last.unwrap().action_change_new,
                s.student().act(&x, 1).unwrap()[0],
            )
        };
        let (plain, plain_even) = run(0.0, false, false);
        let (smooth, smooth_even) = run(1.0, false, false);
        assert!(plain > 0.7, "the plain student copies the flip: {plain}");
        assert!(
            smooth < 0.25 * plain,
            "smooth {smooth} against plain {plain}"
        );
        assert!(
            plain_even > 0.4 && smooth_even > 0.02,
            "{plain_even} {smooth_even}"
        );
        assert!(
            smooth_even < 0.3,
            "the smooth one flips less: {smooth_even}"
        );
        // No predecessors, no smoothness: the flip is copied again and nothing is measured.
        let (none, none_even) = run(1.0, true, false);
        assert_eq!(none, 0.0);
        assert!(none_even > 0.4, "{none_even}");
        // With an estimator (the previous step's action reads its estimate) the same.
        let (est_plain, _) = run(0.0, false, true);
        let (est_smooth, _) = run(1.0, false, true);
        assert!(
            est_smooth < 0.25 * est_plain,
            "{est_smooth} against {est_plain}"
        );
        // A bad weight is refused, naming the field.
        let bad = DistillConfig {
            temporal_smoothness: -1.0,
            ..Default::default()
        };
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains("distill.temporal_smoothness"), "{e}");
    }

    #[test]
    fn regression_onto_a_fixed_teacher_drives_the_loss_down() {
        // Teacher: a fixed nonlinear map of the input; the student must learn it.
        let n = 256;
        let d = dims();
        let x = random_inputs(1, n, d);
        let t: Vec<f32> = x
            .chunks(d.input_dim())
            .flat_map(|r| [(r[0] * r[5]).tanh(), r[1] - 0.5 * r[3]])
            .collect();
        let mut s = trainer(d, &[32, 32], 3e-3, None);
        let before = s.loss(&x, &t, n).unwrap();
        for _ in 0..300 {
            s.train_step(&x, &t, &[], n).unwrap();
        }
        let after = s.loss(&x, &t, n).unwrap();
        assert!(after < 0.1 * before, "loss {before} -> {after}");
    }

    #[test]
    fn the_estimator_learns_its_target_and_the_policy_acts_on_it() {
        // The label needs a quantity the rows hold only implicitly (a velocity: the last
        // history step minus the first); the estimator is given it as its target.
        let d = StudentDims {
            estimate_dim: 1,
            ..dims()
        };
        let n = 256;
        let x = random_inputs(3, n, d);
        let vel: Vec<f32> = x.chunks(d.input_dim()).map(|r| r[3] - r[0]).collect();
        let t: Vec<f32> = vel.iter().flat_map(|v| [(2.0 * v).tanh(), -v]).collect();
        let cfg = DistillConfig {
            hidden: vec![32, 32],
            estimator: true,
            estimator_hidden: vec![16],
            learning_rate: 3e-3,
            ..Default::default()
        };
        let mut s = Distillation::new(cfg, d, None, 0).unwrap();
        assert!(s.student().estimator().is_some());
        let (before, est_before) = (
            s.loss(&x, &t, n).unwrap(),
            s.estimate_loss(&x, &vel, n).unwrap().unwrap(),
        );
        for _ in 0..300 {
            s.train_step(&x, &t, &vel, n).unwrap();
        }
        let after = s.loss(&x, &t, n).unwrap();
        let est_after = s.estimate_loss(&x, &vel, n).unwrap().unwrap();
        assert!(
            est_after < 0.05 * est_before,
            "estimator {est_before} -> {est_after}"
        );
        assert!(after < 0.1 * before, "policy {before} -> {after}");
        // The rows' estimator targets are checked: length and finiteness.
        assert!(s.train_step(&x, &t, &vel[1..], n).is_err());
        let mut bad = vel.clone();
        bad[5] = f32::NAN;
        let e = s.train_step(&x, &t, &bad, n).unwrap_err().to_string();
        assert!(e.contains("estimator target") && e.contains("5"), "{e}");
        assert!(s.act(&x, &t, &[], n).is_err(), "act needs the targets too");
        s.act(&x, &t, &vel, n).unwrap();
        let st = s.update().unwrap();
        assert!(st.estimate_loss_new.is_some(), "{st:?}");
        // Without an estimator there is no estimate loss.
        let mut plain = trainer(dims(), &[8], 1e-3, None);
        plain
            .act(&x[..64 * dims().input_dim()], &t[..128], &[], 64)
            .unwrap();
        assert_eq!(plain.update().unwrap().estimate_loss_new, None);
    }

    #[test]
    fn with_saturation_the_fit_may_overshoot_a_saturated_label() {
        // Labels at +-3 with the bound at 1: any output beyond +-1 on the label's side is
        // the same command, so training drives the loss to 0 with outputs past the bound.
        let n = 64;
        let d = dims();
        let x = random_inputs(2, n, d);
        let t: Vec<f32> = x
            .chunks(d.input_dim())
            .flat_map(|r| if r[0] > 0.0 { [3.0, -3.0] } else { [-3.0, 3.0] })
            .collect();
        let mut s = trainer(d, &[32, 32], 3e-3, Some(1.0));
        for _ in 0..300 {
            s.train_step(&x, &t, &[], n).unwrap();
        }
        assert!(s.loss(&x, &t, n).unwrap() < 1e-3);
        let y = s.student().act(&x, n).unwrap();
        let beyond = y
            .iter()
            .zip(&t)
            .filter(|(a, b)| **a * **b > 0.0 && a.abs() >= 1.0)
            .count();
        assert!(
            beyond >= y.len() * 95 / 100,
            "outputs beyond the bound: {y:?}"
        );
        // The same first step without the bound moves the weights differently.
        let mut plain = trainer(d, &[32, 32], 3e-3, None);
        plain.train_step(&x, &t, &[], n).unwrap();
        let mut sat = trainer(d, &[32, 32], 3e-3, Some(1.0));
        sat.train_step(&x, &t, &[], n).unwrap();
        assert_ne!(
            plain.student().act(&x, n).unwrap(),
            sat.student().act(&x, n).unwrap()
        );
    }

    #[test]
    fn saturated_actions_on_the_same_side_cost_nothing() {
        assert_eq!(err(5.0, 9.0, Some(4.0)), 0.0, "both saturate high");
        assert_eq!(err(-4.5, -7.0, Some(4.0)), 0.0, "both saturate low");
        assert_eq!(err(3.0, 9.0, Some(4.0)), -1.0, "short of the bound");
        assert_eq!(err(5.0, -9.0, Some(4.0)), 9.0, "opposite sides");
        assert_eq!(err(5.0, 2.0, Some(4.0)), 3.0, "label inside the range");
        assert_eq!(err(5.0, 9.0, None), -4.0, "no bound: plain error");
        assert_eq!(mse(&[5.0, 3.0], &[9.0, 9.0], Some(4.0)), 0.5);
    }

    #[test]
    fn config_validation_names_the_field() {
        let c = DistillConfig {
            history: 0,
            ..Default::default()
        };
        let refused = |c: DistillConfig, field: &str| {
            let e = c.validate().unwrap_err().to_string();
            assert!(e.contains(field), "{e}");
        };
        refused(c, "distill.history");
        let d = DistillConfig::default;
        refused(
            DistillConfig {
                minibatch: 0,
                ..d()
            },
            "distill.minibatch",
        );
        refused(
            DistillConfig {
                history: 1_000_000,
                ..d()
            },
            "distill.history",
        );
        refused(
            DistillConfig {
                envs: 1 << 20,
                ..d()
            },
            "distill.envs",
        );
        for bad in [f32::NAN, -0.01, 0.6] {
            refused(
                DistillConfig {
                    joint_offset_rad: bad,
                    ..d()
                },
                "distill.joint_offset_rad",
            );
        }
        refused(
            DistillConfig {
                estimator: true,
                estimator_hidden: vec![],
                ..d()
            },
            "distill.estimator_hidden",
        );
        refused(
            DistillConfig {
                command: false,
                odometry: OdometrySource::Measured,
                ..d()
            },
            "distill.odometry",
        );
        refused(
            DistillConfig {
                estimator: true,
                measured_velocity: true,
                ..d()
            },
            "distill.measured_velocity",
        );
        for noise in [-0.1, f32::NAN, 6.0] {
            refused(
                DistillConfig {
                    observation_noise: noise,
                    ..d()
                },
                "distill.observation_noise",
            );
        }
        let c = DistillConfig::default();
        c.validate().unwrap();
        assert_eq!(c.beta(0), 1.0);
        assert_eq!(c.beta(30), 0.5);
        assert_eq!(c.beta(60), 0.0);
        assert_eq!(c.beta(1000), 0.0);
    }

    #[test]
    fn dagger_mixes_by_beta_records_every_row_and_keeps_a_window() {
        let d = dims();
        let cfg = DistillConfig {
            hidden: vec![8],
            beta_iterations: 2,
            dataset_iterations: 2,
            minibatch: 3,
            ..Default::default()
        };
        let mut dg = Distillation::new(cfg, d, None, 7).unwrap();
        let n = 64;
        let x = vec![0.1f32; n * d.input_dim()];
        let teacher = vec![5.0f32; n * d.num_joints];
        // beta 1: every robot executes the teacher's action.
        assert_eq!(dg.beta(), 1.0);
        assert_eq!(dg.act(&x, &teacher, &[], n).unwrap(), teacher);
        dg.act(&x, &teacher, &[], n).unwrap();
        let st = dg.update().unwrap();
        assert_eq!(st.dataset_rows, 2 * n);
        assert!(
            st.loss_new > 20.0,
            "an untrained student is far from 5: {st:?}"
        );
        // beta 0.5: some robots get the teacher's action, some the student's.
        assert_eq!(dg.beta(), 0.5);
        let a = dg.act(&x, &teacher, &[], n).unwrap();
        let from_teacher = a.chunks(2).filter(|r| r == &[5.0, 5.0]).count();
        assert!((10..54).contains(&from_teacher), "{from_teacher} of {n}");
        assert_eq!(dg.update().unwrap().dataset_rows, 3 * n);
        // beta 0: the student's own; the window drops the first iteration.
        assert_eq!(dg.beta(), 0.0);
        let a = dg.act(&x, &teacher, &[], n).unwrap();
        assert_eq!(a, dg.student().act(&x, n).unwrap());
        assert_eq!(dg.update().unwrap().dataset_rows, 2 * n);
        assert_eq!(dg.iteration(), 3);
        let e = dg.update().unwrap_err().to_string();
        assert!(e.contains("no rows"), "{e}");
        assert!(
            dg.act(&x, &teacher[1..], &[], n).is_err(),
            "label length checked"
        );
    }
}
