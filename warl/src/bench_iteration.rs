//! `warl bench iteration`: whole training iterations through the real roles (router,
//! curriculum, actors, learner, over Zenoh on loopback, as `warl train` runs them), where
//! their time goes, and how far that is from what the cores can do.
//!
//! The bound is computed in the same process from the piece benchmarks: collect = the
//! iteration's env steps at the 1-thread `bench sim` rate times the cores; learn = epochs x
//! minibatches of the 1-thread `bench ppo` step (the phase's network: three MLPs in
//! Joint+Wrench, two in adaptation) over the cores. Adaptation iterations need a run that
//! is in that phase: `--from RUN_DIR` resumes a copy of one (its checkpoint and
//! curriculum.json, with its optimiser state), e.g. HurdleJump at 4 solver iterations stopped
//! mid-adaptation: `git checkout a35b3a6 -- results/hurdle-jump-go2-s4` (checkpoint 892).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::Args;
use serde_json::{json, Value};

use warl_learner::checkpoint::CheckpointMeta;
use warl_learner::metrics::IterationMetrics;

use crate::roles::TrainArgs;
use crate::train::RunArgs;

#[derive(Args)]
pub struct BenchIterationArgs {
    /// Task name or TOML (as `warl train --task`).
    #[arg(long, default_value = "hurdle-jump")]
    task: String,
    #[arg(long, default_value = "go2")]
    robot: String,
    /// Envs per actor.
    #[arg(long, default_value_t = 128)]
    envs: usize,
    #[arg(long, default_value_t = 2)]
    actors: usize,
    /// Iterations measured (after the warm-up ones).
    #[arg(long, default_value_t = 30)]
    iterations: u64,
    /// Iterations run first and not counted (start-up, first allocations).
    #[arg(long, default_value_t = 3)]
    warmup: u64,
    /// Resume a copy of this run directory (its latest checkpoint and curriculum.json)
    /// instead of starting afresh: to measure the phase it is in.
    #[arg(long)]
    from: Option<PathBuf>,
    /// Training config TOML (default: the embedded configs/train/default.toml).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Seconds of `bench sim` for the bound.
    #[arg(long, default_value_t = 3.0)]
    sim_seconds: f64,
    /// Print one JSON line.
    #[arg(long)]
    json: bool,
}

pub async fn run(a: BenchIterationArgs) -> Result<()> {
    if a.iterations == 0 {
        bail!("--iterations: must be at least 1");
    }
    if a.envs == 0 || a.actors == 0 {
        bail!("--envs and --actors: must be at least 1");
    }
    if !(a.sim_seconds > 0.0 && a.sim_seconds <= 600.0) {
        bail!("--sim-seconds: must be in (0, 600]");
    }
    let tmp = tempfile::tempdir().context("temporary run directory")?;
    let runs_dir = tmp.path().join("runs");
    let run = "bench".to_string();
    let start = match &a.from {
        Some(from) => copy_run(from, &runs_dir.join(&run))?,
        None => 0,
    };
    let train = TrainArgs {
        run: RunArgs {
            run: run.clone(),
            runs_dir,
            task: a.task.clone(),
            robot: a.robot.clone(),
            config: a.config.clone(),
            mode: None,
            seed: None,
            iterations: Some(start + a.warmup + a.iterations),
            envs: Some(a.envs),
            solver_iterations: None,
        },
        actors: Some(a.actors),
        resume: a.from.as_ref().map(|_| run.clone()),
        fine_tune: false,
        no_progress: true,
    };
    let (plan, _) = crate::roles::train_run(train).await?;
    let metrics = crate::report::read_metrics(&plan.run_dir)?;
    let measured: Vec<&IterationMetrics> = metrics
        .iter()
        .filter(|m| m.iteration >= start + a.warmup)
        .collect();
    if measured.is_empty() {
        bail!("no iteration was measured (the learner stopped early: see the log above)");
    }

    // The piece benchmarks, on a quiet machine now that the roles have stopped.
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let sim = tokio::task::block_in_place(|| {
        warl_sim::bench::bench_sim(plan.env.clone(), a.envs, 1, a.sim_seconds)
    })
    .context("bench sim")?;
    let steps = plan.train.run.steps_per_iteration * a.envs * a.actors;
    let ppo_cfg = &plan.train.ppo;
    let minibatch = steps / ppo_cfg.num_mini_batches;
    let mut ppo_ms = BTreeMap::new();
    let mut phases = serde_json::Map::new();
    let mut by_phase: BTreeMap<&str, Vec<&IterationMetrics>> = BTreeMap::new();
    for m in &measured {
        by_phase.entry(m.phase.as_str()).or_default().push(m);
    }
    for (phase, ms) in by_phase {
        // Joint+Wrench trains three MLPs; adaptation (pi_w frozen, not evaluated) and the
        // baseline two.
        let wrench_dim = if ms[0].wrench_active { 7 } else { 0 };
        let step_ms = match ppo_ms.get(&wrench_dim) {
            Some(ms) => *ms,
            None => {
                let r = tokio::task::block_in_place(|| {
                    warl_learner::bench_ppo_step_with(&warl_learner::BenchConfig {
                        batch: minibatch.max(2),
                        threads: 1,
                        obs_dim: plan.dims.obs_dim,
                        num_joints: plan.dims.num_joints,
                        wrench_dim,
                        hidden: plan.train.policy.actor_hidden.clone(),
                        repeats: 5,
                        compare_autograd: false,
                    })
                })
                .context("bench ppo")?;
                ppo_ms.insert(wrench_dim, r.ppo_step_ms);
                r.ppo_step_ms
            }
        };
        let collect_bound = steps as f64 / (sim.policy_steps_per_s * cores as f64);
        let learn_bound = (ppo_cfg.num_learning_epochs * ppo_cfg.num_mini_batches) as f64 * step_ms
            / 1e3
            / cores as f64;
        let collect = median(ms.iter().map(|m| m.collect_time_s));
        let learn = median(ms.iter().map(|m| m.learn_time_s));
        let timing: Vec<Value> = ms
            .iter()
            .filter_map(|m| m.timing.as_ref())
            .map(|t| serde_json::to_value(t).unwrap_or(Value::Null))
            .collect();
        let t = medians(&timing);
        let total = collect + learn;
        let bound = collect_bound + learn_bound;
        phases.insert(
            phase.to_string(),
            json!({
                "iterations": ms.len(),
                "collect_s": collect,
                "learn_s": learn,
                "total_s": total,
                "iteration_s": t.get("iteration_s"),
                "collect": {
                    "publish_s": t.get("publish_s"),
                    "first_batch_s": t.get("first_batch_s"),
                    "wait_slowest_actor_s": t.get("slowest_actor_s"),
                    "decode_s": t.get("decode_s"),
                    "actor": {
                        // Spans the learner's update of the previous version: on-policy
                        // PPO collects only once the new weights exist.
                        "wait_policy_s": t.get("actor.policy_wait_s"),
                        "policy_load_s": t.get("actor.policy_load_s"),
                        "wait_curriculum_s": t.get("actor.curriculum_wait_s"),
                        "collect_s": t.get("actor.collect_s"),
                        "env_step_s": t.get("actor.env_step_s"),
                        "physics_s": t.get("actor.physics_s"),
                        "obs_reward_s": t.get("actor.task_s"),
                        "policy_forward_s": t.get("actor.policy_forward_s"),
                        "encode_publish_s": t.get("actor.publish_prev_s"),
                    },
                },
                "learn": {
                    "threads": t.get("learn_threads"),
                    "storage_s": t.get("storage_s"),
                    "gae_s": t.get("update.gae_s"),
                    "gather_s": t.get("update.gather_s"),
                    "forward_backward_s": t.get("update.gradients_s"),
                    "optimizer_s": t.get("update.optimizer_s"),
                    "normalizer_s": t.get("normalizer_s"),
                },
                "bound": {
                    "collect_s": collect_bound,
                    "learn_s": learn_bound,
                    "total_s": bound,
                    "ppo_step_1thread_ms": step_ms,
                },
                "ratio": {
                    "collect": collect / collect_bound,
                    "learn": learn / learn_bound,
                    "total": total / bound,
                },
            }),
        );
    }
    let out = json!({
        "task": a.task,
        "robot": a.robot,
        "envs": a.envs,
        "actors": a.actors,
        "env_steps_per_iteration": steps,
        "minibatch": minibatch,
        "cores": cores,
        "from": a.from,
        "start_iteration": start,
        "warmup": a.warmup,
        "sim_policy_steps_per_s_1thread": sim.policy_steps_per_s,
        "phases": phases,
    });
    if a.json {
        println!("{}", serde_json::to_string(&out)?);
    } else {
        println!("{}", serde_json::to_string_pretty(&out)?);
    }
    Ok(())
}

/// Copies the latest checkpoint and curriculum state of `from` into `to`; the iteration
/// the copy resumes at.
fn copy_run(from: &Path, to: &Path) -> Result<u64> {
    let ck = to.join("checkpoints");
    std::fs::create_dir_all(&ck).with_context(|| format!("creating {}", ck.display()))?;
    let latest = from.join("checkpoints/latest.json");
    let bytes =
        std::fs::read(&latest).with_context(|| format!("--from: reading {}", latest.display()))?;
    let meta: CheckpointMeta = serde_json::from_slice(&bytes)
        .with_context(|| format!("--from: {} is not a checkpoint record", latest.display()))?;
    for name in [&meta.weights_file, &meta.optimizer_file] {
        if name.contains('/') || name.contains("..") {
            bail!(
                "--from: {} names `{name}`, not a file beside it",
                latest.display()
            );
        }
        let src = from.join("checkpoints").join(name);
        std::fs::copy(&src, ck.join(name))
            .with_context(|| format!("--from: copying {}", src.display()))?;
    }
    std::fs::write(ck.join("latest.json"), &bytes)?;
    let cur = warl_curriculum::service::state_path(from);
    if cur.exists() {
        std::fs::copy(&cur, warl_curriculum::service::state_path(to))
            .with_context(|| format!("--from: copying {}", cur.display()))?;
    }
    Ok(meta.iteration)
}

fn median(xs: impl Iterator<Item = f64>) -> f64 {
    let mut v: Vec<f64> = xs.filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Median of every numeric leaf over `values`, keyed by its dotted path.
fn medians(values: &[Value]) -> BTreeMap<String, f64> {
    fn leaves(prefix: &str, v: &Value, out: &mut BTreeMap<String, Vec<f64>>) {
        match v {
            Value::Object(m) => {
                for (k, x) in m {
                    let key = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    leaves(&key, x, out);
                }
            }
            Value::Number(n) => {
                if let Some(x) = n.as_f64() {
                    out.entry(prefix.to_string()).or_default().push(x);
                }
            }
            _ => {}
        }
    }
    let mut all = BTreeMap::new();
    for v in values {
        leaves("", v, &mut all);
    }
    all.into_iter()
        .map(|(k, xs)| (k, median(xs.into_iter())))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn medians_of_nested_numbers() {
        let v = [
            json!({"a": 1.0, "b": {"c": 10}}),
            json!({"a": 3.0, "b": {"c": 30}}),
            json!({"a": 2.0, "b": {"c": 20}, "d": "text"}),
        ];
        let m = medians(&v);
        assert_eq!(m["a"], 2.0);
        assert_eq!(m["b.c"], 20.0);
        assert!(!m.contains_key("d"));
        assert_eq!(median([4.0, 1.0, 3.0, 2.0].into_iter()), 2.5);
        assert!(median(std::iter::empty()).is_nan());
    }

    #[test]
    fn from_refuses_what_is_not_a_run() {
        let tmp = tempfile::tempdir().unwrap();
        let e = copy_run(tmp.path(), &tmp.path().join("to")).unwrap_err();
        assert!(format!("{e:#}").contains("--from"), "{e:#}");
    }
}
