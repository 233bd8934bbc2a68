//! Receiver-side caps on message sizes.
//!
//! Decoders check these *before* allocating, so a corrupt or hostile header
//! cannot make a learner allocate gigabytes or loop for minutes.

/// Upper bounds enforced by every `decode`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// Maximum encoded message size in bytes.
    pub max_bytes: u64,
    /// Maximum number of parallel environments (N) in a rollout.
    pub max_envs: u32,
    /// Maximum number of steps (T) in a rollout.
    pub max_steps: u32,
    /// Maximum per-step vector width (obs, joints, wrench, normalizer length).
    pub max_dim: u32,
    /// Maximum number of policy steps in one wrench sequence.
    pub max_sequence_len: u32,
    /// Maximum number of wrench sequences in one [`crate::EpisodeBatch`].
    pub max_sequences: u32,
    /// Maximum number of episode reports in one message.
    pub max_episodes: u32,
    /// Maximum number of named reward terms in one rollout.
    pub max_reward_terms: u32,
    /// Maximum length in bytes of any string (ids, task and term names).
    pub max_string: u32,
}

impl Limits {
    /// Checks `got <= limit`, naming the field otherwise.
    pub(crate) fn check(
        field: &'static str,
        got: u64,
        limit: u64,
    ) -> Result<(), crate::ProtoError> {
        if got > limit {
            Err(crate::ProtoError::TooLarge { field, got, limit })
        } else {
            Ok(())
        }
    }
}

impl Default for Limits {
    /// Sane defaults: 512 MiB, 65536 envs, 1024 steps, 4096-wide vectors,
    /// wrench sequences of at most 10 000 steps.
    fn default() -> Self {
        Limits {
            max_bytes: 512 * 1024 * 1024,
            max_envs: 65_536,
            max_steps: 1024,
            max_dim: 4096,
            max_sequence_len: 10_000,
            max_sequences: 65_536,
            max_episodes: 1 << 20,
            max_reward_terms: 256,
            max_string: 256,
        }
    }
}
