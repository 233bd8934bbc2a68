//! Errors of the bus layer.
//!
//! Configuration errors name the Zenoh config key that was rejected, so a
//! typo in a deployment file or CLI flag points straight at the culprit.

use warl_proto::ProtoError;

/// Why a bus operation failed.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// A Zenoh configuration key could not be set or the file could not be read.
    #[error("zenoh config key {key:?}: {reason}")]
    Config { key: String, reason: String },
    /// A Zenoh operation (open, declare, put, get, ...) failed.
    #[error("zenoh {op} on {key:?}: {source}")]
    Zenoh {
        op: &'static str,
        key: String,
        #[source]
        source: zenoh::Error,
    },
    /// A key could not be built (bad run/actor id).
    #[error(transparent)]
    Proto(#[from] ProtoError),
}

impl BusError {
    /// Wraps a Zenoh error with the operation and key it concerned.
    pub(crate) fn zenoh(op: &'static str, key: impl Into<String>, source: zenoh::Error) -> Self {
        BusError::Zenoh {
            op,
            key: key.into(),
            source,
        }
    }
}

/// Result alias for this crate.
pub type Result<T, E = BusError> = std::result::Result<T, E>;
