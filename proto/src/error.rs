//! One error type for every decode/validate failure.
//!
//! Every variant names the offending field so that a rejected message can be
//! logged (and counted) by the receiver with enough context to find the bug
//! in the sender, without ever panicking on hostile or corrupt input.

/// Why a message was rejected (or could not be produced).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProtoError {
    /// The buffer does not start with the magic bytes of the expected message kind.
    #[error("bad magic for {kind}: expected {expected:?}, got {got:?}")]
    Magic {
        kind: &'static str,
        expected: [u8; 4],
        got: Vec<u8>,
    },
    /// The sender speaks another protocol version.
    #[error("protocol version mismatch: got {got}, expected {expected}")]
    Version { got: u16, expected: u16 },
    /// The buffer ends before the header says it should.
    #[error("truncated {field}: need {needed} bytes, got {got}")]
    Truncated {
        field: &'static str,
        needed: u64,
        got: u64,
    },
    /// The buffer is longer than the header says it should be.
    #[error("length mismatch: header implies {expected} bytes, got {got}")]
    Length { expected: u64, got: u64 },
    /// A size, count or dimension exceeds the configured [`crate::Limits`].
    #[error("{field} too large: {got} > limit {limit}")]
    TooLarge {
        field: &'static str,
        got: u64,
        limit: u64,
    },
    /// A tensor's element count disagrees with the shape header.
    #[error("shape mismatch for {field}: expected {expected} elements, got {got}")]
    Shape {
        field: &'static str,
        expected: u64,
        got: u64,
    },
    /// A float is NaN or infinite.
    #[error("non-finite value in {field} at index {index}")]
    NonFinite { field: &'static str, index: u64 },
    /// A value is outside its allowed domain (e.g. a done flag that is not 0/1).
    #[error("invalid {field}: {reason}")]
    Invalid { field: &'static str, reason: String },
    /// The postcard envelope could not be decoded.
    #[error("malformed {field} envelope: {reason}")]
    Envelope { field: &'static str, reason: String },
    /// JSON could not be parsed or produced.
    #[error("malformed JSON for {field}: {reason}")]
    Json { field: &'static str, reason: String },
}

impl ProtoError {
    /// Shorthand for [`ProtoError::Invalid`].
    pub(crate) fn invalid(field: &'static str, reason: impl Into<String>) -> Self {
        ProtoError::Invalid {
            field,
            reason: reason.into(),
        }
    }
}
