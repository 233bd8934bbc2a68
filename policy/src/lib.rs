//! # warl-policy: the networks of WARL (Wrench-Augmented RL), and running them
//!
//! What an actor, `warl eval` and `warl export` need to act, without the learner (PPO, Adam,
//! TensorBoard, Zenoh): the models, their fast forward, the observation normaliser and the
//! file formats. The learner trains these same types (`warl-learner`).
//!
//! | module | what |
//! |---|---|
//! | [`config`] | [`PolicyConfig`]: network shapes (rsl_rl names and defaults) |
//! | [`model`] | [`ActorCritic`]: joint policy pi_j, optional wrench policy pi_w, critic |
//! | [`student`] | [`Student`] pi_s(a \| o_prop), [`PropHistory`]: the deployable student |
//! | [`odometry`] | [`Odometry`]: the student's dead-reckoned offset to p* (a deviation, off by default) |
//! | [`normalizer`] | [`ObsNormalizer`], rsl_rl's `EmpiricalNormalization` |
//! | [`distributions`] | diagonal Gaussian log-prob / entropy / KL (tensor and `f32`) |
//! | [`mlp`] | [`mlp::Mlp`]: fused forward and hand-written backward (the learner's step runs through it) |
//! | [`sgemm`] | single-threaded matrix products, [`single_threaded`] |
//! | `kernels` | the fused bias + ELU kernels of [`mlp`] |
//! | [`st`] | safetensors encode / decode with layout checks (models, students, optimiser state) |
//! | [`alloc`] | [`tune_allocator`]: keep freed tensor buffers for reuse (no page faults per step) |
//! | [`error`] | [`PolicyError`]: bad input is reported, never panicked on |

pub mod alloc;
pub mod config;
pub mod distributions;
pub mod error;
mod kernels;
pub mod mlp;
pub mod model;
pub mod normalizer;
pub mod odometry;
pub mod sgemm;
pub mod st;
pub mod student;

pub use alloc::tune_allocator;
pub use config::PolicyConfig;
pub use error::{PolicyError, Result};
pub use mlp::DenseLayer;
pub use model::{ActOutput, ActorCritic, ModelDims, WRENCH_DIM};
pub use normalizer::{NormalizerState, ObsNormalizer};
pub use odometry::{Odometry, OdometrySource};
pub use sgemm::single_threaded;
pub use student::{PropHistory, Student, StudentDims};
