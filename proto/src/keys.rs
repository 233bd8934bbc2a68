//! Zenoh key expressions, all under one run prefix `warl/<run>/...`.
//!
//! Keeping every key in one place means the learner, actors, curriculum and
//! any external (e.g. Python) client agree on the address space, and an id
//! containing `/`, `*` or `$` can never silently widen a subscription.

use crate::ProtoError;

/// Root of every key this project uses.
pub const ROOT: &str = "warl";

/// Checks that an id is non-empty and contains only `[A-Za-z0-9_-]`.
///
/// `field` names the id in the error (e.g. `"run"`, `"actor"`).
pub fn validate_id(field: &'static str, value: &str) -> Result<(), ProtoError> {
    if value.is_empty() {
        return Err(ProtoError::invalid(field, "id must not be empty"));
    }
    if let Some(c) = value
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || *c == '_' || *c == '-'))
    {
        return Err(ProtoError::invalid(
            field,
            format!("id {value:?} contains {c:?}; only [A-Za-z0-9_-] allowed"),
        ));
    }
    Ok(())
}

fn prefixed(run: &str, rest: &str) -> Result<String, ProtoError> {
    validate_id("run", run)?;
    Ok(format!("{ROOT}/{run}/{rest}"))
}

/// `warl/<run>/policy`: latest policy weights (latched).
pub fn policy(run: &str) -> Result<String, ProtoError> {
    prefixed(run, "policy")
}

/// `warl/<run>/rollouts/<actor>`: one actor's rollout batches.
pub fn rollouts(run: &str, actor: &str) -> Result<String, ProtoError> {
    validate_id("actor", actor)?;
    prefixed(run, &format!("rollouts/{actor}"))
}

/// `warl/<run>/rollouts/*`: every actor's rollout batches.
pub fn rollouts_all(run: &str) -> Result<String, ProtoError> {
    prefixed(run, "rollouts/*")
}

/// `warl/<run>/episodes/<actor>`: one actor's episode reports and wrench sequences.
pub fn episodes(run: &str, actor: &str) -> Result<String, ProtoError> {
    validate_id("actor", actor)?;
    prefixed(run, &format!("episodes/{actor}"))
}

/// `warl/<run>/episodes/*`: every actor's episode batches.
pub fn episodes_all(run: &str) -> Result<String, ProtoError> {
    prefixed(run, "episodes/*")
}

/// `warl/<run>/curriculum/state`: the curriculum state as JSON (latched).
pub fn curriculum_state(run: &str) -> Result<String, ProtoError> {
    prefixed(run, "curriculum/state")
}

/// `warl/<run>/curriculum/wrench`: the saved wrench sequence W_saved (latched).
pub fn curriculum_wrench(run: &str) -> Result<String, ProtoError> {
    prefixed(run, "curriculum/wrench")
}

/// `warl/<run>/curriculum/wrench/json`: W_saved with alpha and the replay scale as JSON
/// (latched), for clients outside Rust.
pub fn curriculum_wrench_json(run: &str) -> Result<String, ProtoError> {
    prefixed(run, "curriculum/wrench/json")
}

/// `warl/<run>/learner/stats`: per-iteration learner telemetry as JSON.
pub fn learner_stats(run: &str) -> Result<String, ProtoError> {
    prefixed(run, "learner/stats")
}

/// `warl/<run>/alive/<role>/<id>`: liveliness token of one process.
pub fn alive(run: &str, role: &str, id: &str) -> Result<String, ProtoError> {
    validate_id("role", role)?;
    validate_id("id", id)?;
    prefixed(run, &format!("alive/{role}/{id}"))
}

/// `warl/<run>/alive/**`: every liveliness token of the run.
pub fn alive_all(run: &str) -> Result<String, ProtoError> {
    prefixed(run, "alive/**")
}

/// Splits a liveliness key `warl/<run>/alive/<role>/<id>` into `(role, id)`.
///
/// Returns `None` for keys of another run or shape, so a stray token cannot
/// be mistaken for a live actor.
pub fn parse_alive<'a>(run: &str, key: &'a str) -> Option<(&'a str, &'a str)> {
    let rest = key.strip_prefix(ROOT)?.strip_prefix('/')?;
    let rest = rest.strip_prefix(run)?.strip_prefix("/alive/")?;
    let (role, id) = rest.split_once('/')?;
    (validate_id("role", role).is_ok() && validate_id("id", id).is_ok()).then_some((role, id))
}

/// Extracts `<actor>` from `warl/<run>/rollouts/<actor>` or `warl/<run>/episodes/<actor>`.
pub fn parse_actor<'a>(run: &str, key: &'a str) -> Option<&'a str> {
    let rest = key.strip_prefix(ROOT)?.strip_prefix('/')?;
    let rest = rest.strip_prefix(run)?.strip_prefix('/')?;
    let actor = rest
        .strip_prefix("rollouts/")
        .or_else(|| rest.strip_prefix("episodes/"))?;
    validate_id("actor", actor).is_ok().then_some(actor)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builds_keys() {
        assert_eq!(policy("r1").unwrap(), "warl/r1/policy");
        assert_eq!(rollouts("r1", "a-0").unwrap(), "warl/r1/rollouts/a-0");
        assert_eq!(rollouts_all("r1").unwrap(), "warl/r1/rollouts/*");
        assert_eq!(episodes("r1", "a_0").unwrap(), "warl/r1/episodes/a_0");
        assert_eq!(episodes_all("r1").unwrap(), "warl/r1/episodes/*");
        assert_eq!(curriculum_state("r").unwrap(), "warl/r/curriculum/state");
        assert_eq!(curriculum_wrench("r").unwrap(), "warl/r/curriculum/wrench");
        assert_eq!(learner_stats("r").unwrap(), "warl/r/learner/stats");
        assert_eq!(alive("r", "actor", "3").unwrap(), "warl/r/alive/actor/3");
        assert_eq!(alive_all("r").unwrap(), "warl/r/alive/**");
    }

    #[test]
    fn rejects_bad_ids_naming_the_field() {
        for bad in ["", "a/b", "*", "a b", "x$", "ü"] {
            match policy(bad) {
                Err(ProtoError::Invalid { field: "run", .. }) => {}
                other => panic!("{bad:?}: {other:?}"),
            }
            match rollouts("r", bad) {
                Err(ProtoError::Invalid { field: "actor", .. }) => {}
                other => panic!("{bad:?}: {other:?}"),
            }
        }
        assert!(matches!(
            alive("r", "actor", "**"),
            Err(ProtoError::Invalid { field: "id", .. })
        ));
    }

    #[test]
    fn parses_keys() {
        assert_eq!(
            parse_alive("r", "warl/r/alive/actor/a1"),
            Some(("actor", "a1"))
        );
        assert_eq!(parse_alive("r", "warl/r2/alive/actor/a1"), None);
        assert_eq!(parse_alive("r", "warl/r/alive/actor/a/b"), None);
        assert_eq!(parse_actor("r", "warl/r/rollouts/a1"), Some("a1"));
        assert_eq!(parse_actor("r", "warl/r/episodes/a1"), Some("a1"));
        assert_eq!(parse_actor("r", "warl/r/policy"), None);
    }
}
