//! Per-iteration learner telemetry.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::curriculum::Phase;
use crate::json::{self, finite, in_range, short};
use crate::keys::validate_id;
use crate::ProtoError;

/// Published as JSON on `learner_stats(run)` once per learner iteration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LearnerStats {
    pub run: String,
    pub iteration: u64,
    pub policy_version: u64,
    /// Mean reward per env step over the iteration.
    pub mean_reward: f32,
    /// Episodes that ended in the iteration.
    pub episodes: u64,
    /// Over those `episodes`, in [0, 1]; null when none ended (an actor's burn-in after a
    /// start), so that a consumer never reads "no episodes" as "all failed".
    pub success_rate: Option<f32>,
    /// In [0, 1].
    pub alpha: f32,
    pub phase: Phase,
    pub policy_loss: f32,
    pub value_loss: f32,
    pub entropy: f32,
    pub kl: f32,
    pub learning_rate: f32,
    pub collect_steps_per_s: f64,
    pub learn_time_s: f64,
    pub collect_time_s: f64,
    /// Largest `learner version - batch policy_version` consumed.
    pub policy_lag_max: u64,
    /// Batches discarded (too stale, queue full).
    pub dropped_batches: u64,
    /// Messages that failed decode/validation.
    pub rejected_messages: u64,
    pub live_actors: Vec<String>,
    /// Actors whose batches the learner drops: their rollouts alone made an update fail
    /// (absent from messages of older learners).
    #[serde(default)]
    pub quarantined_actors: Vec<String>,
    /// Per-term reward means.
    pub reward_terms: BTreeMap<String, f32>,
}

impl LearnerStats {
    /// Checks id, ranges and finiteness.
    pub fn validate(&self) -> Result<(), ProtoError> {
        validate_id("run", &self.run)?;
        match (self.success_rate, self.episodes) {
            (Some(r), 1..) => in_range("success_rate", r as f64, 0.0, 1.0)?,
            (None, 0) => {}
            (Some(_), 0) => {
                return Err(ProtoError::invalid(
                    "success_rate",
                    "a rate over 0 episodes (must be null)",
                ))
            }
            (None, _) => {
                return Err(ProtoError::invalid(
                    "success_rate",
                    "null although episodes ended",
                ))
            }
        }
        in_range("alpha", self.alpha as f64, 0.0, 1.0)?;
        for (field, v) in [
            ("mean_reward", self.mean_reward as f64),
            ("policy_loss", self.policy_loss as f64),
            ("value_loss", self.value_loss as f64),
            ("entropy", self.entropy as f64),
            ("kl", self.kl as f64),
            ("learning_rate", self.learning_rate as f64),
            ("collect_steps_per_s", self.collect_steps_per_s),
            ("learn_time_s", self.learn_time_s),
            ("collect_time_s", self.collect_time_s),
        ] {
            finite(field, v)?;
        }
        for a in &self.live_actors {
            validate_id("live_actors", a)?;
        }
        for a in &self.quarantined_actors {
            validate_id("quarantined_actors", a)?;
        }
        for (name, v) in &self.reward_terms {
            short("reward_terms.name", name, 256)?;
            finite("reward_terms", *v as f64)?;
        }
        Ok(())
    }

    /// Validates, then serialises with the protocol version.
    pub fn to_json(&self) -> Result<String, ProtoError> {
        self.validate()?;
        json::to_json("LearnerStats", self)
    }

    /// Parses and validates.
    pub fn from_json(bytes: impl AsRef<[u8]>) -> Result<Self, ProtoError> {
        let s: Self = json::from_json("LearnerStats", bytes.as_ref())?;
        s.validate()?;
        Ok(s)
    }
}
