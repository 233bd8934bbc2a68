//! `warl distill`: the teacher-student step (paper Sec. III-E, V-D) run on the simulator.
//! The WARL joint policy pi_j sees privileged observations (position error, terrain scan,
//! base velocity) that a real robot does not have; the algorithm
//! ([`warl_learner::Distillation`], DAgger) trains pi_s(a | o_prop history) onto it. This is
//! its runner: the environment loop, the log, and the student's files.
//!
//! Each iteration every robot runs `steps_per_iteration` policy steps. No wrench is applied:
//! the teacher is the final, joint-only policy. The student is also told the episode's
//! command (`[distill] command`, `warl_sim::task::COMMAND_DIM`), as a real robot is, and,
//! with `[distill] measured_velocity`, the base velocity its state estimator would report.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;
use serde::Serialize;
use tracing::info;
use warl_learner::{DistillConfig, Distillation};
use warl_policy::{ObsNormalizer, Odometry, OdometrySource, PropHistory, Student, StudentDims};
use warl_sim::task::COMMAND_DIM;
use warl_sim::{EnvConfig, Randomization, VecEnv, WrenchSource};

use crate::load::{StudentMeta, STUDENT_FORMAT};
use crate::train::TrainConfig;

#[derive(Args)]
pub struct DistillArgs {
    /// The teacher: a run directory, its checkpoints/ directory or a checkpoint .json (its
    /// joint policy pi_j acts and labels; the curriculum should be done).
    #[arg(long)]
    pub teacher: PathBuf,
    /// Task (default: the teacher run's, from its run.json).
    #[arg(long)]
    pub task: Option<String>,
    /// Robot (default: the teacher run's).
    #[arg(long)]
    pub robot: Option<String>,
    /// Where the student goes: student.json, student.safetensors, distill.jsonl.
    #[arg(long)]
    pub out: PathBuf,
    /// Training config TOML whose `[distill]` section is used (default: the embedded
    /// configs/train/default.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// DAgger iterations to run (with --init: more, after the student's own).
    #[arg(long)]
    pub iterations: Option<u64>,
    /// Go on from an earlier student of the same teacher and shape (a `warl distill --out`
    /// directory): its weights, its iteration count (beta resumes there); Adam and the dataset
    /// start afresh. The config's `[distill]` must give the same history, command, estimator
    /// and hidden sizes.
    #[arg(long)]
    pub init: Option<PathBuf>,
    #[arg(long)]
    pub envs: Option<usize>,
    #[arg(long)]
    pub history: Option<usize>,
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Overrides the task's `reset_velocity_noise_m_s` (as in `warl eval`).
    #[arg(long)]
    pub reset_velocity_noise: Option<f32>,
    /// rapier solver iterations to distil at (default: what the --init student was distilled
    /// at, else what the teacher was trained with, from its run.json). Recorded in
    /// student.json; `warl eval` of the student uses it.
    #[arg(long)]
    pub solver_iterations: Option<usize>,
    /// No progress bar (logs only).
    #[arg(long)]
    pub no_progress: bool,
}

/// One line of distill.jsonl.
#[derive(Debug, Serialize)]
struct DistillLine {
    iteration: u64,
    beta: f32,
    /// Mean squared error to the teacher over this iteration's new rows, before training on
    /// them (the student's error on the states it just visited: DAgger's test error).
    loss_new: f32,
    /// Mean training loss over this iteration's minibatches.
    loss_train: f32,
    dataset_rows: usize,
    /// The estimator's mean squared error on this iteration's new rows, before training (in
    /// the teacher's normalised units; absent without an estimator).
    #[serde(skip_serializing_if = "Option::is_none")]
    estimate_loss_new: Option<f32>,
    /// The student's mean squared (clamped) action change between consecutive steps on this
    /// iteration's new rows, before training: what `temporal_smoothness` weighs.
    action_change_new: f32,
    episodes: usize,
    /// Success of the episodes that ended this iteration (mixed control while beta > 0).
    success_rate: Option<f64>,
    collect_time_s: f64,
    learn_time_s: f64,
}

/// o_prop's joint-position segment (`warl_sim::task::obs_layout`), where
/// `[distill] joint_offset_rad` acts.
const JOINT_POSITION: &str = "joint_position_minus_q_def";

/// legged_gym's `noise_scales` (at `noise_level` 1) in o_prop's raw units, per segment of
/// `warl_sim::task::obs_layout`; `[distill] observation_noise` multiplies them. The phase
/// variable is a clock, not a sensor: no noise.
pub const O_PROP_NOISE: [(&str, f32); 4] = [
    ("base_angular_velocity_body", 0.2),
    ("projected_gravity", 0.05),
    (JOINT_POSITION, 0.01),
    ("joint_velocity", 1.5),
];

/// The student's view of o_prop under `[distill] observation_noise` and `joint_offset_rad`:
/// each row's o_prop plus uniform noise in +-level x [`O_PROP_NOISE`], fresh every step, plus
/// its robot's joint-position offset of this episode, then the teacher's normaliser.
struct PropNoise {
    /// Per o_prop entry: the half-width of its noise.
    scale: Vec<f32>,
    /// Per o_prop entry: the half-width of its per-episode offset (the joint positions).
    offset_scale: Vec<f32>,
    /// Per robot, per o_prop entry: this episode's offset (empty until the first rows).
    offsets: Vec<f32>,
    rng: rand_chacha::ChaCha8Rng,
    rows: Vec<f32>,
}

impl PropNoise {
    /// None at level 0 with no offset (the student reads what the teacher reads).
    fn new(
        level: f32,
        joint_offset: f32,
        env: &VecEnv,
        prop_dim: usize,
        seed: u64,
    ) -> Option<Self> {
        if level == 0.0 && joint_offset == 0.0 {
            return None;
        }
        let c = &env.spec.cfg;
        let (mut scale, mut offset_scale) =
            (Vec::with_capacity(prop_dim), Vec::with_capacity(prop_dim));
        for (name, size) in warl_sim::task::obs_layout(c.task.kind, c.robot.num_joints()) {
            let s = O_PROP_NOISE
                .iter()
                .find(|(n, _)| *n == name)
                .map_or(0.0, |(_, s)| level * s);
            scale.extend(std::iter::repeat_n(s, size));
            let o = if name == JOINT_POSITION {
                joint_offset
            } else {
                0.0
            };
            offset_scale.extend(std::iter::repeat_n(o, size));
        }
        scale.truncate(prop_dim);
        offset_scale.truncate(prop_dim);
        Some(Self {
            scale,
            offset_scale,
            offsets: Vec::new(),
            rng: <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(seed ^ 0x6e6f_6973),
            rows: Vec::new(),
        })
    }

    /// `raw` (`n x od` observations) with noise on every row's o_prop, normalised. A robot
    /// that `restart`s (and every robot at the first call) draws its offset anew.
    fn rows(
        &mut self,
        raw: &[f32],
        od: usize,
        norm: &ObsNormalizer,
        restart: impl Fn(usize) -> bool,
    ) -> Result<&[f32]> {
        use rand::Rng;
        let pd = self.scale.len();
        let n = raw.len() / od;
        let first = self.offsets.len() != n * pd;
        if first {
            self.offsets = vec![0.0; n * pd];
        }
        for i in 0..n {
            if first || restart(i) {
                for (o, s) in self.offsets[i * pd..(i + 1) * pd]
                    .iter_mut()
                    .zip(&self.offset_scale)
                {
                    *o = if *s > 0.0 {
                        self.rng.random_range(-*s..*s)
                    } else {
                        0.0
                    };
                }
            }
        }
        self.rows.clear();
        self.rows.extend_from_slice(raw);
        for (row, offset) in self.rows.chunks_mut(od).zip(self.offsets.chunks(pd)) {
            for ((x, s), o) in row.iter_mut().zip(&self.scale).zip(offset) {
                if *s > 0.0 {
                    *x += self.rng.random_range(-*s..*s);
                }
                *x += o;
            }
        }
        norm.normalize(&mut self.rows)?;
        Ok(&self.rows)
    }
}

/// What a student's command slot holds, step by step (`[distill] odometry`): the episode's
/// command as the environment gives it (the start's goal offset), or the offset to p* that
/// [`Odometry`] integrates from each robot's raw observation (and with `pose` its attitude
/// error after it).
pub struct StudentCommands {
    /// The integrator and the base velocity's place in the raw observation.
    odometry: Option<(Odometry, usize)>,
    /// What the command slot holds (`Pose`: the attitude error follows the offset).
    source: OdometrySource,
}

impl StudentCommands {
    pub fn new(source: OdometrySource, env: &VecEnv) -> Result<Self> {
        let odometry = match source {
            OdometrySource::Off => None,
            OdometrySource::Measured | OdometrySource::Pose => {
                let c = &env.spec.cfg;
                anyhow::ensure!(
                    !c.task.kind.is_dynamic(),
                    "distill.odometry = {:?}: task `{}` is a dynamic task, whose command is a turn, not a goal offset (use \"off\")",
                    format!("{source:?}").to_lowercase(),
                    c.task.name
                );
                let (v_at, _) = warl_sim::task::obs_segment(
                    c.task.kind,
                    c.robot.num_joints(),
                    warl_sim::task::BASE_VELOCITY,
                )
                .context("the observation has no base velocity for the odometry")?;
                let n = env.num_envs();
                Some((Odometry::new(n, c.sim.policy_dt()), v_at))
            }
        };
        Ok(Self { odometry, source })
    }

    /// Entries per robot of [`Self::next`]: the goal offset, then the attitude error if any.
    pub fn dim(&self) -> usize {
        COMMAND_DIM + self.source.attitude_dim()
    }

    /// Every robot's command for its newest raw observation (`raw`, `n x obs_dim`); a robot
    /// that `restart`s begins its odometry anew.
    pub fn next(&mut self, env: &VecEnv, raw: &[f32], restart: impl Fn(usize) -> bool) -> Vec<f32> {
        let commands = env.commands();
        match &mut self.odometry {
            None => commands,
            Some((odo, v_at)) => odo.step_rows(
                raw,
                env.obs_dim(),
                *v_at,
                &commands,
                self.source == OdometrySource::Pose,
                restart,
            ),
        }
    }
}

/// legged_gym's `noise_scales.lin_vel` (m/s at `noise_level` 1): the noise on a
/// `measured_velocity` student's velocity input while it is distilled.
pub const VELOCITY_NOISE: f32 = 0.1;

/// The measured base velocity a `[distill] measured_velocity` student reads after its
/// command: the body-frame base linear velocity of each robot's raw observation (o_priv's
/// last segment, what a state estimator reports), plus uniform noise while it is distilled.
pub struct StudentVelocity {
    at: usize,
    len: usize,
    noise: f32,
    rng: rand_chacha::ChaCha8Rng,
}

impl StudentVelocity {
    /// None for a student without the input; `noise` is the half-width in m/s (0 in eval).
    pub fn new(dims: &StudentDims, env: &VecEnv, noise: f32, seed: u64) -> Result<Option<Self>> {
        if dims.velocity_dim == 0 {
            return Ok(None);
        }
        let c = &env.spec.cfg;
        let (at, len) = warl_sim::task::obs_segment(
            c.task.kind,
            c.robot.num_joints(),
            warl_sim::task::BASE_VELOCITY,
        )
        .context("the observation has no base velocity for the student's velocity input")?;
        anyhow::ensure!(
            len == dims.velocity_dim,
            "the student reads {} velocity entries, task `{}` measures {len}",
            dims.velocity_dim,
            c.task.name
        );
        Ok(Some(Self {
            at,
            len,
            noise,
            rng: <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(seed ^ 0x76656c),
        }))
    }

    /// Every robot's velocity input from the raw observations (`n x od`) into `hist`.
    pub fn set(&mut self, hist: &mut PropHistory, raw: &[f32], od: usize) -> Result<()> {
        use rand::Rng;
        let len = self.len;
        let mut v: Vec<f32> = raw
            .chunks(od)
            .flat_map(|r| &r[self.at..self.at + len])
            .copied()
            .collect();
        if self.noise > 0.0 {
            for x in &mut v {
                *x += self.rng.random_range(-self.noise..self.noise);
            }
        }
        hist.set_velocities(&v, len)?;
        Ok(())
    }
}

/// The o_prop normaliser: the teacher's statistics for the first `prop_dim` dims.
pub fn prop_normalizer(teacher: &ObsNormalizer, prop_dim: usize) -> Result<ObsNormalizer> {
    let mut s = teacher.state().clone();
    anyhow::ensure!(
        s.mean.len() >= prop_dim,
        "teacher normaliser has {} dims, o_prop needs {prop_dim}",
        s.mean.len()
    );
    s.mean.truncate(prop_dim);
    s.var.truncate(prop_dim);
    Ok(ObsNormalizer::from_state(s)?)
}

pub fn run(a: DistillArgs) -> Result<()> {
    let train = TrainConfig::load(a.config.as_deref())?;
    let mut cfg = train.distill;
    let randomization = train.randomization;
    if let Some(i) = a.iterations {
        cfg.iterations = i;
    }
    if let Some(e) = a.envs {
        cfg.envs = e;
    }
    if let Some(h) = a.history {
        cfg.history = h;
    }
    cfg.validate()
        .map_err(|e| anyhow::anyhow!("{e} (flags --iterations/--envs/--history or [distill])"))?;
    anyhow::ensure!(a.threads >= 1, "--threads: must be at least 1");
    let (teacher, norm, meta) = crate::load::policy(&a.teacher, "--teacher")?;
    let (task, robot) = teacher_task(&a)?;
    let mut env_cfg = EnvConfig::load(&robot, &task)?;
    crate::eval::override_reset_velocity_noise(&mut env_cfg, a.reset_velocity_noise)?;
    // The physics the policy being trained was trained with, unless --solver-iterations: an
    // --init student's own record, else the teacher's run.json (as eval does).
    let recorded = crate::load::trained_solver_iterations(a.init.as_deref().unwrap_or(&a.teacher))?;
    crate::physics::apply(&mut env_cfg, a.solver_iterations, recorded)?;
    // The config's `[randomization]` (off by default): the student learns the teacher's
    // labels under physics drawn per episode.
    env_cfg.sim.randomization = randomization.clone();
    let solver_iterations = env_cfg.sim.solver_iterations;
    let (prop_dim, _) = warl_sim::task::obs_dims(env_cfg.task.kind, env_cfg.robot.num_joints());
    // The estimator's target: the base velocity in the teacher's normalised observation.
    let (est_at, est_len) = warl_sim::task::obs_segment(
        env_cfg.task.kind,
        env_cfg.robot.num_joints(),
        warl_sim::task::BASE_VELOCITY,
    )
    .context("the observation has no base velocity for the estimator")?;
    let n = cfg.envs;
    let mut env = VecEnv::new(env_cfg, n, a.threads, a.seed, false)?;
    let (od, nj) = (env.obs_dim(), env.num_joints());
    crate::eval::fits_env(&teacher, &env)
        .with_context(|| format!("--teacher on task `{task}`, robot `{robot}`"))?;
    anyhow::ensure!(
        !a.out.join("student.json").exists(),
        "--out {} already holds a student: pick another --out or delete it",
        a.out.display()
    );
    env.set_wrench_source(WrenchSource::None);
    env.set_iteration(meta.iteration);
    // Every iteration's states then cover the whole episode, not one 48-step window of it.
    env.stagger_episodes();
    let dims = StudentDims {
        prop_dim,
        history: cfg.history,
        num_joints: nj,
        command_dim: if cfg.command {
            COMMAND_DIM + cfg.odometry.attitude_dim()
        } else {
            0
        },
        estimate_dim: if cfg.estimator { est_len } else { 0 },
        velocity_dim: if cfg.measured_velocity { est_len } else { 0 },
    };
    // Eq. (2) saturates at |lambda a| = 1: beyond it every action is the same joint target.
    let saturation = Some(1.0 / env.spec.cfg.sim.lambda_joint);
    let mut dagger = Distillation::new(cfg.clone(), dims, saturation, a.seed)?;
    let first = match &a.init {
        Some(p) => warm_start(&mut dagger, p, &a.teacher, meta.iteration)?,
        None => 0,
    };
    let prop_norm = prop_normalizer(&norm, prop_dim)?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let log_path = a.out.join("distill.jsonl");
    let mut log = std::fs::File::create(&log_path)
        .with_context(|| format!("creating {}", log_path.display()))?;
    info!(
        teacher = %a.teacher.display(),
        teacher_iteration = meta.iteration,
        envs = n,
        history = cfg.history,
        randomization = ?randomization,
        prop_dim,
        "distilling pi_j into pi_s(a | o_prop)"
    );

    let mut hist = PropHistory::new(n, dims);
    let mut obs = vec![0.0f32; n * od];
    let normalize = |src: &[f32], obs: &mut [f32]| -> Result<()> {
        obs.copy_from_slice(src);
        norm.normalize(obs)?;
        Ok(())
    };
    let mut commands = StudentCommands::new(cfg.odometry, &env)?;
    let mut noise = PropNoise::new(
        cfg.observation_noise,
        cfg.joint_offset_rad,
        &env,
        prop_dim,
        a.seed,
    );
    let mut velocity =
        StudentVelocity::new(&dims, &env, cfg.observation_noise * VELOCITY_NOISE, a.seed)?;
    normalize(env.observations(), &mut obs)?;
    match &mut noise {
        Some(z) => hist.push_rows(z.rows(env.observations(), od, &norm, |_| true)?, od, |_| {
            true
        }),
        None => hist.push_rows(&obs, od, |_| true),
    }
    hist.set_commands(
        &commands.next(&env, env.observations(), |_| true),
        commands.dim(),
    )?;
    if let Some(v) = &mut velocity {
        v.set(&mut hist, env.observations(), od)?;
    }
    let bar = if a.no_progress {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new(cfg.iterations)
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    for it in first..first + cfg.iterations {
        let t0 = Instant::now();
        let beta = dagger.beta();
        let (mut episodes, mut successes) = (0usize, 0usize);
        for _ in 0..cfg.steps_per_iteration {
            let (label, _) = teacher.act_deterministic(&obs, n)?;
            let v: Vec<f32> = if dims.estimate_dim > 0 {
                obs.chunks(od)
                    .flat_map(|r| &r[est_at..est_at + est_len])
                    .copied()
                    .collect()
            } else {
                Vec::new()
            };
            let actions = dagger.act(hist.rows(), &label, &v, n)?;
            let out = env.step(&actions)?;
            episodes += out.episodes.len();
            successes += out.episodes.iter().filter(|e| e.success).count();
            normalize(&out.obs, &mut obs)?;
            let ended: Vec<bool> = (out.terminated.iter().zip(&out.truncated))
                .map(|(t, u)| *t || *u)
                .collect();
            dagger.episodes_ended(&ended);
            match &mut noise {
                Some(z) => {
                    hist.push_rows(z.rows(&out.obs, od, &norm, |i| ended[i])?, od, |i| ended[i])
                }
                None => hist.push_rows(&obs, od, |i| ended[i]),
            }
            // The step's buffers are the env's observations (`out` borrows it).
            let c = commands.next(&env, env.observations(), |i| ended[i]);
            hist.set_commands(&c, commands.dim())?;
            if let Some(v) = &mut velocity {
                v.set(&mut hist, env.observations(), od)?;
            }
        }
        let collect_time_s = t0.elapsed().as_secs_f64();
        let t1 = Instant::now();
        let stats = dagger.update()?;
        let line = DistillLine {
            iteration: it,
            beta,
            loss_new: stats.loss_new,
            loss_train: stats.loss_train,
            dataset_rows: stats.dataset_rows,
            estimate_loss_new: stats.estimate_loss_new,
            action_change_new: stats.action_change_new,
            episodes,
            success_rate: (episodes > 0).then(|| successes as f64 / episodes as f64),
            collect_time_s,
            learn_time_s: t1.elapsed().as_secs_f64(),
        };
        writeln!(log, "{}", serde_json::to_string(&line)?)?;
        bar.set_message(format!(
            "beta {beta:.2} loss {:.4} success {}",
            line.loss_new,
            line.success_rate
                .map_or_else(|| "-".to_string(), |s| format!("{s:.2}"))
        ));
        bar.inc(1);
        if a.no_progress {
            info!(
                iteration = it,
                beta,
                loss = line.loss_new,
                success = ?line.success_rate,
                "distill"
            );
        }
        // Save as we go: a stopped distillation leaves its latest student.
        save(
            &a,
            (&task, &robot),
            dagger.student(),
            &prop_norm,
            (&cfg, &randomization, solver_iterations),
            (meta.iteration, it + 1),
        )?;
    }
    bar.finish_and_clear();
    println!(
        "{}",
        serde_json::json!({"student": a.out.join("student.json"), "iterations": first + cfg.iterations, "log": log_path})
    );
    Ok(())
}

/// `--init`: loads the earlier student at `path` into `dagger`; returns its iterations.
fn warm_start(
    dagger: &mut Distillation,
    path: &Path,
    teacher: &Path,
    teacher_iteration: u64,
) -> Result<u64> {
    let (student, _, meta) =
        crate::load::student(path).with_context(|| format!("--init {}", path.display()))?;
    let same = |p: &Path| std::fs::canonicalize(crate::load::locate(p)).ok();
    anyhow::ensure!(
        same(&meta.teacher) == same(teacher),
        "--init {}: distilled from {}, not from --teacher {}",
        path.display(),
        meta.teacher.display(),
        teacher.display()
    );
    anyhow::ensure!(
        meta.teacher_iteration == teacher_iteration,
        "--init {}: distilled from the teacher's iteration {}, --teacher {} is at {}",
        path.display(),
        meta.teacher_iteration,
        teacher.display(),
        teacher_iteration
    );
    dagger
        .warm_start(student, meta.iterations)
        .with_context(|| format!("--init {}", path.display()))?;
    info!(init = %path.display(), iterations = meta.iterations, "going on from an earlier student");
    Ok(meta.iterations)
}

fn save(
    a: &DistillArgs,
    (task, robot): (&str, &str),
    student: &Student,
    norm: &ObsNormalizer,
    (cfg, randomization, solver_iterations): (&DistillConfig, &Randomization, usize),
    (teacher_iteration, iterations): (u64, u64),
) -> Result<()> {
    let weights = "student.safetensors";
    write_atomic(&a.out.join(weights), &student.to_safetensors_bytes()?)?;
    let meta = StudentMeta {
        format: STUDENT_FORMAT.into(),
        dims: student.dims(),
        normalizer: norm.state().clone(),
        weights_file: weights.into(),
        teacher: a.teacher.clone(),
        teacher_iteration,
        iterations,
        config: cfg.clone(),
        randomization: randomization.clone(),
        solver_iterations: Some(solver_iterations),
        task: task.to_string(),
        robot: robot.to_string(),
    };
    write_atomic(
        &a.out.join("student.json"),
        &serde_json::to_vec_pretty(&meta)?,
    )
}

/// --task / --robot, or the teacher run's (its run.json beside checkpoints/), so that a
/// forgotten flag does not distil on another task with the same observation size.
fn teacher_task(a: &DistillArgs) -> Result<(String, String)> {
    crate::load::recorded_task(&a.teacher, &a.task, &a.robot)
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    warl_durable::write(path, bytes).with_context(|| format!("writing {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Three Go2s on HurdleJump, and their observation's width, joints and o_prop width.
    fn three_go2s() -> (VecEnv, usize, usize, usize) {
        let cfg = EnvConfig::load("go2", "hurdle-jump").unwrap();
        let env = VecEnv::new(cfg, 3, 1, 0, false).unwrap();
        let (od, nj) = (env.obs_dim(), env.num_joints());
        let (prop_dim, _) = warl_sim::task::obs_dims(env.spec.cfg.task.kind, nj);
        (env, od, nj, prop_dim)
    }

    /// The student's noise follows legged_gym's scales segment by segment, stays within them,
    /// and leaves the rest of the row (o_priv, the teacher's) untouched.
    #[test]
    fn observation_noise_follows_the_segments_and_spares_o_priv() {
        let (env, od, _, prop_dim) = three_go2s();
        assert!(PropNoise::new(0.0, 0.0, &env, prop_dim, 1).is_none());
        let mut z = PropNoise::new(0.5, 0.0, &env, prop_dim, 1).unwrap();
        let mut want = vec![0.1f32; 3];
        want.extend([0.025f32; 3]);
        want.extend([0.005f32; 12]);
        want.extend([0.75f32; 12]);
        want.push(0.0);
        assert_eq!(z.scale, want);
        // A fresh normaliser (mean 0, variance 1: a scale of 1 / (1 + eps) <= 1): the rows
        // come back as the clean rows normalised, plus at most the noise.
        let norm = ObsNormalizer::new(od);
        let raw = env.observations().to_vec();
        let noisy = z.rows(&raw, od, &norm, |_| true).unwrap().to_vec();
        let mut clean = raw.clone();
        norm.normalize(&mut clean).unwrap();
        let raw = clean;
        let mut moved = 0;
        for (k, (a, b)) in raw.iter().zip(&noisy).enumerate() {
            let j = k % od;
            if j < prop_dim {
                assert!((a - b).abs() <= want[j] + 1e-6, "entry {j}: {a} -> {b}");
                moved += usize::from(a != b);
            } else {
                assert!(
                    (a - b).abs() < 1e-6,
                    "o_priv entry {j} must stay clean: {a} -> {b}"
                );
            }
        }
        assert!(moved >= 3 * 29, "noise on every noisy entry: {moved}");
    }

    /// `joint_offset_rad`: one offset per robot and joint, held while the episode lasts and
    /// drawn anew when the robot restarts, on the joint positions only.
    #[test]
    fn the_joint_offset_holds_for_an_episode_and_is_redrawn_at_a_restart() {
        let (env, od, nj, prop_dim) = three_go2s();
        let (q_at, q_len) =
            warl_sim::task::obs_segment(env.spec.cfg.task.kind, nj, JOINT_POSITION).unwrap();
        let mut z = PropNoise::new(0.0, 0.05, &env, prop_dim, 1).unwrap();
        let norm = ObsNormalizer::new(od);
        let raw = env.observations().to_vec();
        let mut clean = raw.clone();
        norm.normalize(&mut clean).unwrap();
        let shift =
            |rows: &[f32]| -> Vec<f32> { rows.iter().zip(&clean).map(|(a, b)| a - b).collect() };
        let first = shift(z.rows(&raw, od, &norm, |_| false).unwrap());
        let held = shift(z.rows(&raw, od, &norm, |_| false).unwrap());
        let redrawn = shift(z.rows(&raw, od, &norm, |i| i == 1).unwrap());
        for i in 0..3 {
            for j in 0..od {
                let k = i * od + j;
                if (q_at..q_at + q_len).contains(&j) {
                    assert!(
                        first[k].abs() <= 0.05 + 1e-6 && first[k] != 0.0,
                        "robot {i} joint {j}: {}",
                        first[k]
                    );
                    assert_eq!(
                        first[k], held[k],
                        "robot {i} entry {j}: held for the episode"
                    );
                    assert_eq!(
                        first[k] == redrawn[k],
                        i != 1,
                        "robot {i} entry {j}: redrawn only at a restart"
                    );
                } else {
                    assert!(
                        first[k].abs() < 1e-6,
                        "entry {j} is not a joint position: {}",
                        first[k]
                    );
                }
            }
        }
    }

    /// Four Go2s on HurdleJump, goal episodes only, started at up to 0.5 m/s, no wrench: the
    /// odometry tests' robots.
    fn wobble_env(seed: u64) -> VecEnv {
        let mut cfg = EnvConfig::load("go2", "hurdle-jump").unwrap();
        cfg.task.reset_velocity_noise_m_s = 0.5;
        cfg.task.stay_probability = 0.0;
        let mut env = VecEnv::new(cfg, 4, 1, seed, false).unwrap();
        env.set_wrench_source(WrenchSource::None);
        env
    }

    /// A wobble: each joint swings at its own phase (the robots stamp, slide and turn by up to
    /// ~3 rad/s). Step `t`'s actions for every robot.
    fn wobble(t: usize, len: usize) -> Vec<f32> {
        (0..len)
            .map(|k| 0.6 * ((t as f32) * 0.3 + k as f32).sin())
            .collect()
    }

    /// Measured odometry, run on a real rapier episode, gives the teacher's own o_priv goal
    /// offset (its position error in the body frame) to within centimetres: the student's
    /// command slot then holds what the teacher reads as Delta p, no more.
    #[test]
    fn measured_odometry_tracks_the_teachers_goal_offset() {
        let mut env = wobble_env(3);
        let n = env.num_envs();
        let (od, ad) = (env.obs_dim(), env.action_dim());
        let (dp_at, _) =
            warl_sim::task::obs_segment(env.spec.cfg.task.kind, 12, "goal_offset_body").unwrap();
        let mut commands = StudentCommands::new(OdometrySource::Measured, &env).unwrap();
        let mut off = StudentCommands::new(OdometrySource::Off, &env).unwrap();
        let obs0 = env.observations().to_vec();
        let first = commands.next(&env, &obs0, |_| true);
        assert_eq!(off.next(&env, &obs0, |_| true), env.commands());
        let (mut worst, mut moved) = (0.0f32, 0.0f32);
        for t in 0..100 {
            let out = env.step(&wobble(t, n * ad)).unwrap();
            assert!(out.terminated.iter().chain(&out.truncated).all(|e| !e));
            let raw = out.obs.clone();
            let c = commands.next(&env, &raw, |_| false);
            for i in 0..n {
                let truth = &raw[i * od + dp_at..i * od + dp_at + 3];
                for k in 0..3 {
                    worst = worst.max((c[i * 3 + k] - truth[k]).abs());
                    moved = moved.max((c[i * 3 + k] - first[i * 3 + k]).abs());
                }
            }
        }
        assert!(
            moved > 0.3,
            "the robots moved: the offset changed by {moved} m"
        );
        assert!(worst < 0.05, "odometry off the true offset by {worst} m");
    }

    /// `pose` odometry, on a real rapier episode, adds o_priv's orientation error after the
    /// offset to within a few degrees while the robots turn (roll and pitch are exact, the
    /// yaw is integrated).
    #[test]
    fn pose_odometry_tracks_the_teachers_orientation_error() {
        let mut env = wobble_env(5);
        let n = env.num_envs();
        let (od, ad) = (env.obs_dim(), env.action_dim());
        let seg = |name| {
            warl_sim::task::obs_segment(env.spec.cfg.task.kind, 12, name)
                .unwrap()
                .0
        };
        let (dp_at, e_at) = (seg("goal_offset_body"), seg("orientation_error"));
        let mut pose = StudentCommands::new(OdometrySource::Pose, &env).unwrap();
        let mut measured = StudentCommands::new(OdometrySource::Measured, &env).unwrap();
        assert_eq!((pose.dim(), measured.dim()), (6, 3));
        let obs0 = env.observations().to_vec();
        pose.next(&env, &obs0, |_| true);
        measured.next(&env, &obs0, |_| true);
        let (mut worst, mut turned, mut worst_dp) = (0.0f32, 0.0f32, 0.0f32);
        for t in 0..100 {
            let out = env.step(&wobble(t, n * ad)).unwrap();
            let raw = out.obs.clone();
            let c = pose.next(&env, &raw, |_| false);
            let m = measured.next(&env, &raw, |_| false);
            assert_eq!(c.len(), n * 6);
            for i in 0..n {
                let e = &raw[i * od + e_at..i * od + e_at + 3];
                let dp = &raw[i * od + dp_at..i * od + dp_at + 3];
                turned = turned.max(e.iter().map(|x| x * x).sum::<f32>().sqrt());
                for k in 0..3 {
                    worst = worst.max((c[i * 6 + 3 + k] - e[k]).abs());
                    // The offset is the measured odometry's, unchanged.
                    assert_eq!(c[i * 6 + k], m[i * 3 + k]);
                    worst_dp = worst_dp.max((c[i * 6 + k] - dp[k]).abs());
                }
            }
        }
        assert!(turned > 0.1, "the robots turned or tilted: {turned} rad");
        assert!(worst < 0.05, "attitude error off o_priv's by {worst} rad");
        assert!(worst_dp < 0.05, "offset off by {worst_dp} m");
    }

    #[test]
    fn odometry_is_refused_on_a_dynamic_task() {
        let cfg = EnvConfig::load("go2", "backflip").unwrap();
        let env = VecEnv::new(cfg, 1, 1, 0, false).unwrap();
        let e = StudentCommands::new(OdometrySource::Measured, &env)
            .err()
            .unwrap()
            .to_string();
        assert!(
            e.contains("distill.odometry") && e.contains("dynamic"),
            "{e}"
        );
    }
}
