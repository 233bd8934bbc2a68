//! warl-sim: the rapier simulation of the WARL paper's robots and tasks (no networking).
//!
//! - [`config`]: robot, task, physics and reward files (`configs/`), embedded defaults.
//! - [`terrain`]: the Sec. IV-B terrains as boxes, with exact height queries.
//! - [`physics`]: one robot in one rapier world: PD torques, torso wrench, state, resets.
//! - [`wrench`]: the wrench action, eqs. (3) and (5)-(8), and the curriculum's wrench source.
//! - [`task`]: rewards (Tables II-III), success criteria and observations (Sec. IV-C).
//! - [`randomization`]: physics drawn per episode (friction, motor strength, pushes).
//! - [`env`]: one environment and the vectorised batch [`VecEnv`].
//! - [`explore`]: the exploration experiment of Sec. II-B.
//! - [`bench`]: throughput of the whole environment step.

pub mod bench;
pub mod config;
pub mod env;
pub mod explore;
pub mod math;
pub mod physics;
pub mod randomization;
pub mod task;
pub mod terrain;
pub mod wrench;

pub use config::{
    EnvConfig, JointModel, RewardConfig, RobotConfig, SimParams, TaskConfig, TaskKind,
};
pub use env::{Env, EnvSpec, EpisodeReport, StepBuffers, VecEnv};
pub use randomization::Randomization;
pub use task::Failure;
pub use wrench::{ReplayFeedback, Wrench, WrenchSource, WRENCH_ACTION_DIM};

/// Errors of the simulation crate; each names the file or field and the reason.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("{file}: cannot parse: {reason}")]
    Config { file: String, reason: String },
    #[error("{file}: field `{field}`: {reason}")]
    Invalid {
        file: String,
        field: String,
        reason: String,
    },
    #[error("unknown {what} `{name}` (known: {known})")]
    Unknown {
        what: &'static str,
        name: String,
        known: String,
    },
    #[error("{path}: {reason}")]
    Io { path: String, reason: String },
    #[error("{0}")]
    Robot(String),
}
