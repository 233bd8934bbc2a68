//! The saved wrench sequence W_saved (paper Sec. III-D).
//!
//! Published (latched) by the curriculum and replayed, attenuated by sigma,
//! by actors during the joint-only adaptation phase.

use serde::{Deserialize, Serialize};

use crate::episode::validate_steps;
use crate::frame::{FrameReader, FrameWriter};
use crate::json::{self, in_range};
use crate::keys::validate_id;
use crate::{Limits, ProtoError};

const MAGIC: [u8; 4] = *b"WRLW";

/// W_saved: one body-frame wrench `[fx, fy, fz, tx, ty, tz]` per policy step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SavedWrench {
    /// Increases every time the curriculum updates W_saved.
    pub version: u64,
    pub steps: Vec<[f32; 6]>,
}

impl SavedWrench {
    /// Checks the length cap and finiteness.
    pub fn validate(&self, limits: &Limits) -> Result<(), ProtoError> {
        validate_steps("steps", &self.steps, limits)
    }

    /// Frames the sequence (postcard envelope, no raw blocks).
    pub fn encode(&self) -> Vec<u8> {
        FrameWriter::new(MAGIC, self, 0).finish()
    }

    /// Decodes and validates a sequence.
    pub fn decode(buf: &[u8], limits: &Limits) -> Result<Self, ProtoError> {
        let (saved, reader): (Self, _) = FrameReader::open(buf, MAGIC, "SavedWrench", limits)?;
        reader.expect_payload(0)?;
        saved.validate(limits)?;
        Ok(saved)
    }
}

/// W_saved as JSON, for any Zenoh client (`warl/<run>/curriculum/wrench/json`, latched,
/// republished with the curriculum state after every learner iteration). The binary
/// [`SavedWrench`] topic stays the actors' source.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SavedWrenchJson {
    pub run: String,
    /// [`SavedWrench::version`].
    pub version: u64,
    /// The curriculum's alpha now (Algorithm 1).
    pub alpha: f32,
    /// The scale adaptation actors replay W_saved at (the state's `replay_scale`: sigma, or
    /// on the replay ramp; outside adaptation phases it is not applied).
    pub replay_scale: f32,
    /// One body-frame wrench `[fx, fy, fz, tx, ty, tz]` (N, N m) per policy step.
    pub steps: Vec<[f32; 6]>,
}

impl SavedWrenchJson {
    /// Checks id, ranges, the sequence cap and finiteness.
    pub fn validate(&self) -> Result<(), ProtoError> {
        validate_id("run", &self.run)?;
        in_range("alpha", self.alpha as f64, 0.0, 1.0)?;
        in_range("replay_scale", self.replay_scale as f64, 0.0, 1.0)?;
        validate_steps("steps", &self.steps, &Limits::default())
    }

    /// Validates, then serialises with the protocol version.
    pub fn to_json(&self) -> Result<String, ProtoError> {
        self.validate()?;
        json::to_json("SavedWrenchJson", self)
    }

    /// Parses and validates.
    pub fn from_json(bytes: impl AsRef<[u8]>) -> Result<Self, ProtoError> {
        let s: Self = json::from_json("SavedWrenchJson", bytes.as_ref())?;
        s.validate()?;
        Ok(s)
    }

    /// Largest |force| and |torque| over the steps (N, N m).
    pub fn peaks(&self) -> (f32, f32) {
        self.steps.iter().fold((0.0f32, 0.0f32), |(f, t), w| {
            let n = |a: &[f32]| a.iter().map(|x| x * x).sum::<f32>().sqrt();
            (f.max(n(&w[..3])), t.max(n(&w[3..])))
        })
    }
}
