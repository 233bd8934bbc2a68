//! Errors of the curriculum crate. Every variant that is about a value names the field (or
//! the sequence/step) so that a bad config or a corrupted checkpoint can be fixed by hand.

use std::path::PathBuf;

/// Everything that can go wrong in this crate. No public function panics on bad input; it
/// returns one of these instead.
#[derive(Debug, thiserror::Error)]
pub enum CurriculumError {
    /// A [`crate::CurriculumConfig`] value is out of its range.
    #[error("invalid curriculum config: {field} {reason}")]
    InvalidConfig {
        /// Field name as written in the config file (e.g. `sigma`, `zeta.beta`).
        field: &'static str,
        /// What the value must satisfy, and the value seen.
        reason: String,
    },
    /// A deserialised curriculum state is inconsistent (corrupted or hand-edited file).
    #[error("invalid curriculum state: {field} {reason}")]
    InvalidState {
        /// Field name in the serialised state (e.g. `alpha`, `buffer.saved.steps[3]`).
        field: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A wrench sequence handed to [`crate::SwitchingCurriculum::record_episode`] holds a
    /// NaN or infinite component; nothing of that episode was recorded.
    #[error("wrench sequence has a non-finite value at step {step}, component {component}")]
    NonFiniteWrench {
        /// Policy step within the episode.
        step: usize,
        /// Component index: 0..3 force (x, y, z), 3..6 torque (x, y, z).
        component: usize,
    },
    /// A helper argument (e.g. of [`crate::delta_for_batch`]) is out of range.
    #[error("invalid argument {name}: {reason}")]
    InvalidArgument {
        /// Argument name.
        name: &'static str,
        /// What it must satisfy.
        reason: String,
    },
    /// Reading or writing a state file failed.
    #[error("i/o error on {path}: {source}")]
    Io {
        /// The file involved.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A state file is not valid JSON for this crate's format (this includes validation
    /// failures, which serde reports with the message of [`CurriculumError::InvalidState`]).
    #[error("cannot parse curriculum state {path}: {source}")]
    Parse {
        /// The file involved.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: serde_json::Error,
    },
    /// Serialising the state failed (only possible with a bug: all numbers are finite).
    #[error("cannot serialise curriculum state: {0}")]
    Serialise(#[source] serde_json::Error),
}

/// Shorthand used across the crate.
pub type Result<T, E = CurriculumError> = std::result::Result<T, E>;

pub(crate) fn config_err(field: &'static str, reason: impl Into<String>) -> CurriculumError {
    CurriculumError::InvalidConfig {
        field,
        reason: reason.into(),
    }
}

pub(crate) fn state_err(field: impl Into<String>, reason: impl Into<String>) -> CurriculumError {
    CurriculumError::InvalidState {
        field: field.into(),
        reason: reason.into(),
    }
}
