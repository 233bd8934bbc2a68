//! `warl eval`: success rate of a checkpoint's policy, by default the joint policy alone
//! (alpha 0: no wrench at all, the paper's deployment condition).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Args;
use serde::{Deserialize, Serialize};
use warl_curriculum::saved_wrench::{BlendParams, WrenchBuffer};
use warl_curriculum::{SavedWrench, SwitchingCurriculum};
use warl_policy::{ActorCritic, ObsNormalizer};
use warl_sim::randomization::Interval;
use warl_sim::{EnvConfig, EpisodeReport, Failure, Randomization, TaskKind, VecEnv, WrenchSource};

/// Which policy runs, and how its episodes start: shared by `warl eval` and `warl render`.
#[derive(Args, Clone)]
pub struct PolicyArgs {
    /// A run directory, its checkpoints/ directory, or a checkpoint's latest.json; or a
    /// `warl distill` student (its directory or student.json).
    #[arg(long)]
    pub checkpoint: PathBuf,
    #[arg(long, default_value = "reach")]
    pub task: String,
    #[arg(long, default_value = "go2")]
    pub robot: String,
    /// Wrench scale alpha of eqs. (6)-(7); 0 evaluates the joint policy alone.
    #[arg(long, default_value_t = 0.0)]
    pub alpha: f32,
    /// Replay the run's saved wrench W_saved (from its curriculum.json) times this scale
    /// instead of the wrench policy: the Joint-only adaptation condition of Algorithm 1
    /// (`Step(q_ref, sigma W_saved(t))`). Excludes a non-zero --alpha.
    #[arg(long)]
    pub replay: Option<f32>,
    /// With --replay: replay this file's wrench sequence (JSON `{"version":_, "steps":[[fx,
    /// fy, fz, tx, ty, tz], ...]}`, as --save-wrench writes) instead of the run's W_saved.
    #[arg(long, requires = "replay")]
    pub replay_wrench: Option<PathBuf>,
    /// With --replay: this share b of the replayed wrench is the frozen pi_w's, closed loop
    /// (its mean action, at the alpha it was trained at, from the run's curriculum):
    /// `w = replay (1 - b) W_saved(t) + replay b pi_w(s)`, the `replay_feedback` condition
    /// of an adaptation phase (not in the paper). 0 (default): the paper's replay.
    #[arg(long, requires = "replay")]
    pub replay_feedback: Option<f32>,
    #[arg(long, default_value_t = 12345)]
    pub seed: u64,
    /// Sample the actions from the Gaussian policy, as in training (default: the mean
    /// action, as a deployed policy acts).
    #[arg(long)]
    pub stochastic: bool,
    /// Start each episode with the whole robot moving at a random horizontal velocity in
    /// +-this many m/s (overrides the task's `reset_velocity_noise_m_s`). The tasks start
    /// every episode from one settled pose, so without it a deterministic policy runs the
    /// same trajectory in every goal episode.
    #[arg(long)]
    pub reset_velocity_noise: Option<f32>,
    /// rapier solver iterations (default: what the run, or a student's teacher, was trained
    /// with, from its run.json).
    #[arg(long)]
    pub solver_iterations: Option<usize>,
    /// Robustness: every collider's friction coefficient per episode, `MU` or `LO:HI`
    /// (uniform; default: the files' coefficients, 0.9 per Go2 foot contact).
    #[arg(long, value_parser = parse_interval)]
    pub friction: Option<Interval>,
    /// Robustness: a factor on every joint's PD torque per episode, `K` or `LO:HI`.
    #[arg(long, value_parser = parse_interval)]
    pub motor_strength: Option<Interval>,
    /// Physics: the natural frequency (Hz) of the feet's soft contact with the terrain per
    /// episode, `HZ` or `LO:HI` (rapier's nominal: 60; lower is softer, as MuJoCo's contacts).
    #[arg(long, value_parser = parse_interval)]
    pub contact_frequency: Option<Interval>,
    /// Physics: the damping ratio of that contact, `Z` or `LO:HI` (rapier's nominal: 10).
    #[arg(long, value_parser = parse_interval)]
    pub contact_damping: Option<Interval>,
    /// More `warl distill` students acting with --checkpoint's as one: each reads its own
    /// o_prop history (its own normaliser, estimator and odometry) and their joint actions are
    /// averaged every step. Students of one recipe distilled with different --seed spread
    /// widely in MuJoCo (results/sim2sim/README.md); an ensemble asks how much of that spread
    /// is each draw's own. `scripts/sim2sim.sh --ensemble` runs the same in MuJoCo.
    #[arg(long, num_args = 1..)]
    pub ensemble: Vec<PathBuf>,
}

/// `X` or `LO:HI` (a flag's interval for [`Randomization`]).
pub fn parse_interval(s: &str) -> Result<Interval, String> {
    let num = |t: &str| {
        t.trim()
            .parse::<f32>()
            .map_err(|_| format!("`{t}` is not a number (expected X or LO:HI)"))
    };
    match s.split_once(':') {
        Some((lo, hi)) => Ok([num(lo)?, num(hi)?]),
        None => num(s).map(|x| [x, x]),
    }
}

#[derive(Args)]
pub struct EvalArgs {
    #[command(flatten)]
    pub policy: PolicyArgs,
    #[arg(long, default_value_t = 200)]
    pub episodes: usize,
    /// Build a W_saved from this eval's successful episodes, as the curriculum does in a
    /// Joint+Wrench phase (Sec. III-D: lower median by norm of every n_succ sequences,
    /// blended with eta; the run's curriculum settings), and write it here (JSON, the format
    /// --replay-wrench reads). Needs --alpha > 0: only wrench-policy episodes record one.
    #[arg(long)]
    pub save_wrench: Option<PathBuf>,
    /// Parallel robots.
    #[arg(long, default_value_t = 50)]
    pub envs: usize,
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    #[arg(long)]
    pub json: bool,
    /// Write the first episode of robot 0 to this JSON-lines file, one line per policy step
    /// ([`TraceStep`]): joint targets, applied wrench, base height, contact phase (the
    /// paper's Fig. 4; draw it with `warl plot --trace FILE`). A student's trace has no wrench;
    /// its o_prop column compares with `scripts/sim2sim.sh --trace`.
    #[arg(long)]
    pub trace: Option<PathBuf>,
    /// For a student: also run this joint policy (its teacher: a `warl train` run directory
    /// or checkpoint) on every state the student visits, and report their disagreement
    /// (`imitation`: the DAgger loss of `warl distill`'s `loss_new`, overall and per 25-step
    /// window of the episode: where in the motion the student parts from its teacher).
    /// `scripts/sim2sim.sh --teacher` measures the same in MuJoCo.
    #[arg(long)]
    pub teacher: Option<PathBuf>,
    /// With --teacher: the teacher acts and the student only watches (DAgger's beta = 1), so
    /// that `imitation` measures the student on the teacher's own states; success is then the
    /// teacher's.
    #[arg(long, requires = "teacher")]
    pub teacher_acts: bool,
}

/// Steps per window of [`Imitation::window_mse`].
const IMITATION_WINDOW: usize = 25;

/// `warl eval --teacher`: a student's imitation error on its own states.
#[derive(Serialize, Debug)]
struct Imitation {
    /// The DAgger loss over every step of every robot (`warl_learner::distillation::mse`:
    /// joint actions, before eq. (2), zero where both saturate on the same side).
    mse: f64,
    /// The same per window of `window_steps` policy steps from the episode's start.
    window_steps: usize,
    window_mse: Vec<f64>,
    steps: u64,
    /// Who acted: `student` (its own states) or `teacher` (`--teacher-acts`).
    acting: &'static str,
}

/// A policy's observation and joint counts against the env it is to act in (the run's
/// task and robot, or a student's).
pub(crate) fn fits_env(model: &ActorCritic, env: &VecEnv) -> Result<()> {
    let d = model.dims();
    anyhow::ensure!(
        d.obs_dim == env.obs_dim() && d.num_joints == env.num_joints(),
        "the policy expects obs {} / joints {}, this task and robot give {} / {}",
        d.obs_dim,
        d.num_joints,
        env.obs_dim(),
        env.num_joints()
    );
    Ok(())
}

/// The teacher run beside a student (`--teacher`), with its running sums.
struct Shadow {
    model: ActorCritic,
    norm: ObsNormalizer,
    saturation: Option<f32>,
    obs: Vec<f32>,
    /// The teacher's joint actions at the last [`Shadow::record`], and whether they are the
    /// ones stepped (`--teacher-acts`).
    teacher: Vec<f32>,
    acts: bool,
    /// Each robot's step within its episode.
    t: Vec<usize>,
    sums: Vec<f64>,
    counts: Vec<u64>,
}

impl Shadow {
    fn new(path: &Path, env: &VecEnv, acts: bool) -> Result<Self> {
        anyhow::ensure!(
            !crate::load::is_student(path),
            "--teacher: {} is a student; give the run directory of its teacher",
            path.display()
        );
        let (model, norm, _) = crate::load::policy(path, "--teacher")?;
        fits_env(&model, env).with_context(|| format!("--teacher {}", path.display()))?;
        Ok(Self {
            model,
            norm,
            saturation: Some(1.0 / env.spec.cfg.sim.lambda_joint),
            obs: vec![0.0; env.num_envs() * env.obs_dim()],
            teacher: Vec::new(),
            acts,
            t: vec![0; env.num_envs()],
            sums: Vec::new(),
            counts: Vec::new(),
        })
    }

    /// The teacher's mean joint actions on the robots' current states, against the
    /// student's `actions` (`n x joints`).
    fn record(&mut self, env: &VecEnv, actions: &[f32]) -> Result<()> {
        let (n, nj) = (env.num_envs(), env.num_joints());
        self.obs.copy_from_slice(env.observations());
        self.norm.normalize(&mut self.obs)?;
        let (teacher, _) = self.model.act_deterministic(&self.obs, n)?;
        self.teacher = teacher;
        let teacher = &self.teacher;
        for i in 0..n {
            let r = i * nj..(i + 1) * nj;
            let e =
                warl_learner::distillation::mse(&actions[r.clone()], &teacher[r], self.saturation);
            let w = self.t[i] / IMITATION_WINDOW;
            if self.sums.len() <= w {
                self.sums.resize(w + 1, 0.0);
                self.counts.resize(w + 1, 0);
            }
            self.sums[w] += e as f64;
            self.counts[w] += 1;
        }
        Ok(())
    }

    fn advance(&mut self, ended: &[bool]) {
        for (t, e) in self.t.iter_mut().zip(ended) {
            *t = if *e { 0 } else { *t + 1 };
        }
    }

    fn report(&self) -> Imitation {
        let steps: u64 = self.counts.iter().sum();
        Imitation {
            mse: self.sums.iter().sum::<f64>() / steps.max(1) as f64,
            window_steps: IMITATION_WINDOW,
            window_mse: (self.sums.iter().zip(&self.counts))
                .map(|(s, c)| s / (*c).max(1) as f64)
                .collect(),
            steps,
            acting: if self.acts { "teacher" } else { "student" },
        }
    }
}

/// One policy step of a traced episode (`warl eval --trace`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TraceStep {
    /// Policy step within the episode, and its time (s).
    pub step: u32,
    pub time_s: f32,
    /// The joint targets q_ref of eq. (2) chosen at this step (rad, the robot's joint order).
    pub joint_targets: Vec<f32>,
    /// The evaluated policy's joint actions a_j before eq. (2)'s scaling (with
    /// `--teacher-acts`, the student's, which only watches; `joint_targets` are the teacher's).
    pub joint_actions: Vec<f32>,
    /// With `--teacher`: the teacher's joint actions on the same state (the student's label).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub teacher_actions: Vec<f32>,
    /// A student's command slot at this step (the goal offset, or its odometry's offset to
    /// p*; empty for pi_j): with `o_prop`, everything the student read.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub command: Vec<f32>,
    /// A `measured_velocity` student's velocity input at this step (body frame, m/s; empty
    /// for the others).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub base_velocity: Vec<f32>,
    /// Body-frame force (N) and torque (N m) applied during this step, after alpha (or the
    /// replay scale).
    pub force_n: [f32; 3],
    pub torque_nm: [f32; 3],
    /// Torso height above the world floor at the start of the step (m).
    pub base_height_m: f32,
    /// Torso position in the world at the start of the step (m; empty in older traces).
    #[serde(default)]
    pub base_pos_m: Vec<f32>,
    /// The raw o_prop the policy read at this step (before the normaliser; the first
    /// `prop_dim` entries of the observation, `warl_sim::task::obs_dims`; empty in older
    /// traces): what `scripts/sim2sim.sh --trace` records in MuJoCo, to compare.
    #[serde(default)]
    pub o_prop: Vec<f32>,
    /// Feet touching the terrain at the start of the step, and the phase they say:
    /// `stance` (some) or `flight` (none).
    pub feet_in_contact: u32,
    /// Non-foot links touching the terrain at the start of the step (Table II's N_contact):
    /// a knee or thigh on a hurdle's top is a contact the two engines may meet differently
    /// (0 in older traces).
    #[serde(default)]
    pub link_contacts: u32,
    pub phase: String,
    /// Where the wrench came from: `none`, `policy` (alpha) or `replay` (scale).
    pub wrench_source: String,
}

#[derive(Serialize)]
struct EvalReport {
    success_rate: f64,
    episodes: usize,
    goal_success_rate: f64,
    stay_success_rate: f64,
    goal_episodes: usize,
    stay_episodes: usize,
    mean_return: f64,
    mean_length: f64,
    terminated_rate: f64,
    /// Highest base height of each episode (m above the floor), over the successful goal
    /// episodes and the failed ones: a success that never rose above the obstacle would be
    /// a physics bug, not a jump.
    peak_base_height_m: SplitStats,
    /// Distance from p* at each episode's end (m), over the goal episodes' successes and
    /// failures: a goal failure that jumped but landed off the mark reads here.
    final_position_error_m: SplitStats,
    /// The mean of that distance over every episode, stay ones included: the same number as
    /// `scripts/sim2sim.sh` prints for MuJoCo, for the side-by-side.
    mean_final_position_error_m: Option<f64>,
    /// Goal tasks: the attitude error at each goal episode's end (deg), over the successes
    /// and the failures (`success_orientation_deg` judges it).
    #[serde(skip_serializing_if = "Option::is_none")]
    final_orientation_error_deg: Option<SplitStats>,
    /// Why the goal episodes failed, one count per reason of `warl_sim::Failure` (a goal
    /// failure that landed on the mark but turned reads `orientation`); the same keys as
    /// `scripts/sim2sim.sh` prints for MuJoCo.
    goal_failure_reasons: BTreeMap<&'static str, usize>,
    /// The same count over the stay-in-place episodes (p* is the start: a stay failure that
    /// drifted reads `position`, one that fell `fell`); sim2sim prints the same keys.
    stay_failure_reasons: BTreeMap<&'static str, usize>,
    /// Dynamic tasks (Backflip, BarrelRoll): the rotation about the task axis at the end of
    /// each goal episode (deg), over the successes and the failures (Table III judges it).
    #[serde(skip_serializing_if = "Option::is_none")]
    rotation_deg: Option<SplitStats>,
    /// `--teacher`: the student's imitation error on its own states (on the teacher's, with
    /// `--teacher-acts`).
    #[serde(skip_serializing_if = "Option::is_none")]
    imitation: Option<Imitation>,
    /// IslandTraverse: how the goal episodes used the two footholds.
    #[serde(skip_serializing_if = "Option::is_none")]
    footholds: Option<FootholdUse>,
    /// How the joints moved, over every episode (`scripts/sim2sim.sh` prints the same).
    motion: Motion,
    alpha: f32,
    /// Scale of the replayed saved wrench, when --replay was given.
    #[serde(skip_serializing_if = "Option::is_none")]
    replay_scale: Option<f32>,
    /// pi_w's closed-loop share of the replay, when --replay-feedback was given.
    #[serde(skip_serializing_if = "Option::is_none")]
    replay_feedback: Option<f32>,
    stochastic: bool,
    /// The task's start-velocity noise in effect (m/s, 0: every episode starts at rest).
    reset_velocity_noise_m_s: f32,
    /// rapier solver iterations of this eval (the run's own unless --solver-iterations).
    solver_iterations: usize,
    /// rapier's joint model of this eval (`configs/sim.toml`'s, or the robot file's).
    joint_model: &'static str,
    /// --friction / --motor-strength / --contact-frequency / --contact-damping, when given.
    #[serde(skip_serializing_if = "Randomization::is_off")]
    randomization: Randomization,
    checkpoint_iteration: u64,
    /// A student's DAgger iterations (checkpoint_iteration is then its teacher's).
    #[serde(skip_serializing_if = "Option::is_none")]
    distill_iterations: Option<u64>,
    /// --ensemble: the students that acted with --checkpoint's, their actions averaged.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    ensemble: Vec<PathBuf>,
    task: String,
    robot: String,
}

/// Foothold use over the goal episodes (IslandTraverse): does the policy step on the islands,
/// or clear the gap in one jump (the paper's observed behaviour)?
#[derive(Serialize, Debug, PartialEq)]
struct FootholdUse {
    /// Mean separate touchdowns of a foot on a foothold per goal episode.
    touchdowns_per_episode: f64,
    /// Mean policy steps ending with a foot on a foothold per goal episode.
    steps_per_episode: f64,
    /// Share of the goal episodes, and of the successful ones, with at least one touchdown.
    episodes_touching: f64,
    successes_touching: Option<f64>,
}

/// A statistic over the goal episodes, split into successes and failures.
#[derive(Serialize, Debug, PartialEq)]
struct SplitStats {
    goal_success: Option<Stats>,
    goal_failure: Option<Stats>,
}

#[derive(Serialize, Debug, PartialEq)]
struct Stats {
    min: f64,
    mean: f64,
    max: f64,
}

/// The failures of the goal episodes (`stay` false) or of the stay-in-place ones (`stay`
/// true) counted by reason, every reason of the task's kind present.
fn failure_reasons(
    kind: TaskKind,
    reports: &[EpisodeReport],
    stay: bool,
) -> BTreeMap<&'static str, usize> {
    let mut out: BTreeMap<_, _> = Failure::all(kind).iter().map(|f| (f.name(), 0)).collect();
    for f in reports
        .iter()
        .filter(|r| r.stay_in_place == stay)
        .filter_map(|r| r.failure)
    {
        *out.entry(f.name()).or_default() += 1;
    }
    out
}

/// The goal episodes' final rotation (deg), successes and failures; None for goal tasks.
fn rotation_deg(reports: &[EpisodeReport]) -> Option<SplitStats> {
    if reports
        .iter()
        .filter(|r| !r.stay_in_place)
        .all(|r| r.rotation_rad.is_none())
    {
        return None;
    }
    Some(goal_split(reports, |r| r.rotation_rad.map(f32::to_degrees)))
}

/// A per-episode value over the goal episodes, split into successes and failures (None
/// values skipped).
fn goal_split(
    reports: &[EpisodeReport],
    value: impl Fn(&EpisodeReport) -> Option<f32>,
) -> SplitStats {
    let of = |ok: bool| {
        stats(
            reports
                .iter()
                .filter(|r| !r.stay_in_place && r.success == ok)
                .filter_map(&value),
        )
    };
    SplitStats {
        goal_success: of(true),
        goal_failure: of(false),
    }
}

/// How the goal episodes used the footholds; None on terrains without them.
fn foothold_use(reports: &[EpisodeReport]) -> Option<FootholdUse> {
    let goal: Vec<(u32, u32, bool)> = reports
        .iter()
        .filter(|r| !r.stay_in_place)
        .filter_map(|r| Some((r.foothold_touchdowns?, r.foothold_steps?, r.success)))
        .collect();
    if goal.is_empty() {
        return None;
    }
    let n = goal.len() as f64;
    let wins: Vec<_> = goal.iter().filter(|g| g.2).collect();
    Some(FootholdUse {
        touchdowns_per_episode: goal.iter().map(|g| g.0 as f64).sum::<f64>() / n,
        steps_per_episode: goal.iter().map(|g| g.1 as f64).sum::<f64>() / n,
        episodes_touching: goal.iter().filter(|g| g.0 > 0).count() as f64 / n,
        successes_touching: (!wins.is_empty())
            .then(|| wins.iter().filter(|g| g.0 > 0).count() as f64 / wins.len() as f64),
    })
}

/// [`EvalReport::motion`]: whether a motion is one a motor can follow.
#[derive(Serialize)]
struct Motion {
    /// The joint targets' mean change per policy step, `|q_ref(t) - q_ref(t-1)|^2` (rad^2;
    /// what `[regularization] target_rate` weighs): a policy that chatters between the
    /// joints' range ends reads ~1 and more.
    target_change_rad2_per_step: f64,
    /// Each episode's highest joint speed at a policy step (rad/s; the Go2's motors reach
    /// 20-30 rad/s).
    peak_joint_speed_rad_s: Option<Stats>,
}

fn motion(reports: &[warl_sim::EpisodeReport]) -> Motion {
    let steps: f64 = reports.iter().map(|r| r.length as f64).sum();
    let change: f64 = reports.iter().map(|r| r.target_change_rad2 as f64).sum();
    Motion {
        target_change_rad2_per_step: if steps > 0.0 { change / steps } else { 0.0 },
        peak_joint_speed_rad_s: stats(reports.iter().map(|r| r.peak_joint_speed_rad_s)),
    }
}

/// Min, mean and max of the finite values (None when there are none).
fn stats(v: impl Iterator<Item = f32>) -> Option<Stats> {
    let v: Vec<f64> = v.filter(|x| x.is_finite()).map(f64::from).collect();
    (!v.is_empty()).then(|| Stats {
        min: v.iter().copied().fold(f64::INFINITY, f64::min),
        mean: v.iter().sum::<f64>() / v.len() as f64,
        max: v.iter().copied().fold(f64::NEG_INFINITY, f64::max),
    })
}

/// `--reset-velocity-noise V` in place of the task's `reset_velocity_noise_m_s`, checked by
/// the task's own validation and named after the flag that set it.
pub fn override_reset_velocity_noise(cfg: &mut EnvConfig, v: Option<f32>) -> Result<()> {
    if let Some(v) = v {
        cfg.task.reset_velocity_noise_m_s = v;
        cfg.task
            .validate()
            .with_context(|| format!("--reset-velocity-noise {v}"))?;
    }
    Ok(())
}

/// The curriculum of the run that holds `checkpoint` (its `curriculum.json`, found next to
/// `checkpoints/`).
fn run_curriculum(checkpoint: &Path, flag: &str) -> Result<(PathBuf, SwitchingCurriculum)> {
    let latest = crate::load::locate(checkpoint);
    let run_dir = latest
        .parent()
        .and_then(|d| d.parent())
        .unwrap_or(Path::new("."));
    let path = warl_curriculum::service::state_path(run_dir);
    let cur = SwitchingCurriculum::load(&path)
        .with_context(|| format!("{flag}: reading the curriculum state {}", path.display()))?;
    Ok((path, cur))
}

/// The wrench sequence to replay: --replay-wrench's file, else the run's W_saved.
fn saved_wrench(a: &PolicyArgs) -> Result<Vec<[f32; 6]>> {
    if let Some(file) = &a.replay_wrench {
        let text = std::fs::read_to_string(file)
            .with_context(|| format!("--replay-wrench: reading {}", file.display()))?;
        let w: SavedWrench = serde_json::from_str(&text).with_context(|| {
            format!(
                "--replay-wrench: {} is not a wrench sequence (`version`, `steps`)",
                file.display()
            )
        })?;
        warl_curriculum::saved_wrench::check_finite(&w.steps)
            .with_context(|| format!("--replay-wrench: {}", file.display()))?;
        anyhow::ensure!(
            !w.steps.is_empty(),
            "--replay-wrench: {} holds no steps",
            file.display()
        );
        return Ok(w.steps);
    }
    let (path, cur) = run_curriculum(&a.checkpoint, "--replay")?;
    let steps = cur.saved_wrench().steps.clone();
    anyhow::ensure!(
        !steps.is_empty(),
        "--replay: {} holds no saved wrench yet",
        path.display()
    );
    Ok(steps)
}

/// The environment config a policy is run in: the task and robot, --reset-velocity-noise,
/// and the solver iterations the policy was trained with (or --solver-iterations).
pub fn env_config(a: &PolicyArgs) -> Result<EnvConfig> {
    anyhow::ensure!((0.0..=1.0).contains(&a.alpha), "--alpha: must be in [0, 1]");
    let mut cfg = EnvConfig::load(&a.robot, &a.task)?;
    override_reset_velocity_noise(&mut cfg, a.reset_velocity_noise)?;
    crate::physics::apply(
        &mut cfg,
        a.solver_iterations,
        crate::load::trained_solver_iterations(&a.checkpoint)?,
    )?;
    let r = &mut cfg.sim.randomization;
    r.friction = a.friction;
    r.motor_strength = a.motor_strength;
    r.contact_frequency = a.contact_frequency;
    r.contact_damping = a.contact_damping;
    r.validate("--friction/--motor-strength/--contact-frequency/--contact-damping")?;
    Ok(cfg)
}

/// A loaded policy stepping a [`VecEnv`]: a `warl train` checkpoint (pi_j, with pi_w at
/// --alpha or the replayed W_saved) or a `warl distill` student (pi_s on its o_prop history).
/// One loop drives both: [`Driver::actions`], `env.step`, [`Driver::observe`].
pub struct Driver {
    kind: DriverKind,
    /// The checkpoint's training iteration (a student's: its teacher's), and a student's
    /// DAgger iterations.
    pub iteration: u64,
    pub distill_iterations: Option<u64>,
}

enum DriverKind {
    Teacher {
        model: Box<ActorCritic>,
        norm: ObsNormalizer,
        has_wrench: bool,
        stochastic: bool,
        rng: Box<rand_chacha::ChaCha8Rng>,
        obs: Vec<f32>,
        actions: Vec<f32>,
    },
    Student {
        /// --checkpoint's student, then --ensemble's; their joint actions are averaged.
        members: Vec<StudentMember>,
        prop_dim: usize,
        props: Vec<f32>,
        actions: Vec<f32>,
    },
}

/// One student and the inputs it reads, kept apart from the others of an ensemble.
struct StudentMember {
    student: warl_policy::Student,
    norm: ObsNormalizer,
    hist: warl_policy::PropHistory,
    commands: crate::distill::StudentCommands,
    /// A `measured_velocity` student's velocity input (noise-free, as eval reads it).
    velocity: Option<Box<crate::distill::StudentVelocity>>,
}

impl Driver {
    /// Loads `a.checkpoint` and builds `envs` robots of `cfg` for it, with its wrench source.
    pub fn new(
        a: &PolicyArgs,
        cfg: EnvConfig,
        envs: usize,
        threads: usize,
    ) -> Result<(Self, VecEnv)> {
        anyhow::ensure!(envs > 0, "--envs: must be at least 1");
        if crate::load::is_student(&a.checkpoint) {
            Self::student(a, cfg, envs, threads)
        } else {
            Self::teacher(a, cfg, envs, threads)
        }
    }

    pub fn is_student(&self) -> bool {
        matches!(self.kind, DriverKind::Student { .. })
    }

    /// Robot `i`'s command slot as the student reads it at the next [`Driver::actions`]
    /// (empty for pi_j, or a student without a command).
    pub fn command(&self, i: usize) -> &[f32] {
        self.input_slot(i, |d| (d.history_dim(), d.command_dim))
    }

    /// Robot `i`'s velocity input as a `measured_velocity` student reads it at the next
    /// [`Driver::actions`] (empty for pi_j and the other students).
    pub fn velocity(&self, i: usize) -> &[f32] {
        self.input_slot(i, |d| (d.history_dim() + d.command_dim, d.velocity_dim))
    }

    /// The slice `(offset, len)` of robot `i`'s student input row.
    fn input_slot(
        &self,
        i: usize,
        slot: impl Fn(&warl_policy::StudentDims) -> (usize, usize),
    ) -> &[f32] {
        match &self.kind {
            DriverKind::Student { members, .. } => {
                let StudentMember { student, hist, .. } = &members[0];
                let d = student.dims();
                let (offset, len) = slot(&d);
                let at = i * d.input_dim() + offset;
                &hist.rows()[at..at + len]
            }
            DriverKind::Teacher { .. } => &[],
        }
    }

    fn teacher(a: &PolicyArgs, cfg: EnvConfig, n: usize, threads: usize) -> Result<(Self, VecEnv)> {
        anyhow::ensure!(
            a.ensemble.is_empty(),
            "--ensemble: --checkpoint {} is a training run; an ensemble is of `warl distill` students",
            a.checkpoint.display()
        );
        let (model, norm, meta) = crate::load::policy(&a.checkpoint, "--checkpoint")?;
        let has_wrench = model.has_wrench();
        anyhow::ensure!(
            a.alpha == 0.0 || has_wrench,
            "--alpha {}: this checkpoint has no wrench policy",
            a.alpha
        );
        let mut env = VecEnv::new(cfg, n, threads, a.seed, has_wrench)?;
        fits_env(&model, &env).with_context(|| {
            format!(
                "--checkpoint {} on task `{}`, robot `{}`",
                a.checkpoint.display(),
                a.task,
                a.robot
            )
        })?;
        let source = match a.replay {
            Some(k) => {
                anyhow::ensure!(
                    a.alpha == 0.0,
                    "--replay excludes --alpha: the wrench comes from W_saved, not from the policy"
                );
                anyhow::ensure!(
                    k.is_finite() && (0.0..=1.0).contains(&k),
                    "--replay: must be in [0, 1], got {k}"
                );
                let feedback = match a.replay_feedback {
                    Some(b) => {
                        anyhow::ensure!(
                            b.is_finite() && (0.0..=1.0).contains(&b),
                            "--replay-feedback: must be in [0, 1], got {b}"
                        );
                        anyhow::ensure!(
                            has_wrench,
                            "--replay-feedback: this checkpoint has no wrench policy"
                        );
                        let (_, cur) = run_curriculum(&a.checkpoint, "--replay-feedback")?;
                        Some(warl_sim::ReplayFeedback {
                            share: b,
                            alpha: cur.feedback_alpha() as f32,
                        })
                    }
                    None => None,
                };
                WrenchSource::Replay {
                    scale: k,
                    saved: std::sync::Arc::new(saved_wrench(a)?),
                    feedback,
                }
            }
            None if a.alpha > 0.0 => WrenchSource::Policy { alpha: a.alpha },
            None => WrenchSource::None,
        };
        env.set_wrench_source(source);
        env.set_iteration(meta.iteration);
        let kind = DriverKind::Teacher {
            model: Box::new(model),
            norm,
            has_wrench,
            stochastic: a.stochastic,
            rng: Box::new(<rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(a.seed)),
            obs: vec![0.0f32; n * env.obs_dim()],
            actions: vec![0.0f32; n * env.action_dim()],
        };
        let driver = Driver {
            kind,
            iteration: meta.iteration,
            distill_iterations: None,
        };
        Ok((driver, env))
    }

    fn student(a: &PolicyArgs, cfg: EnvConfig, n: usize, threads: usize) -> Result<(Self, VecEnv)> {
        anyhow::ensure!(
            a.alpha == 0.0 && a.replay.is_none(),
            "--alpha / --replay: a student has no wrench"
        );
        anyhow::ensure!(
            !a.stochastic,
            "--stochastic: a student is deterministic (it regresses the teacher's mean action)"
        );
        let (student, norm, meta) = crate::load::student(&a.checkpoint)?;
        if meta.task != a.task || meta.robot != a.robot {
            tracing::warn!(
                student_task = %meta.task,
                student_robot = %meta.robot,
                task = %a.task,
                robot = %a.robot,
                "running a student on another task or robot than it was distilled on"
            );
        }
        let (prop_dim, _) = warl_sim::task::obs_dims(cfg.task.kind, cfg.robot.num_joints());
        let mut env = VecEnv::new(cfg, n, threads, a.seed, false)?;
        env.set_wrench_source(WrenchSource::None);
        env.set_iteration(meta.teacher_iteration);
        let mut members = Vec::with_capacity(1 + a.ensemble.len());
        let mut loaded = vec![(a.checkpoint.clone(), student, norm, meta.config.odometry)];
        for path in &a.ensemble {
            anyhow::ensure!(
                crate::load::is_student(path),
                "--ensemble {}: not a `warl distill` student (no student.json)",
                path.display()
            );
            let (s, norm, m) = crate::load::student(path)?;
            loaded.push((path.clone(), s, norm, m.config.odometry));
        }
        for (path, student, norm, odometry) in loaded {
            let d = student.dims();
            anyhow::ensure!(
                d.prop_dim == prop_dim && d.num_joints == env.num_joints(),
                "student {} expects o_prop {} / joints {}, task `{}` on `{}` has {prop_dim} / {}",
                path.display(),
                d.prop_dim,
                d.num_joints,
                a.task,
                a.robot,
                env.num_joints()
            );
            members.push(StudentMember {
                commands: crate::distill::StudentCommands::new(odometry, &env)?,
                velocity: crate::distill::StudentVelocity::new(&d, &env, 0.0, a.seed)?
                    .map(Box::new),
                hist: warl_policy::PropHistory::new(n, d),
                student,
                norm,
            });
        }
        let mut driver = Driver {
            kind: DriverKind::Student {
                members,
                prop_dim,
                props: vec![0.0f32; n * prop_dim],
                actions: Vec::new(),
            },
            iteration: meta.teacher_iteration,
            distill_iterations: Some(meta.iterations),
        };
        driver.push_history(&env, &|_| true)?;
        Ok((driver, env))
    }

    /// The student's history takes each robot's current o_prop (normalised by the student's
    /// own normaliser, which covers o_prop only), command (from odometry, if it was
    /// distilled with it) and measured velocity (if it reads one); `restart(i)` clears robot
    /// i's.
    fn push_history(&mut self, env: &VecEnv, restart: &dyn Fn(usize) -> bool) -> Result<()> {
        if let DriverKind::Student {
            members,
            prop_dim,
            props,
            ..
        } = &mut self.kind
        {
            let (n, od, pd) = (env.num_envs(), env.obs_dim(), *prop_dim);
            let obs = env.observations();
            for m in members {
                for i in 0..n {
                    props[i * pd..(i + 1) * pd].copy_from_slice(&obs[i * od..i * od + pd]);
                }
                m.norm.normalize(props)?;
                m.hist.push_rows(props, pd, restart);
                let dim = m.commands.dim();
                m.hist
                    .set_commands(&m.commands.next(env, obs, restart), dim)?;
                if let Some(v) = &mut m.velocity {
                    v.set(&mut m.hist, obs, od)?;
                }
            }
        }
        Ok(())
    }

    /// The action batch for the robots' current state: per robot, the 12 joint actions and
    /// (with a wrench policy) its 7 wrench actions.
    pub fn actions(&mut self, env: &VecEnv) -> Result<&[f32]> {
        let n = env.num_envs();
        match &mut self.kind {
            DriverKind::Teacher {
                model,
                norm,
                has_wrench,
                stochastic,
                rng,
                obs,
                actions,
            } => {
                obs.copy_from_slice(env.observations());
                norm.normalize(obs)?;
                // A replay's closed-loop share (--replay-feedback) is the frozen pi_w's mean,
                // as in training.
                let replay = matches!(env.wrench_source(), WrenchSource::Replay { .. });
                let (joint, wrench) = if *stochastic {
                    let out = model.act(obs, n, rng.as_mut(), *has_wrench)?;
                    let w = if replay {
                        out.wrench_mean
                    } else {
                        out.wrench_actions
                    };
                    (out.joint_actions, w)
                } else {
                    model.act_deterministic(obs, n)?
                };
                env.pack_actions(&joint, wrench.as_deref(), actions);
                Ok(actions)
            }
            DriverKind::Student {
                members, actions, ..
            } => {
                *actions = members[0].student.act(members[0].hist.rows(), n)?;
                for m in &members[1..] {
                    let more = m.student.act(m.hist.rows(), n)?;
                    actions.iter_mut().zip(&more).for_each(|(a, b)| *a += b);
                }
                let k = members.len() as f32;
                if k > 1.0 {
                    actions.iter_mut().for_each(|a| *a /= k);
                }
                Ok(actions)
            }
        }
    }

    /// After `env.step`: the student's history takes the new observations, restarting the
    /// robots whose episode `ended` (terminated or truncated).
    pub fn observe(&mut self, env: &VecEnv, ended: &[bool]) -> Result<()> {
        self.push_history(env, &|i| ended[i])
    }
}

/// Per robot, whether its episode ended in this step (terminated or truncated).
pub fn ended(out: &warl_sim::StepBuffers) -> Vec<bool> {
    (out.terminated.iter().zip(&out.truncated))
        .map(|(t, u)| *t || *u)
        .collect()
}

/// Runs `driver` until `episodes` have ended (and, with `trace`, robot 0's first episode),
/// recording robot 0's first episode step by step into `trace`.
fn episodes(
    driver: &mut Driver,
    env: &mut VecEnv,
    episodes: usize,
    mut trace: Option<&mut Vec<TraceStep>>,
    mut shadow: Option<&mut Shadow>,
) -> Result<Vec<EpisodeReport>> {
    let ad = env.action_dim();
    let mut reports = Vec::new();
    let mut tracing_done = false;
    while reports.len() < episodes || (trace.is_some() && !tracing_done) {
        let tracing = trace.is_some() && !tracing_done;
        // Read before `actions`, which borrows the driver (the command is the last observe's).
        let (command, velocity) = if tracing {
            (driver.command(0).to_vec(), driver.velocity(0).to_vec())
        } else {
            (Vec::new(), Vec::new())
        };
        let own = driver.actions(env)?;
        if let Some(s) = shadow.as_mut() {
            s.record(env, own)?;
        }
        let actions = match shadow.as_ref() {
            Some(s) if s.acts => &s.teacher[..],
            _ => own,
        };
        if let (Some(t), true) = (trace.as_mut(), tracing) {
            let mut row = trace_step(env, &actions[..ad], own);
            if let Some(s) = shadow.as_ref() {
                row.teacher_actions = s.teacher[..env.num_joints()].to_vec();
            }
            row.command = command;
            row.base_velocity = velocity;
            t.push(row);
        }
        let out = env.step(actions)?;
        tracing_done |= out.episodes.iter().any(|e| e.env == 0);
        reports.extend(out.episodes.iter().cloned());
        let ended = ended(out);
        if let Some(s) = shadow.as_mut() {
            s.advance(&ended);
        }
        driver.observe(env, &ended)?;
    }
    Ok(reports)
}

/// `--save-wrench`: W_saved built from the successful episodes' applied wrenches, in the order
/// they ended, with the run's n_succ, eta and kappa (Sec. III-D, Eqs. 10-12).
fn save_wrench(a: &PolicyArgs, reports: &[EpisodeReport], path: &Path) -> Result<()> {
    anyhow::ensure!(
        a.alpha > 0.0,
        "--save-wrench: needs --alpha > 0 (only the wrench policy's episodes record a wrench)"
    );
    let (_, cur) = run_curriculum(&a.checkpoint, "--save-wrench")?;
    let c = cur.config();
    let seqs: Vec<&Vec<[f32; 6]>> = reports
        .iter()
        .filter(|r| r.success)
        .filter_map(|r| r.wrench.as_ref())
        .collect();
    // Fewer successes than n_succ still give one median (of all of them).
    let params = BlendParams {
        n_succ: c.n_succ.min(seqs.len()).max(1),
        eta: c.eta,
        kappa: c.kappa,
    };
    let mut buf = WrenchBuffer::new();
    for s in &seqs {
        buf.push(s, params)?;
    }
    anyhow::ensure!(
        !buf.saved().is_empty(),
        "--save-wrench: no successful episode, nothing to save"
    );
    let text = serde_json::to_string(buf.saved())?;
    std::fs::write(path, text)
        .with_context(|| format!("--save-wrench: writing {}", path.display()))?;
    tracing::info!(
        sequences = seqs.len(),
        updates = buf.saved().version,
        "--save-wrench: wrote {}",
        path.display()
    );
    Ok(())
}

/// Robot 0's step about to be taken with `action` (its row of the action batch); `own`: the
/// evaluated policy's actions (the same unless its teacher acts).
fn trace_step(env: &VecEnv, action: &[f32], own: &[f32]) -> TraceStep {
    let spec = &env.spec;
    let e = &env.envs()[0];
    let nj = env.num_joints();
    let mut q_ref = vec![0.0f32; nj];
    spec.joint_targets(&action[..nj], spec.cfg.sim.lambda_joint, &mut q_ref);
    let wrench_action = (action.len() > nj).then(|| &action[nj..]);
    let w = e
        .wrench_for(spec, env.wrench_source(), wrench_action)
        .to_array();
    let feet = e.rw.foot_contacts();
    let step = e.episode_step();
    TraceStep {
        step,
        time_s: step as f32 * spec.cfg.sim.policy_dt(),
        joint_targets: q_ref,
        joint_actions: own[..nj].to_vec(),
        teacher_actions: Vec::new(),
        command: Vec::new(),
        base_velocity: Vec::new(),
        force_n: [w[0], w[1], w[2]],
        torque_nm: [w[3], w[4], w[5]],
        base_height_m: e.rw.torso().translation().z,
        base_pos_m: {
            let p = e.rw.torso().translation();
            vec![p.x, p.y, p.z]
        },
        o_prop: {
            let (prop, _) = warl_sim::task::obs_dims(spec.cfg.task.kind, nj);
            env.observations()[..prop].to_vec()
        },
        feet_in_contact: feet,
        link_contacts: e.rw.link_contacts(),
        phase: if feet > 0 { "stance" } else { "flight" }.into(),
        wrench_source: match env.wrench_source() {
            WrenchSource::None => "none",
            WrenchSource::Policy { .. } => "policy",
            WrenchSource::Replay { .. } => "replay",
        }
        .into(),
    }
}

pub fn run(a: EvalArgs) -> Result<()> {
    anyhow::ensure!(a.episodes > 0, "--episodes: must be at least 1");
    let cfg = env_config(&a.policy)?;
    let solver_iterations = cfg.sim.solver_iterations;
    let joint_model = cfg.sim.joint_model.name();
    let randomization = cfg.sim.randomization.clone();
    let noise = cfg.task.reset_velocity_noise_m_s;
    let kind = cfg.task.kind;
    let (mut driver, mut env) = Driver::new(&a.policy, cfg, a.envs, a.threads)?;
    let mut trace = a.trace.as_ref().map(|_| Vec::new());
    let mut shadow = match &a.teacher {
        Some(_) if !driver.is_student() => {
            anyhow::bail!(
                "--teacher: the checkpoint is a joint policy already; give a `warl distill` output"
            )
        }
        Some(path) => Some(Shadow::new(path, &env, a.teacher_acts)?),
        None => None,
    };
    let mut reports = episodes(
        &mut driver,
        &mut env,
        a.episodes,
        trace.as_mut(),
        shadow.as_mut(),
    )?;
    if let (Some(path), Some(t)) = (&a.trace, &trace) {
        let mut text = String::new();
        for s in t {
            text.push_str(&serde_json::to_string(s)?);
            text.push('\n');
        }
        std::fs::write(path, text)
            .with_context(|| format!("--trace: writing {}", path.display()))?;
    }
    let (iteration, distill_iterations) = (driver.iteration, driver.distill_iterations);
    let a_policy = &a.policy;
    reports.truncate(a.episodes);
    if let Some(path) = &a.save_wrench {
        save_wrench(&a.policy, &reports, path)?;
    }
    let rate = |f: &dyn Fn(&warl_sim::EpisodeReport) -> bool| {
        let sel: Vec<_> = reports.iter().filter(|r| f(r)).collect();
        let s = sel.iter().filter(|r| r.success).count();
        (
            if sel.is_empty() {
                0.0
            } else {
                s as f64 / sel.len() as f64
            },
            sel.len(),
        )
    };
    let (all, _) = rate(&|_| true);
    let (goal, ng) = rate(&|r| !r.stay_in_place);
    let (stay, ns) = rate(&|r| r.stay_in_place);
    let k = reports.len() as f64;
    let r = EvalReport {
        success_rate: all,
        episodes: reports.len(),
        goal_success_rate: goal,
        stay_success_rate: stay,
        goal_episodes: ng,
        stay_episodes: ns,
        mean_return: reports.iter().map(|r| r.ret as f64).sum::<f64>() / k,
        mean_length: reports.iter().map(|r| r.length as f64).sum::<f64>() / k,
        terminated_rate: reports.iter().filter(|r| r.terminated).count() as f64 / k,
        peak_base_height_m: goal_split(&reports, |r| Some(r.peak_base_height_m)),
        final_position_error_m: goal_split(&reports, |r| r.final_position_error_m),
        mean_final_position_error_m: stats(reports.iter().filter_map(|r| r.final_position_error_m))
            .map(|s| s.mean),
        final_orientation_error_deg: (kind == TaskKind::Goal).then(|| {
            goal_split(&reports, |r| {
                r.final_orientation_error_rad.map(f32::to_degrees)
            })
        }),
        goal_failure_reasons: failure_reasons(kind, &reports, false),
        stay_failure_reasons: failure_reasons(kind, &reports, true),
        rotation_deg: rotation_deg(&reports),
        imitation: shadow.as_ref().map(Shadow::report),
        footholds: foothold_use(&reports),
        motion: motion(&reports),
        alpha: a_policy.alpha,
        replay_scale: a_policy.replay,
        replay_feedback: a_policy.replay_feedback,
        stochastic: a_policy.stochastic,
        reset_velocity_noise_m_s: noise,
        solver_iterations,
        joint_model,
        randomization,
        checkpoint_iteration: iteration,
        distill_iterations,
        ensemble: a_policy.ensemble.clone(),
        task: a_policy.task.clone(),
        robot: a_policy.robot.clone(),
    };
    if a.json {
        println!("{}", serde_json::to_string(&r)?);
    } else {
        println!(
            "success {:.3} over {} episodes (goal {:.3} of {}, stay {:.3} of {}), mean return {:.2}",
            r.success_rate, r.episodes, r.goal_success_rate, r.goal_episodes, r.stay_success_rate, r.stay_episodes, r.mean_return
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_skip_non_finite_values_and_empty_is_none() {
        let s = stats([0.5f32, f32::NEG_INFINITY, 1.5, f32::NAN].into_iter()).unwrap();
        assert_eq!(
            s,
            Stats {
                min: 0.5,
                mean: 1.0,
                max: 1.5
            }
        );
        assert_eq!(stats([f32::NEG_INFINITY].into_iter()), None);
    }
}
