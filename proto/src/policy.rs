//! Policy weights broadcast by the learner.
//!
//! The weights are opaque bytes here (safetensors, produced and parsed by
//! the learner/actor crates) so that this crate stays free of tensor
//! libraries; the observation normaliser travels alongside because actors
//! must normalise exactly as the learner did for that version.

use serde::{Deserialize, Serialize};

use crate::frame::{FrameReader, FrameWriter};
use crate::tensor::{check_finite, check_len};
use crate::{Limits, ProtoError};

const MAGIC: [u8; 4] = *b"WRLP";

/// A new policy version and the normaliser statistics it was trained with.
#[derive(Debug, Clone, PartialEq)]
pub struct PolicyUpdate {
    /// Learner iteration that produced these weights.
    pub version: u64,
    /// 0 for the first publication of `version`; the learner republishes the same weights
    /// with a higher attempt when no rollout of this version arrived in time (a lost weights
    /// message or a lost batch), and an actor acts on a version again only for a higher
    /// attempt than the one it used.
    pub attempt: u32,
    /// Safetensors bytes (opaque to this crate).
    pub weights: Vec<u8>,
    /// Running observation mean.
    pub obs_mean: Vec<f32>,
    /// Running observation variance (non-negative).
    pub obs_var: Vec<f32>,
    /// Number of samples behind the running statistics.
    pub obs_count: f64,
}

/// Header fields; the three blocks follow raw.
#[derive(Serialize, Deserialize)]
struct Envelope {
    version: u64,
    attempt: u32,
    weights_len: u64,
    norm_len: u32,
    obs_count: f64,
}

impl PolicyUpdate {
    /// Checks normaliser shape, finiteness and domain.
    pub fn validate(&self, limits: &Limits) -> Result<(), ProtoError> {
        Limits::check(
            "obs_mean",
            self.obs_mean.len() as u64,
            limits.max_dim as u64,
        )?;
        check_len("obs_var", self.obs_mean.len() as u64, self.obs_var.len())?;
        check_finite("obs_mean", &self.obs_mean)?;
        check_finite("obs_var", &self.obs_var)?;
        if let Some(i) = self.obs_var.iter().position(|v| *v < 0.0) {
            return Err(ProtoError::invalid(
                "obs_var",
                format!("negative variance at index {i}"),
            ));
        }
        if !(self.obs_count.is_finite() && self.obs_count >= 0.0) {
            return Err(ProtoError::invalid(
                "obs_count",
                format!("{} is not a finite non-negative count", self.obs_count),
            ));
        }
        Ok(())
    }

    /// Frames the update: envelope, then weights, obs_mean, obs_var blocks.
    pub fn encode(&self) -> Vec<u8> {
        let env = Envelope {
            version: self.version,
            attempt: self.attempt,
            weights_len: self.weights.len() as u64,
            norm_len: self.obs_mean.len() as u32,
            obs_count: self.obs_count,
        };
        let payload = self.weights.len() + 4 * (self.obs_mean.len() + self.obs_var.len());
        let mut w = FrameWriter::new(MAGIC, &env, payload);
        w.bytes(&self.weights);
        w.f32s(&self.obs_mean);
        w.f32s(&self.obs_var);
        w.finish()
    }

    /// Decodes and validates an update.
    pub fn decode(buf: &[u8], limits: &Limits) -> Result<Self, ProtoError> {
        let (env, mut r): (Envelope, _) = FrameReader::open(buf, MAGIC, "PolicyUpdate", limits)?;
        Limits::check("weights", env.weights_len, limits.max_bytes)?;
        Limits::check("obs_mean", env.norm_len as u64, limits.max_dim as u64)?;
        r.expect_payload(env.weights_len + 8 * env.norm_len as u64)?;
        let update = PolicyUpdate {
            version: env.version,
            attempt: env.attempt,
            weights: r.bytes("weights", env.weights_len)?,
            obs_mean: r.f32s("obs_mean", env.norm_len as u64)?,
            obs_var: r.f32s("obs_var", env.norm_len as u64)?,
            obs_count: env.obs_count,
        };
        update.validate(limits)?;
        Ok(update)
    }
}
