//! Configuration: the robot, task, physics and reward files under `configs/`.
//!
//! Every number the simulation uses comes from one of these files (the project's single
//! source of truth); the files are embedded in the binary so that `warl train` runs from any
//! directory, and a user file of the same shape replaces an embedded one. Unknown keys and
//! out-of-range values are errors that name the key.

// `!(x > 0.0)` is deliberate throughout: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use serde::Deserialize;
use std::path::Path;

use crate::SimError;

/// How the robot's joints are modelled in rapier (see README: chosen by `warl bench sim`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum JointModel {
    /// Reduced coordinates: joints cannot drift, dense mass matrix per substep.
    Multibody,
    /// Constraint joints between free bodies: faster, may stretch under large loads.
    Impulse,
}

impl JointModel {
    /// The name configs and reports spell it with.
    pub fn name(self) -> &'static str {
        match self {
            JointModel::Multibody => "multibody",
            JointModel::Impulse => "impulse",
        }
    }
}

/// Physics and action parameters shared by every task (`configs/sim.toml`).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimParams {
    /// Physics step in seconds (paper: 5 ms).
    pub dt: f32,
    /// Physics steps per policy step (paper: 4, i.e. a 50 Hz policy).
    pub decimation: u32,
    /// rapier solver iterations per physics step (rapier's substeps: dt is split).
    pub solver_iterations: usize,
    /// rapier's stabilization (position-correction) passes per substep (its default: 1).
    /// 0 skips the pass: faster, but joint and contact errors are then corrected only
    /// through the velocity bias.
    #[serde(default = "one")]
    pub stabilization_iterations: usize,
    /// Warm-start joint impulses from the previous substep (rapier's `warmstart_joints`,
    /// off by default there). Stiffer joints per solver iteration.
    #[serde(default)]
    pub warmstart_joints: bool,
    pub joint_model: JointModel,
    /// lambda^joint of eq. (2).
    pub lambda_joint: f32,
    /// lambda^wrench of eqs. (3), (6), (7).
    pub lambda_wrench: f32,
    /// f^max of eq. (4) in N.
    pub f_max: f32,
    /// tau^max of eq. (4) in N m.
    pub tau_max: f32,
    /// Seconds the robot settles under PD at q_def before the reset snapshot is taken.
    pub settle_s: f32,
    /// An episode terminates when the base falls this far below the start height (m).
    pub fall_depth: f32,
    /// A linear or angular body speed above this (m/s, rad/s) is treated as a blown-up state.
    pub max_body_speed: f32,
    /// Friction coefficient of the terrain.
    pub terrain_friction: f32,
    /// Per-episode physics randomisation (off unless a training config or `warl eval`
    /// sets it; configs/sim.toml leaves it empty).
    #[serde(default)]
    pub randomization: crate::randomization::Randomization,
}

fn one() -> usize {
    1
}

/// A robot: actuation figures plus its MJCF text (`configs/robots/<name>.toml`).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    pub name: String,
    /// MJCF file name, relative to the TOML file.
    pub mjcf: String,
    /// Body that receives the wrench (the paper's torso link).
    pub torso: String,
    pub joints: Vec<String>,
    pub feet: Vec<String>,
    pub q_def: Vec<f32>,
    pub q_range: Vec<f32>,
    /// z*: standing base height at q_def (paper Sec. IV-D).
    pub z_star: f32,
    pub kp: Vec<f32>,
    pub kd: Vec<f32>,
    pub torque_limits: Vec<f32>,
    pub velocity_limits: Vec<f32>,
    /// Solver iterations this robot needs (overrides `configs/sim.toml`): stiff gains on a
    /// heavy body need more with impulse joints.
    #[serde(default)]
    pub solver_iterations: Option<usize>,
    /// Joint model this robot needs (overrides `configs/sim.toml`): rapier models
    /// armature (reflected rotor inertia) with multibody joints only.
    #[serde(default)]
    pub joint_model: Option<JointModel>,
    /// Reflected rotor inertia per joint (kg m^2, in `joints` order; MuJoCo's `<joint
    /// armature>`), replacing the MJCF's: a geared motor's rotor, which the link inertias
    /// leave out. Needs multibody joints; `warl scene` passes it on to MuJoCo.
    #[serde(default)]
    pub armature: Option<Vec<f32>>,
    /// The MJCF document, filled in by the loader.
    #[serde(skip)]
    pub mjcf_text: String,
}

/// Terrain layouts of Sec. IV-B (distances along +x from the start at the origin).
#[derive(Debug, Clone, Deserialize)]
#[serde(tag = "type", rename_all = "kebab-case", deny_unknown_fields)]
pub enum TerrainConfig {
    Flat {
        half_extent: f32,
    },
    Hurdle {
        distance: f32,
        height: f32,
        thickness: f32,
    },
    Ledge {
        distance: f32,
        height: f32,
    },
    Gap {
        start: f32,
        width: f32,
        depth: f32,
    },
    Islands {
        start: f32,
        width: f32,
        depth: f32,
        foothold_size: f32,
        /// x positions of the footholds' centres (on the y = 0 line).
        footholds: Vec<f32>,
    },
}

/// Goal-reaching (Table II) or dynamic (Table III) task.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TaskKind {
    Goal,
    Backflip,
    BarrelRoll,
}

impl TaskKind {
    pub fn is_dynamic(self) -> bool {
        !matches!(self, TaskKind::Goal)
    }
}

/// A task (`configs/tasks/<name>.toml`).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskConfig {
    pub name: String,
    pub kind: TaskKind,
    pub terrain: TerrainConfig,
    /// Goal distance along +x (goal tasks); ignored by dynamic tasks.
    #[serde(default)]
    pub goal_distance: f32,
    /// Probability that an episode targets the start (stay in place), paper: 0.1.
    pub stay_probability: f32,
    /// Episode length in seconds (paper: 4 s).
    pub episode_s: f32,
    /// Goal success: position tolerance (m) and orientation tolerance (deg).
    #[serde(default = "default_goal_pos_tol")]
    pub success_position_m: f32,
    #[serde(default = "default_goal_rot_tol")]
    pub success_orientation_deg: f32,
    /// Dynamic success: rotation tolerance (deg) and height tolerance (m).
    #[serde(default = "default_dyn_rot_tol")]
    pub success_rotation_deg: f32,
    #[serde(default = "default_dyn_height_tol")]
    pub success_height_m: f32,
    /// Not in the paper: at each reset the whole robot gets a horizontal velocity drawn
    /// uniformly from +-this value (m/s) on x and y (legged_gym randomises +-0.5 m/s on
    /// every base velocity axis). Why: with 0 every episode of a task starts from the same
    /// settled pose, so a deterministic evaluation replays one trajectory N times.
    /// Impulse joints only (a multibody keeps its velocities in joint coordinates).
    #[serde(default)]
    pub reset_velocity_noise_m_s: f32,
}
fn default_goal_pos_tol() -> f32 {
    0.2
}
fn default_goal_rot_tol() -> f32 {
    45.0
}
fn default_dyn_rot_tol() -> f32 {
    22.5
}
fn default_dyn_height_tol() -> f32 {
    0.1
}

/// Reward weights of Tables II and III (`configs/rewards.toml`).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RewardConfig {
    pub goal: GoalRewards,
    pub dynamic: DynamicRewards,
    /// w_cur(i) = base^(decay^i) (Table I).
    pub w_cur_base: f32,
    pub w_cur_decay: f32,
    /// kappa-like torque weight inside the no-wrench penalty (|f|^2 + 100 |tau|^2).
    pub no_wrench_torque_weight: f32,
    /// Multiply every weighted term by the policy step (legged_gym's convention, which the
    /// paper's Isaac Gym code follows): weights are then rates per second and returns stay
    /// O(1), so the critic's loss does not swamp the actor's gradient under the shared
    /// grad-norm clip.
    pub scale_by_policy_dt: bool,
    /// Not in the paper (off at 0, the paper's rule): weight of the joint targets' rate,
    /// `|q_ref(t) - q_ref(t-1)|^2` (rad^2 per policy step; per second like the others under
    /// `scale_by_policy_dt`), legged_gym's `action_rate` on eq. (2)'s targets. A deployable
    /// policy may not chatter its targets between the joints' range ends every 20 ms
    /// (docs/deviations.md, "Target rate"). Only a training config's `[regularization]` sets
    /// it (validated there); configs/rewards.toml cannot (an unknown field).
    #[serde(skip)]
    pub target_rate: f32,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GoalRewards {
    pub target_position: f32,
    pub stand_pose: f32,
    pub stand_dof: f32,
    pub angular_velocity: f32,
    pub collision: f32,
    pub no_wrench: f32,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DynamicRewards {
    pub target_angle: f32,
    pub stand_height: f32,
    pub stand_dof: f32,
    pub angular_velocity: f32,
    pub no_tilt: f32,
    pub collision: f32,
    pub no_wrench: f32,
}

/// Everything an environment needs.
#[derive(Debug, Clone)]
pub struct EnvConfig {
    pub sim: SimParams,
    pub robot: RobotConfig,
    pub task: TaskConfig,
    pub rewards: RewardConfig,
}

/// The configuration files compiled into the binary.
pub mod embedded {
    pub const SIM: &str = include_str!("../../configs/sim.toml");
    pub const REWARDS: &str = include_str!("../../configs/rewards.toml");
    pub const ROBOTS: &[(&str, &str, &str)] = &[
        (
            "go2",
            include_str!("../../configs/robots/go2.toml"),
            include_str!("../../configs/robots/go2.xml"),
        ),
        (
            "kleiyn",
            include_str!("../../configs/robots/kleiyn.toml"),
            include_str!("../../configs/robots/kleiyn.xml"),
        ),
    ];
    pub const TASKS: &[(&str, &str)] = &[
        (
            "hurdle-jump",
            include_str!("../../configs/tasks/hurdle-jump.toml"),
        ),
        (
            "ledge-jump",
            include_str!("../../configs/tasks/ledge-jump.toml"),
        ),
        (
            "gap-leap",
            include_str!("../../configs/tasks/gap-leap.toml"),
        ),
        (
            "island-traverse",
            include_str!("../../configs/tasks/island-traverse.toml"),
        ),
        (
            "backflip",
            include_str!("../../configs/tasks/backflip.toml"),
        ),
        (
            "barrel-roll",
            include_str!("../../configs/tasks/barrel-roll.toml"),
        ),
        ("reach", include_str!("../../configs/tasks/reach.toml")),
        ("explore", include_str!("../../configs/tasks/explore.toml")),
    ];
}

fn parse<T: serde::de::DeserializeOwned>(what: &str, text: &str) -> Result<T, SimError> {
    toml::from_str(text).map_err(|e| SimError::Config {
        file: what.to_string(),
        reason: e.to_string(),
    })
}

fn bad(file: &str, field: &str, reason: impl Into<String>) -> SimError {
    SimError::Invalid {
        file: file.to_string(),
        field: field.to_string(),
        reason: reason.into(),
    }
}

impl SimParams {
    pub fn from_toml(text: &str) -> Result<Self, SimError> {
        let p: Self = parse("sim", text)?;
        p.validate()?;
        Ok(p)
    }
    pub fn embedded() -> Result<Self, SimError> {
        Self::from_toml(embedded::SIM)
    }
    pub fn validate(&self) -> Result<(), SimError> {
        let f = "sim";
        if !(self.dt > 0.0 && self.dt <= 0.05) {
            return Err(bad(f, "dt", "must be in (0, 0.05] s"));
        }
        if self.decimation == 0 || self.decimation > 100 {
            return Err(bad(f, "decimation", "must be in 1..=100"));
        }
        if self.solver_iterations == 0 || self.solver_iterations > 64 {
            return Err(bad(f, "solver_iterations", "must be in 1..=64"));
        }
        if self.stabilization_iterations > 16 {
            return Err(bad(f, "stabilization_iterations", "must be in 0..=16"));
        }
        for (name, v) in [
            ("lambda_joint", self.lambda_joint),
            ("lambda_wrench", self.lambda_wrench),
        ] {
            if !(v > 0.0 && v.is_finite()) {
                return Err(bad(f, name, "must be positive"));
            }
        }
        for (name, v) in [("f_max", self.f_max), ("tau_max", self.tau_max)] {
            if !(v >= 0.0 && v.is_finite()) {
                return Err(bad(f, name, "must be >= 0"));
            }
        }
        if !(self.settle_s >= 0.0 && self.settle_s < 30.0) {
            return Err(bad(f, "settle_s", "must be in [0, 30) s"));
        }
        if !(self.fall_depth > 0.0) {
            return Err(bad(f, "fall_depth", "must be positive"));
        }
        if !(self.max_body_speed > 0.0) {
            return Err(bad(f, "max_body_speed", "must be positive"));
        }
        if !(self.terrain_friction >= 0.0) {
            return Err(bad(f, "terrain_friction", "must be >= 0"));
        }
        self.randomization.validate(f)
    }
    /// Policy step in seconds.
    pub fn policy_dt(&self) -> f32 {
        self.dt * self.decimation as f32
    }
}

impl RobotConfig {
    /// Parse a robot TOML; `mjcf_text` is the MJCF the TOML's `mjcf` names.
    pub fn from_toml(text: &str, mjcf_text: String) -> Result<Self, SimError> {
        let mut r: Self = parse("robot", text)?;
        r.mjcf_text = mjcf_text;
        r.validate()?;
        Ok(r)
    }
    /// An embedded robot by name (`go2`, `kleiyn`).
    pub fn embedded(name: &str) -> Result<Self, SimError> {
        let (_, toml, xml) = embedded::ROBOTS
            .iter()
            .find(|(n, _, _)| *n == name)
            .ok_or_else(|| SimError::Unknown {
                what: "robot",
                name: name.to_string(),
                known: embedded::ROBOTS
                    .iter()
                    .map(|r| r.0)
                    .collect::<Vec<_>>()
                    .join(", "),
            })?;
        Self::from_toml(toml, xml.to_string())
    }
    /// A robot TOML file on disk; its MJCF is read relative to it.
    pub fn from_file(path: &Path) -> Result<Self, SimError> {
        let text = read(path)?;
        let r: Self = parse(&path.display().to_string(), &text)?;
        let xml_path = path.parent().unwrap_or(Path::new(".")).join(&r.mjcf);
        Self::from_toml(&text, read(&xml_path)?)
    }
    /// Built-in name or path to a `.toml` file.
    pub fn load(name_or_path: &str) -> Result<Self, SimError> {
        if name_or_path.ends_with(".toml") {
            Self::from_file(Path::new(name_or_path))
        } else {
            Self::embedded(name_or_path)
        }
    }
    pub fn num_joints(&self) -> usize {
        self.joints.len()
    }
    pub fn validate(&self) -> Result<(), SimError> {
        let f = "robot";
        let n = self.joints.len();
        if n == 0 {
            return Err(bad(f, "joints", "must list at least one joint"));
        }
        for (name, v) in [
            ("q_def", &self.q_def),
            ("q_range", &self.q_range),
            ("kp", &self.kp),
            ("kd", &self.kd),
            ("torque_limits", &self.torque_limits),
            ("velocity_limits", &self.velocity_limits),
        ] {
            if v.len() != n {
                return Err(bad(
                    f,
                    name,
                    format!("has {} entries but `joints` has {n}", v.len()),
                ));
            }
            if v.iter().any(|x| !x.is_finite()) {
                return Err(bad(f, name, "entries must be finite"));
            }
        }
        for (name, v) in [
            ("q_range", &self.q_range),
            ("torque_limits", &self.torque_limits),
            ("velocity_limits", &self.velocity_limits),
        ] {
            if v.iter().any(|x| *x <= 0.0) {
                return Err(bad(f, name, "entries must be positive"));
            }
        }
        if self.kp.iter().chain(&self.kd).any(|x| *x < 0.0) {
            return Err(bad(f, "kp/kd", "gains must be >= 0"));
        }
        if let Some(a) = &self.armature {
            if a.len() != n {
                return Err(bad(
                    f,
                    "armature",
                    format!("has {} entries but `joints` has {n}", a.len()),
                ));
            }
            if a.iter().any(|x| !(x.is_finite() && *x >= 0.0)) {
                return Err(bad(
                    f,
                    "armature",
                    "entries must be finite and >= 0 (kg m^2)",
                ));
            }
        }
        if !(self.z_star > 0.0 && self.z_star < 5.0) {
            return Err(bad(f, "z_star", "must be in (0, 5) m"));
        }
        if self.feet.is_empty() {
            return Err(bad(f, "feet", "must list the foot geoms"));
        }
        Ok(())
    }
}

impl TaskConfig {
    pub fn from_toml(text: &str) -> Result<Self, SimError> {
        let t: Self = parse("task", text)?;
        t.validate()?;
        Ok(t)
    }
    pub fn embedded(name: &str) -> Result<Self, SimError> {
        let (_, toml) = embedded::TASKS
            .iter()
            .find(|(n, _)| *n == name)
            .ok_or_else(|| SimError::Unknown {
                what: "task",
                name: name.to_string(),
                known: embedded::TASKS
                    .iter()
                    .map(|t| t.0)
                    .collect::<Vec<_>>()
                    .join(", "),
            })?;
        Self::from_toml(toml)
    }
    pub fn load(name_or_path: &str) -> Result<Self, SimError> {
        if name_or_path.ends_with(".toml") {
            Self::from_toml(&read(Path::new(name_or_path))?)
        } else {
            Self::embedded(name_or_path)
        }
    }
    pub fn validate(&self) -> Result<(), SimError> {
        let f = "task";
        if !(0.0..=1.0).contains(&self.stay_probability) {
            return Err(bad(f, "stay_probability", "must be in [0, 1]"));
        }
        if !(self.episode_s > 0.0 && self.episode_s <= 600.0) {
            return Err(bad(f, "episode_s", "must be in (0, 600] s"));
        }
        if self.kind == TaskKind::Goal && !(self.goal_distance.is_finite()) {
            return Err(bad(f, "goal_distance", "must be finite"));
        }
        for (name, v) in [
            ("success_position_m", self.success_position_m),
            ("success_orientation_deg", self.success_orientation_deg),
            ("success_rotation_deg", self.success_rotation_deg),
            ("success_height_m", self.success_height_m),
        ] {
            if !(v > 0.0) {
                return Err(bad(f, name, "must be positive"));
            }
        }
        if !(self.reset_velocity_noise_m_s.is_finite()
            && (0.0..=5.0).contains(&self.reset_velocity_noise_m_s))
        {
            return Err(bad(f, "reset_velocity_noise_m_s", "must be in [0, 5] m/s"));
        }
        crate::terrain::Terrain::new(&self.terrain).map(|_| ())
    }
}

impl RewardConfig {
    pub fn from_toml(text: &str) -> Result<Self, SimError> {
        let r: Self = parse("rewards", text)?;
        if !(r.w_cur_base > 0.0 && r.w_cur_base <= 1.0) {
            return Err(bad("rewards", "w_cur_base", "must be in (0, 1]"));
        }
        if !(r.w_cur_decay > 0.0 && r.w_cur_decay <= 1.0) {
            return Err(bad("rewards", "w_cur_decay", "must be in (0, 1]"));
        }
        Ok(r)
    }
    pub fn embedded() -> Result<Self, SimError> {
        Self::from_toml(embedded::REWARDS)
    }
    /// w_cur(i) = 0.01^(0.9999^i) of Table I, i = training iteration.
    pub fn w_cur(&self, iteration: u64) -> f32 {
        let e = (self.w_cur_decay as f64).powf(iteration as f64);
        (self.w_cur_base as f64).powf(e) as f32
    }
}

impl EnvConfig {
    /// The embedded sim and reward files with the named (or file) robot and task.
    pub fn load(robot: &str, task: &str) -> Result<Self, SimError> {
        let robot = RobotConfig::load(robot)?;
        let mut sim = SimParams::embedded()?;
        if let Some(n) = robot.solver_iterations {
            sim.solver_iterations = n;
            sim.validate()?;
        }
        if let Some(m) = robot.joint_model {
            sim.joint_model = m;
        }
        Ok(Self {
            sim,
            robot,
            task: TaskConfig::load(task)?,
            rewards: RewardConfig::embedded()?,
        })
    }
}

fn read(path: &Path) -> Result<String, SimError> {
    std::fs::read_to_string(path).map_err(|e| SimError::Io {
        path: path.display().to_string(),
        reason: e.to_string(),
    })
}
