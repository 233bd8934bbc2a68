//! `warl plot` (PNG learning curves from metrics.jsonl) and `warl watch` (live telemetry).

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result};
use clap::Args;
use warl_learner::service::IterationMetrics;

use crate::plot::{grid, Series};
use crate::train::BusArgs;

#[derive(Args)]
pub struct PlotArgs {
    /// Run directory (holding metrics.jsonl), or a run name under --runs-dir.
    pub run: PathBuf,
    #[arg(long, default_value = "runs")]
    pub runs_dir: PathBuf,
    /// Output directory (default: the run directory).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

pub fn read_metrics(dir: &std::path::Path) -> Result<Vec<IterationMetrics>> {
    let p = dir.join("metrics.jsonl");
    let text = std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
    let mut out = Vec::new();
    for (i, line) in text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
    {
        out.push(
            serde_json::from_str(line)
                .with_context(|| format!("{}:{}: bad metrics line", p.display(), i + 1))?,
        );
    }
    Ok(out)
}

pub fn plot(a: PlotArgs) -> Result<()> {
    let dir = if a.run.join("metrics.jsonl").exists() {
        a.run.clone()
    } else {
        a.runs_dir.join(&a.run)
    };
    let m = read_metrics(&dir)?;
    anyhow::ensure!(
        !m.is_empty(),
        "{}: no iterations recorded yet",
        dir.display()
    );
    let out = a.out.unwrap_or_else(|| dir.clone());
    std::fs::create_dir_all(&out)?;
    let s = |label: &str, f: &dyn Fn(&IterationMetrics) -> f64| Series {
        label: label.to_string(),
        points: m.iter().map(|x| (x.iteration as f64, f(x))).collect(),
    };
    let learning = out.join("learning.png");
    grid(
        &learning,
        2,
        &[
            (
                "Mean reward per step".into(),
                "iteration",
                "reward",
                vec![s("reward", &|x| x.mean_reward as f64)],
                true,
                false,
            ),
            (
                "Success rate and alpha".into(),
                "iteration",
                "",
                vec![
                    s("success rate", &|x| x.success_rate as f64),
                    s("alpha", &|x| x.alpha as f64),
                    s("zeta", &|x| x.zeta as f64),
                ],
                true,
                false,
            ),
            (
                "Throughput".into(),
                "iteration",
                "env steps/s",
                vec![
                    s("collect", &|x| x.collect_steps_per_s),
                    s("learn", &|x| x.learn_steps_per_s),
                ],
                true,
                false,
            ),
            (
                "PPO".into(),
                "iteration",
                "",
                vec![
                    s("kl x 100", &|x| x.kl as f64 * 100.0),
                    s("lr x 1000", &|x| x.learning_rate as f64 * 1000.0),
                    s("entropy / 10", &|x| x.entropy as f64 / 10.0),
                ],
                true,
                false,
            ),
        ],
    )?;
    let names: Vec<String> = m
        .last()
        .map(|x| x.reward_terms.keys().cloned().collect())
        .unwrap_or_default();
    let terms: Vec<Series> = names
        .iter()
        .map(|k| {
            s(k, &|x: &IterationMetrics| {
                x.reward_terms.get(k).copied().unwrap_or(0.0) as f64
            })
        })
        .collect();
    let terms_png = out.join("reward_terms.png");
    grid(
        &terms_png,
        1,
        &[(
            "Reward terms (mean per step)".into(),
            "iteration",
            "reward",
            terms,
            true,
            false,
        )],
    )?;
    // Per-iteration success is ~30 episodes with 128 robots: far too noisy for Fig. 6.
    const SMOOTH: usize = 20;
    let fig6 = out.join("success_alpha.png");
    grid(
        &fig6,
        1,
        &[(
            "Success rate and curriculum weight alpha".into(),
            "iteration",
            "",
            vec![
                Series {
                    label: format!("success rate ({SMOOTH}-iteration mean)"),
                    points: smoothed_success(&m, SMOOTH),
                },
                s("alpha", &|x| x.alpha as f64),
            ],
            true,
            false,
        )],
    )?;
    println!(
        "{}",
        serde_json::json!({"learning": learning, "reward_terms": terms_png, "success_alpha": fig6, "iterations": m.len()})
    );
    Ok(())
}

#[derive(Args)]
pub struct WatchArgs {
    #[arg(long, default_value = "default")]
    pub run: String,
    #[command(flatten)]
    pub bus: BusArgs,
    /// Stop after this many messages (default: forever).
    #[arg(long)]
    pub count: Option<u64>,
}

pub async fn watch(a: WatchArgs) -> Result<()> {
    warl_proto::keys::validate_id("run", &a.run).map_err(|e| anyhow::anyhow!("--run: {e}"))?;
    let s = warl_bus::open(&a.bus.config()?).await?;
    let mut state = warl_bus::subscribe_with_latest(
        &s,
        warl_proto::keys::curriculum_state(&a.run)?,
        16,
        Duration::from_secs(2),
    )
    .await?;
    let stats = s
        .declare_subscriber(warl_proto::keys::learner_stats(&a.run)?)
        .await
        .map_err(|e| anyhow::anyhow!("subscribe: {e}"))?;
    let mut n = 0u64;
    loop {
        tokio::select! {
            x = state.recv() => {
                let Some(x) = x else { break };
                println!("{{\"topic\":\"curriculum/state\",\"data\":{}}}", String::from_utf8_lossy(&x.payload().to_bytes()));
            }
            x = stats.recv_async() => {
                let Ok(x) = x else { break };
                println!("{{\"topic\":\"learner/stats\",\"data\":{}}}", String::from_utf8_lossy(&x.payload().to_bytes()));
            }
        }
        n += 1;
        if a.count.is_some_and(|c| n >= c) {
            break;
        }
    }
    Ok(())
}

/// Success rate over the last `window` iterations, weighted by their episode counts (an
/// iteration with no finished episode adds nothing).
fn smoothed_success(m: &[IterationMetrics], window: usize) -> Vec<(f64, f64)> {
    let mut out = Vec::with_capacity(m.len());
    let (mut succ, mut eps) = (0.0f64, 0.0f64);
    for (i, x) in m.iter().enumerate() {
        succ += x.success_rate as f64 * x.episodes as f64;
        eps += x.episodes as f64;
        if i >= window {
            let old = &m[i - window];
            succ -= old.success_rate as f64 * old.episodes as f64;
            eps -= old.episodes as f64;
        }
        if eps > 0.0 {
            out.push((x.iteration as f64, (succ / eps).clamp(0.0, 1.0)));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn it(iteration: u64, episodes: u64, success_rate: f32) -> IterationMetrics {
        IterationMetrics {
            iteration,
            episodes,
            success_rate,
            ..Default::default()
        }
    }

    #[test]
    fn smoothed_success_weights_iterations_by_their_episodes() {
        // 0 episodes (skipped), then 10 at 1.0, 30 at 0.0, 20 at 0.5; window of 2.
        let m = [
            it(0, 0, 0.0),
            it(1, 10, 1.0),
            it(2, 30, 0.0),
            it(3, 20, 0.5),
        ];
        let s = smoothed_success(&m, 2);
        let want = [(1.0, 1.0), (2.0, 10.0 / 40.0), (3.0, 10.0 / 50.0)];
        assert_eq!(s.len(), want.len(), "{s:?}");
        for ((x, y), (wx, wy)) in s.iter().zip(want) {
            assert_eq!(*x, wx);
            assert!((y - wy).abs() < 1e-9, "{s:?}");
        }
    }
}
