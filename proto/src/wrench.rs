//! The saved wrench sequence W_saved (paper Sec. III-D).
//!
//! Published (latched) by the curriculum and replayed, attenuated by sigma,
//! by actors during the joint-only adaptation phase.

use serde::{Deserialize, Serialize};

use crate::episode::validate_steps;
use crate::frame::{FrameReader, FrameWriter};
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
