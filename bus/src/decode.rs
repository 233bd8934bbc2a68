//! Uniform decoding of every wire message, so subscribers can be generic.

use warl_proto::{
    CurriculumState, EpisodeBatch, LearnerStats, Limits, PolicyUpdate, ProtoError, RolloutBatch,
    SavedWrench,
};

/// A message that can be decoded (and validated) from a Zenoh payload.
pub trait Decode: Sized {
    /// Human-readable name for logs.
    const NAME: &'static str;
    /// Decodes and validates; never panics on bad input.
    fn decode(bytes: &[u8], limits: &Limits) -> Result<Self, ProtoError>;
}

macro_rules! binary {
    ($($t:ty),*) => {$(
        impl Decode for $t {
            const NAME: &'static str = stringify!($t);
            fn decode(bytes: &[u8], limits: &Limits) -> Result<Self, ProtoError> {
                <$t>::decode(bytes, limits)
            }
        }
    )*};
}

macro_rules! json {
    ($($t:ty),*) => {$(
        impl Decode for $t {
            const NAME: &'static str = stringify!($t);
            fn decode(bytes: &[u8], _limits: &Limits) -> Result<Self, ProtoError> {
                <$t>::from_json(bytes)
            }
        }
    )*};
}

binary!(RolloutBatch, PolicyUpdate, EpisodeBatch, SavedWrench);
json!(CurriculumState, LearnerStats);
