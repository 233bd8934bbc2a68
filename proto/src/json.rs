//! JSON framing for the telemetry/state messages.
//!
//! These are JSON (not postcard) so that any Zenoh client, e.g. a Python
//! dashboard, can read them. The protocol version is added as a top-level
//! `protocol_version` field next to the message's own fields.

use serde::{de::DeserializeOwned, Deserialize, Serialize};

use crate::{ProtoError, PROTOCOL_VERSION};

/// Largest JSON document accepted (telemetry is small; this bounds parsing).
pub const MAX_JSON_BYTES: usize = 1 << 20;

#[derive(Serialize)]
struct VersionedRef<'a, T> {
    protocol_version: u16,
    #[serde(flatten)]
    body: &'a T,
}

#[derive(Deserialize)]
struct Versioned<T> {
    protocol_version: u16,
    #[serde(flatten)]
    body: T,
}

pub(crate) fn to_json<T: Serialize>(field: &'static str, body: &T) -> Result<String, ProtoError> {
    serde_json::to_string(&VersionedRef {
        protocol_version: PROTOCOL_VERSION,
        body,
    })
    .map_err(|e| ProtoError::Json {
        field,
        reason: e.to_string(),
    })
}

pub(crate) fn from_json<T: DeserializeOwned>(
    field: &'static str,
    bytes: &[u8],
) -> Result<T, ProtoError> {
    if bytes.len() > MAX_JSON_BYTES {
        return Err(ProtoError::TooLarge {
            field,
            got: bytes.len() as u64,
            limit: MAX_JSON_BYTES as u64,
        });
    }
    let v: Versioned<T> = serde_json::from_slice(bytes).map_err(|e| ProtoError::Json {
        field,
        reason: e.to_string(),
    })?;
    if v.protocol_version != PROTOCOL_VERSION {
        return Err(ProtoError::Version {
            got: v.protocol_version,
            expected: PROTOCOL_VERSION,
        });
    }
    Ok(v.body)
}

/// Fails unless `v` is finite.
pub(crate) fn finite(field: &'static str, v: f64) -> Result<(), ProtoError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(ProtoError::NonFinite { field, index: 0 })
    }
}

/// Fails unless `lo <= v <= hi` (and finite).
pub(crate) fn in_range(field: &'static str, v: f64, lo: f64, hi: f64) -> Result<(), ProtoError> {
    finite(field, v)?;
    if (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err(ProtoError::invalid(
            field,
            format!("{v} not in [{lo}, {hi}]"),
        ))
    }
}

/// Fails if a free-form string is longer than `max`.
pub(crate) fn short(field: &'static str, s: &str, max: usize) -> Result<(), ProtoError> {
    if s.len() > max {
        Err(ProtoError::TooLarge {
            field,
            got: s.len() as u64,
            limit: max as u64,
        })
    } else {
        Ok(())
    }
}
