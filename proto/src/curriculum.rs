//! The switching curriculum's published state (paper Sec. III-C/D).
//!
//! Latched by the curriculum service; actors read `phase` and `alpha` to
//! decide how wrenches are applied, dashboards read the rest.

use serde::{Deserialize, Serialize};

use crate::json::{self, in_range, short};
use crate::keys::validate_id;
use crate::ProtoError;

/// Which half of the switching curriculum (Algorithm 1) is running.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// Joint+Wrench learning: pi_j and pi_w trained under `alpha * w_t` (lines 3-10).
    JointWrench,
    /// Joint-only adaptation: pi_w frozen, pi_j trained under `sigma * W_saved(t)`
    /// (lines 12-18).
    Adaptation,
    /// alpha fell below epsilon (or a baseline run): a joint-only policy remains.
    Done,
}

impl Phase {
    /// The name it has in JSON (telemetry, `curriculum.json`) and in `metrics.jsonl`.
    pub fn as_str(self) -> &'static str {
        match self {
            Phase::JointWrench => "joint_wrench",
            Phase::Adaptation => "adaptation",
            Phase::Done => "done",
        }
    }
}

/// Snapshot of the curriculum, published as JSON on `curriculum_state(run)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CurriculumState {
    pub run: String,
    /// Number of completed JointWrench+Adaptation cycles.
    pub cycle: u32,
    pub phase: Phase,
    /// Curriculum coefficient in [0, 1].
    pub alpha: f32,
    /// Current success rate in [0, 1].
    pub zeta: f32,
    /// Change of the success rate since the last evaluation.
    pub delta_zeta: f32,
    /// Policy version (learner iteration) the state applies to.
    pub iteration: u64,
    /// Iterations spent in the current phase.
    pub phase_iterations: u64,
    /// Episodes counted in the current phase.
    pub episodes_in_phase: u64,
    /// Version of the saved wrench currently published.
    pub saved_wrench_version: u64,
    /// Length (steps) of the saved wrench currently published.
    pub saved_wrench_len: u32,
    /// Whether a phase ended because an iteration cap fired rather than convergence.
    pub cap_fired: bool,
    /// Training mode name (e.g. full WARL or a baseline).
    pub mode: String,
    /// Scale of the replayed saved wrench in the adaptation phase (sigma, Algorithm 1; on
    /// the replay ramp from 1 down to sigma, or down to 0 in the last adaptation with
    /// `final_replay_to_zero`).
    pub replay_scale: f32,
    /// Share b of the frozen pi_w's closed-loop wrench in the replay (not in the paper:
    /// `replay_feedback`, `w = replay_scale ((1 - b) W_saved(t) + b pi_w(s))`); 0 is the
    /// paper's replay. Absent in older messages (read as 0).
    #[serde(default)]
    pub replay_feedback: f32,
    /// alpha of eqs. (7)-(8) for pi_w's part of the replay: the alpha pi_w was trained at.
    #[serde(default)]
    pub feedback_alpha: f32,
}

impl CurriculumState {
    /// Checks id, ranges and finiteness.
    pub fn validate(&self) -> Result<(), ProtoError> {
        validate_id("run", &self.run)?;
        in_range("alpha", self.alpha as f64, 0.0, 1.0)?;
        in_range("zeta", self.zeta as f64, 0.0, 1.0)?;
        in_range("delta_zeta", self.delta_zeta as f64, -1.0, 1.0)?;
        in_range("replay_scale", self.replay_scale as f64, 0.0, 1.0)?;
        in_range("replay_feedback", self.replay_feedback as f64, 0.0, 1.0)?;
        in_range("feedback_alpha", self.feedback_alpha as f64, 0.0, 1.0)?;
        short("mode", &self.mode, 256)
    }

    /// Validates, then serialises with the protocol version.
    pub fn to_json(&self) -> Result<String, ProtoError> {
        self.validate()?;
        json::to_json("CurriculumState", self)
    }

    /// Parses and validates.
    pub fn from_json(bytes: impl AsRef<[u8]>) -> Result<Self, ProtoError> {
        let s: Self = json::from_json("CurriculumState", bytes.as_ref())?;
        s.validate()?;
        Ok(s)
    }
}
