//! Which rapier solver setting a run was trained with, so that evaluating, distilling or
//! resuming it uses the same physics (a policy can depend on the solver: the HurdleJump run,
//! trained at 2 iterations, fails at 4; see results/sim2sim/README.md).
//!
//! `run.json` records `sim.solver_iterations` from this change on. A run.json without the
//! record predates it: every such run was trained at [`LEGACY_SOLVER_ITERATIONS`] (the
//! default in configs/sim.toml until then; no KLEIYN run, whose file sets 4, existed).

use std::path::Path;

use anyhow::{Context, Result};
use tracing::info;
use warl_sim::EnvConfig;

/// configs/sim.toml's `solver_iterations` before it became 4.
pub const LEGACY_SOLVER_ITERATIONS: usize = 2;

/// The solver iterations `run_dir/run.json` records: `None` without a run.json, the legacy
/// value for a run.json written before the record existed.
pub fn recorded_solver_iterations(run_dir: &Path) -> Result<Option<usize>> {
    let p = run_dir.join("run.json");
    if !p.is_file() {
        return Ok(None);
    }
    let v: serde_json::Value = serde_json::from_slice(
        &std::fs::read(&p).with_context(|| format!("reading {}", p.display()))?,
    )
    .with_context(|| format!("{} is not JSON", p.display()))?;
    match v.get("sim").and_then(|s| s.get("solver_iterations")) {
        None => Ok(Some(LEGACY_SOLVER_ITERATIONS)),
        Some(n) => n
            .as_u64()
            .filter(|n| (1..=64).contains(n))
            .map(|n| Some(n as usize))
            .with_context(|| {
                format!(
                    "{}: `sim.solver_iterations` must be an integer in 1..=64, got {n}",
                    p.display()
                )
            }),
    }
}

/// Sets `cfg`'s solver iterations: `flag` if given, else `recorded` (what the policy was
/// trained or distilled with: [`recorded_solver_iterations`],
/// [`crate::load::trained_solver_iterations`]), else the config's own (configs/sim.toml or the
/// robot file).
pub fn apply(cfg: &mut EnvConfig, flag: Option<usize>, recorded: Option<usize>) -> Result<()> {
    if let Some(n) = flag.or(recorded) {
        if n != cfg.sim.solver_iterations {
            info!(
                solver_iterations = n,
                default = cfg.sim.solver_iterations,
                source = if flag.is_some() {
                    "flag"
                } else {
                    "what the policy was trained with"
                },
                "rapier solver iterations"
            );
        }
        cfg.sim.solver_iterations = n;
        cfg.sim
            .validate()
            .context("--solver-iterations: must be in 1..=64")?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run_json(body: &str) -> tempfile::TempDir {
        let d = tempfile::tempdir().unwrap();
        std::fs::write(d.path().join("run.json"), body).unwrap();
        d
    }

    #[test]
    fn the_run_records_its_solver_and_older_runs_read_as_legacy() {
        let none = tempfile::tempdir().unwrap();
        assert_eq!(recorded_solver_iterations(none.path()).unwrap(), None);
        let old = run_json(r#"{"robot": "go2", "task": "hurdle-jump"}"#);
        assert_eq!(
            recorded_solver_iterations(old.path()).unwrap(),
            Some(LEGACY_SOLVER_ITERATIONS)
        );
        let new = run_json(r#"{"sim": {"solver_iterations": 4}}"#);
        assert_eq!(recorded_solver_iterations(new.path()).unwrap(), Some(4));
        for bad in [
            r#"{"sim": {"solver_iterations": 0}}"#,
            r#"{"sim": {"solver_iterations": "4"}}"#,
        ] {
            let e = recorded_solver_iterations(run_json(bad).path()).unwrap_err();
            assert!(format!("{e:#}").contains("sim.solver_iterations"), "{e:#}");
        }
    }

    #[test]
    fn a_flag_wins_over_the_record_and_the_record_over_the_default() {
        let old = run_json("{}");
        let mut cfg = EnvConfig::load("go2", "reach").unwrap();
        let default = cfg.sim.solver_iterations;
        apply(&mut cfg, None, None).unwrap();
        assert_eq!(cfg.sim.solver_iterations, default);
        let recorded = recorded_solver_iterations(old.path()).unwrap();
        apply(&mut cfg, None, recorded).unwrap();
        assert_eq!(cfg.sim.solver_iterations, LEGACY_SOLVER_ITERATIONS);
        apply(&mut cfg, Some(8), recorded).unwrap();
        assert_eq!(cfg.sim.solver_iterations, 8);
        assert!(apply(&mut cfg, Some(0), None).is_err());
    }
}
