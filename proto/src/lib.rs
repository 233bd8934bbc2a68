//! Wire protocol of warl: key expressions, messages and their codecs.
//!
//! Everything that crosses Zenoh is defined here so that every role (learner,
//! actors, curriculum, external tools) agrees on bytes and keys. Decoders
//! never trust the sender: sizes are capped by [`Limits`], shapes, finiteness
//! and flag domains are checked, and failures are a [`ProtoError`] naming the
//! field, never a panic.
//!
//! - [`keys`]: key expressions under `warl/<run>/...`.
//! - Binary (framed postcard + raw LE `f32` blocks): [`RolloutBatch`],
//!   [`PolicyUpdate`], [`EpisodeBatch`], [`SavedWrench`] — `encode` / `decode`.
//! - JSON (readable from any Zenoh client): [`CurriculumState`],
//!   [`LearnerStats`], [`SavedWrenchJson`] — `to_json` / `from_json`.

mod curriculum;
mod episode;
mod error;
mod frame;
mod json;
pub mod keys;
mod limits;
mod policy;
mod rollout;
mod stats;
mod tensor;
mod wrench;

pub use curriculum::{CurriculumState, Phase};
pub use episode::{EpisodeBatch, EpisodeReport, WrenchSequence};
pub use error::ProtoError;
pub use json::MAX_JSON_BYTES;
pub use limits::Limits;
pub use policy::PolicyUpdate;
pub use rollout::{CollectTimes, RolloutBatch, WRENCH_DIM};
pub use stats::LearnerStats;
pub use wrench::{SavedWrench, SavedWrenchJson};

/// Version of the wire format; carried by every message and checked on decode.
/// 2: rollout batches carry the behaviour means (`joint_mean`, `wrench_mean`) and the
/// actor's [`CollectTimes`]. 3: [`LearnerStats`] carries `episodes`, and its `success_rate` is
/// null when none ended.
pub const PROTOCOL_VERSION: u16 = 3;
