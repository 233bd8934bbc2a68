//! `warl plot` (PNG learning curves from metrics.jsonl) and `warl watch` (live telemetry).

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result};
use clap::Args;
use warl_learner::metrics::IterationMetrics;

use crate::plot::{grid, Series};
use crate::train::BusArgs;

#[derive(Args)]
pub struct PlotArgs {
    /// Run directory (holding metrics.jsonl), or a run name under --runs-dir.
    #[arg(required_unless_present_any = ["trace", "compare"])]
    pub run: Option<PathBuf>,
    #[arg(long, default_value = "runs")]
    pub runs_dir: PathBuf,
    /// Output directory (default: the run directory); with --trace, the PNG file (default:
    /// the trace's path with `.png`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Draw a `warl eval --trace` file instead: the applied wrench and the joint targets
    /// over the episode (the paper's Fig. 4).
    #[arg(long, conflicts_with = "run")]
    pub trace: Option<PathBuf>,
    /// Draw these runs side by side instead (the paper's Fig. 5 [a-f]-1): per run, success
    /// rate and mean episode return over iterations with alpha, whose steps are the decays.
    /// Writes --out (default `compare.png`).
    #[arg(long, num_args = 1.., conflicts_with_all = ["run", "trace"])]
    pub compare: Vec<PathBuf>,
    /// Print the run's curriculum phases as a Markdown table (the table each results/ README
    /// keeps) instead of drawing; nothing is written.
    #[arg(long, conflicts_with_all = ["trace", "compare", "out"])]
    pub phases: bool,
}

pub fn read_metrics(dir: &std::path::Path) -> Result<Vec<IterationMetrics>> {
    let (p, text) = warl_learner::metrics::read_text(dir)
        .with_context(|| format!("reading {}", dir.join("metrics.jsonl").display()))?;
    let mut out = Vec::new();
    for (i, line) in text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
    {
        match serde_json::from_str::<IterationMetrics>(line) {
            Ok(mut m) => {
                m.normalize_legacy();
                out.push(m)
            }
            // A line cut short by a kill (the learner ends it on restart): skipped, said.
            Err(e) if e.is_eof() => {
                tracing::warn!(line = i + 1, path = %p.display(), "skipped a torn metrics line")
            }
            Err(e) => {
                return Err(e)
                    .with_context(|| format!("{}:{}: bad metrics line", p.display(), i + 1))
            }
        }
    }
    Ok(out)
}

/// Mean of `v` over a trailing window of `w` points (the first points over what there is).
fn trailing_mean(v: &[f64], w: usize) -> Vec<f64> {
    let mut out = Vec::with_capacity(v.len());
    let mut sum = 0.0;
    for i in 0..v.len() {
        sum += v[i];
        if i >= w {
            sum -= v[i - w];
        }
        out.push(sum / (i + 1).min(w) as f64);
    }
    out
}

/// `warl plot --compare DIR...`: one panel per run.
fn plot_compare(dirs: &[PathBuf], out: Option<&Path>) -> Result<()> {
    let mut charts = Vec::new();
    for dir in dirs {
        let m = read_metrics(dir)?;
        anyhow::ensure!(!m.is_empty(), "{}: no iterations recorded", dir.display());
        // Iterations in which no episode ended have no return: left out of the mean.
        let (it, ret): (Vec<f64>, Vec<f64>) = m
            .iter()
            .filter_map(|x| Some((x.iteration as f64, x.mean_episode_return? as f64)))
            .unzip();
        let ret = trailing_mean(&ret, 20);
        let top = ret.iter().fold(0.0f64, |a, b| a.max(b.abs())).max(1e-9);
        let pts = |v: &[f64]| it.iter().copied().zip(v.iter().copied()).collect();
        let decays = m.windows(2).filter(|w| w[1].alpha < w[0].alpha).count();
        let last = m.last().map_or(1.0, |x| x.alpha);
        let name = dir
            .file_name()
            .map_or_else(|| dir.display().to_string(), |n| n.to_string_lossy().into());
        charts.push((
            format!("{name}: {decays} decays, alpha {last:.3}"),
            "iteration",
            "",
            vec![
                Series {
                    label: "success rate (20-it mean)".into(),
                    points: smoothed_success(&m, 20),
                },
                Series {
                    label: format!("episode return / {top:.2}"),
                    points: pts(&ret.iter().map(|r| r / top).collect::<Vec<_>>()),
                },
                Series {
                    label: "alpha".into(),
                    points: m
                        .iter()
                        .map(|x| (x.iteration as f64, x.alpha as f64))
                        .collect(),
                },
            ],
            true,
            false,
        ));
    }
    let path = out.map_or_else(|| PathBuf::from("compare.png"), Path::to_path_buf);
    if let Some(d) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(d)?;
    }
    grid(&path, charts.len().min(3), &charts)?;
    println!("{}", serde_json::json!({"compare": path, "runs": dirs}));
    Ok(())
}

pub fn plot(a: PlotArgs) -> Result<()> {
    if let Some(trace) = &a.trace {
        return plot_trace(trace, a.out.as_deref());
    }
    if !a.compare.is_empty() {
        return plot_compare(&a.compare, a.out.as_deref());
    }
    let run = a.run.clone().context("RUN: a run directory or name")?;
    let dir = if warl_learner::metrics::has_record(&run) {
        run.clone()
    } else {
        a.runs_dir.join(&run)
    };
    let m = read_metrics(&dir)?;
    anyhow::ensure!(
        !m.is_empty(),
        "{}: no iterations recorded yet",
        dir.display()
    );
    if a.phases {
        print!("{}", phase_table(&summarize(&m, SMOOTH)));
        return Ok(());
    }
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
                    // An iteration in which no episode ended (an actor's burn-in) has no rate.
                    Series {
                        label: "success rate".into(),
                        points: m
                            .iter()
                            .filter_map(|x| Some((x.iteration as f64, x.success_rate? as f64)))
                            .collect(),
                    },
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
    let saved_png = plot_saved_wrench(&dir, &out)?;
    let summary_json = out.join("summary.json");
    let summary = summarize(&m, SMOOTH);
    std::fs::write(&summary_json, serde_json::to_vec_pretty(&summary)?)
        .with_context(|| format!("writing {}", summary_json.display()))?;
    println!(
        "{}",
        serde_json::json!({"learning": learning, "reward_terms": terms_png, "success_alpha": fig6, "saved_wrench": saved_png, "summary": summary_json, "iterations": m.len()})
    );
    Ok(())
}

/// `saved_wrench.png`: the last W_saved of the run (its curriculum.json), force and torque
/// norms over the episode, beside success_alpha.png. None when the run has none.
fn plot_saved_wrench(dir: &Path, out: &Path) -> Result<Option<PathBuf>> {
    let path = warl_curriculum::service::state_path(dir);
    if !path.exists() {
        return Ok(None);
    }
    let cur = warl_curriculum::SwitchingCurriculum::load(&path)
        .with_context(|| format!("reading {}", path.display()))?;
    let w = cur.saved_wrench();
    if w.steps.is_empty() {
        return Ok(None);
    }
    let norm = |v: &[f32]| v.iter().map(|x| (*x as f64).powi(2)).sum::<f64>().sqrt();
    let series = |label: &str, f: &dyn Fn(&[f32; 6]) -> f64| Series {
        label: label.into(),
        points: w
            .steps
            .iter()
            .enumerate()
            .map(|(t, s)| (t as f64, f(s)))
            .collect(),
    };
    let png = out.join("saved_wrench.png");
    grid(
        &png,
        1,
        &[(
            format!(
                "W_saved (version {}, alpha {:.4}, {})",
                w.version,
                cur.alpha(),
                cur.phase().as_str()
            ),
            "policy step",
            "",
            vec![
                series("|force| (N)", &|s| norm(&s[..3])),
                series("|torque| (N m) x 10", &|s| 10.0 * norm(&s[3..])),
            ],
            true,
            false,
        )],
    )?;
    Ok(Some(png))
}

/// `warl plot --trace`: Fig. 4 of the paper from a `warl eval --trace` file: the applied
/// wrench (force, torque; body frame) and the joint targets over the episode, with the base
/// height and the flight phases.
fn plot_trace(trace: &Path, out: Option<&Path>) -> Result<()> {
    let text = std::fs::read_to_string(trace)
        .with_context(|| format!("--trace: reading {}", trace.display()))?;
    let steps: Vec<crate::eval::TraceStep> = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str(l)
                .with_context(|| format!("--trace: {} line {}", trace.display(), i + 1))
        })
        .collect::<Result<_>>()?;
    anyhow::ensure!(
        !steps.is_empty(),
        "--trace: {} holds no steps",
        trace.display()
    );
    let png = out
        .map(Path::to_path_buf)
        .unwrap_or_else(|| trace.with_extension("png"));
    let series = |label: String, f: &dyn Fn(&crate::eval::TraceStep) -> f64| Series {
        label,
        points: steps.iter().map(|s| (s.time_s as f64, f(s))).collect(),
    };
    let axes = ["x", "y", "z"];
    let force: Vec<Series> = (0..3)
        .map(|k| series(format!("f{}", axes[k]), &|s| s.force_n[k] as f64))
        .collect();
    let torque: Vec<Series> = (0..3)
        .map(|k| series(format!("t{}", axes[k]), &|s| s.torque_nm[k] as f64))
        .collect();
    let nj = steps[0].joint_targets.len();
    let joints: Vec<Series> = (0..nj)
        .map(|j| {
            series(format!("q{j}"), &|s| {
                s.joint_targets.get(j).copied().unwrap_or(f32::NAN) as f64
            })
        })
        .collect();
    let height = vec![
        series("base height (m)".into(), &|s| s.base_height_m as f64),
        series("in flight (1)".into(), &|s| {
            f64::from(s.feet_in_contact == 0)
        }),
    ];
    grid(
        &png,
        2,
        &[
            (
                format!("Applied force, body frame ({})", steps[0].wrench_source),
                "time (s)",
                "N",
                force,
                true,
                false,
            ),
            (
                "Applied torque, body frame".into(),
                "time (s)",
                "N m",
                torque,
                true,
                false,
            ),
            (
                "Joint targets q_ref".into(),
                "time (s)",
                "rad",
                joints,
                false,
                false,
            ),
            (
                "Base height and flight".into(),
                "time (s)",
                "",
                height,
                true,
                false,
            ),
        ],
    )?;
    println!(
        "{}",
        serde_json::json!({"trace": trace, "png": png, "steps": steps.len()})
    );
    Ok(())
}

/// `summary.json`: a run in a page, so that a results folder can be read without parsing
/// thousands of metrics lines: totals, where the time went, and one row per curriculum
/// phase (a phase and its alpha; Algorithm 1's schedule, Fig. 6 as a table).
#[derive(Debug, serde::Serialize)]
pub struct RunSummary {
    pub iterations: u64,
    pub last_iteration: u64,
    pub env_steps: u64,
    pub episodes: u64,
    /// Training wall time (cumulative across resumes, as the learner records it).
    pub wall_time_s: f64,
    /// Summed per-iteration rollout collection and learner update times; the rest of the
    /// wall time is start-up, checkpoints and waiting.
    pub collect_time_s: f64,
    pub learn_time_s: f64,
    pub final_phase: String,
    pub final_alpha: f32,
    /// Episode-weighted training success rate over the last `window` iterations.
    pub final_success_rate: Option<f64>,
    pub final_success_window: usize,
    pub phases: Vec<PhaseSummary>,
}

#[derive(Debug, serde::Serialize)]
pub struct PhaseSummary {
    pub phase: String,
    pub alpha: f32,
    pub cycle: u32,
    pub first_iteration: u64,
    pub last_iteration: u64,
    pub iterations: u64,
    pub episodes: u64,
    /// Episode-weighted training success rate over the phase (None: no episode ended).
    pub success_rate: Option<f64>,
    /// zeta at the phase's last iteration.
    pub zeta_end: f32,
    /// The adaptation phase's replay scale at its first and last iteration (the ramp).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub replay_scale_start: Option<f32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub replay_scale_end: Option<f32>,
    /// pi_w's share of the replay (`replay_feedback`) at the phase's last iteration.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub replay_feedback_end: Option<f32>,
    pub collect_time_s: f64,
    pub learn_time_s: f64,
}

/// Lines of iterations that a resumed run did again (after a crash past the last checkpoint)
/// are superseded by the later ones.
fn latest_lines(m: &[IterationMetrics]) -> Vec<&IterationMetrics> {
    let mut out: Vec<&IterationMetrics> = Vec::with_capacity(m.len());
    for x in m {
        while out.last().is_some_and(|l| l.iteration >= x.iteration) {
            out.pop();
        }
        out.push(x);
    }
    out
}

pub fn summarize(m: &[IterationMetrics], window: usize) -> RunSummary {
    let m = latest_lines(m);
    let mut phases: Vec<PhaseSummary> = Vec::new();
    let mut succ = Vec::new();
    for x in &m {
        let same = phases
            .last()
            .is_some_and(|p| p.phase == x.phase && p.alpha == x.alpha && p.cycle == x.cycle);
        if !same {
            if let Some(p) = phases.last_mut() {
                p.success_rate = weighted(&succ);
            }
            succ.clear();
            phases.push(PhaseSummary {
                phase: x.phase.clone(),
                alpha: x.alpha,
                cycle: x.cycle,
                first_iteration: x.iteration,
                last_iteration: x.iteration,
                iterations: 0,
                episodes: 0,
                success_rate: None,
                zeta_end: x.zeta,
                replay_scale_start: x.replay_scale,
                replay_scale_end: x.replay_scale,
                replay_feedback_end: x.replay_feedback,
                collect_time_s: 0.0,
                learn_time_s: 0.0,
            });
        }
        let p = phases.last_mut().expect("pushed above");
        p.last_iteration = x.iteration;
        p.iterations += 1;
        p.episodes += x.episodes;
        p.zeta_end = x.zeta;
        p.replay_scale_end = x.replay_scale;
        p.replay_feedback_end = x.replay_feedback;
        p.collect_time_s += x.collect_time_s;
        p.learn_time_s += x.learn_time_s;
        succ.push((x.successes(), x.episodes));
    }
    if let Some(p) = phases.last_mut() {
        p.success_rate = weighted(&succ);
    }
    let tail: Vec<(f64, u64)> = m[m.len().saturating_sub(window)..]
        .iter()
        .map(|x| (x.successes(), x.episodes))
        .collect();
    let last = m.last();
    RunSummary {
        iterations: m.len() as u64,
        last_iteration: last.map_or(0, |x| x.iteration),
        env_steps: m.iter().map(|x| x.env_steps).sum(),
        episodes: m.iter().map(|x| x.episodes).sum(),
        wall_time_s: last.map_or(0.0, |x| x.wall_time_s),
        collect_time_s: m.iter().map(|x| x.collect_time_s).sum(),
        learn_time_s: m.iter().map(|x| x.learn_time_s).sum(),
        final_phase: last.map_or_else(String::new, |x| x.phase.clone()),
        final_alpha: last.map_or(0.0, |x| x.alpha),
        final_success_rate: weighted(&tail),
        final_success_window: window,
        phases,
    }
}

/// `warl plot --phases`: one Markdown row per curriculum phase, Algorithm 1's schedule as the
/// run went: its iterations, alpha, training success over the phase, zeta at its end (the
/// switch's input) and, for an adaptation, the replay scale it ended at. The last row is the
/// phase the run is in, unless the curriculum is done.
pub fn phase_table(s: &RunSummary) -> String {
    let pct = |r: Option<f64>| r.map_or_else(|| "-".to_string(), |r| format!("{r:.3}"));
    let mut t = String::from(
        "| iterations | phase | alpha | length | training success | zeta at the end | replay scale at the end |\n|---|---|---|---|---|---|---|\n",
    );
    let n = s.phases.len();
    for (k, p) in s.phases.iter().enumerate() {
        let current = k + 1 == n && p.phase != "done";
        let phase = match p.phase.as_str() {
            "joint_wrench" => "Joint+Wrench",
            "adaptation" => "adaptation",
            other => other,
        };
        t += &format!(
            "| {}-{} | {phase}{} | {:?} | {} | {} | {:.3} | {} |\n",
            p.first_iteration,
            p.last_iteration,
            if current { " (in progress)" } else { "" },
            p.alpha,
            p.iterations,
            pct(p.success_rate),
            p.zeta_end,
            p.replay_scale_end
                .map_or_else(|| "-".to_string(), |r| format!("{r:.3}")),
        );
    }
    t
}

/// Success rate over (successes, episodes) pairs: their sums' ratio (None: no episode).
fn weighted(v: &[(f64, u64)]) -> Option<f64> {
    let eps: u64 = v.iter().map(|(_, e)| e).sum();
    (eps > 0).then(|| v.iter().map(|(s, _)| s).sum::<f64>() / eps as f64)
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
    let mut wrench = warl_bus::subscribe_with_latest(
        &s,
        warl_proto::keys::curriculum_wrench_json(&a.run)?,
        16,
        Duration::from_secs(2),
    )
    .await?;
    let (mut n, mut wrench_version, mut rejected) = (0u64, None, 0u64);
    loop {
        tokio::select! {
            x = wrench.recv() => {
                let Some(x) = x else { break };
                match warl_proto::SavedWrenchJson::from_json(x.payload().to_bytes()) {
                    // W_saved is republished every iteration: shown when it changes.
                    Ok(w) if wrench_version == Some(w.version) => continue,
                    Ok(w) => {
                        wrench_version = Some(w.version);
                        println!("{}", wrench_line(&w));
                    }
                    Err(e) => {
                        rejected += 1;
                        tracing::warn!(error = %e, rejected, "rejected curriculum/wrench/json message");
                        continue;
                    }
                }
            }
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

/// `warl watch`'s line for a new W_saved: its version, length and peaks, not every step.
fn wrench_line(w: &warl_proto::SavedWrenchJson) -> String {
    let (force, torque) = w.peaks();
    serde_json::json!({
        "topic": "curriculum/wrench",
        "data": {
            "run": w.run, "version": w.version, "len": w.steps.len(),
            "peak_force_n": force, "peak_torque_nm": torque,
            "alpha": w.alpha, "replay_scale": w.replay_scale,
        }
    })
    .to_string()
}

/// Success rate over the last `window` iterations, weighted by their episode counts (an
/// iteration with no finished episode adds nothing).
fn smoothed_success(m: &[IterationMetrics], window: usize) -> Vec<(f64, f64)> {
    let mut out = Vec::with_capacity(m.len());
    let (mut succ, mut eps) = (0.0f64, 0.0f64);
    for (i, x) in m.iter().enumerate() {
        succ += x.successes();
        eps += x.episodes as f64;
        if i >= window {
            let old = &m[i - window];
            succ -= old.successes();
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
            success_rate: (episodes > 0).then_some(success_rate),
            ..Default::default()
        }
    }

    #[test]
    fn no_episodes_reads_as_no_success_rate_in_old_and_new_records() {
        let dir = tempfile::tempdir().unwrap();
        let mut new = serde_json::to_value(it(1, 0, 0.0)).unwrap();
        assert!(new["success_rate"].is_null() && new["mean_episode_return"].is_null());
        let mut old = new.clone();
        old["success_rate"] = 0.0.into();
        old["mean_episode_return"] = 0.0.into();
        new["iteration"] = 2.into();
        let mut with = serde_json::to_value(it(3, 5, 0.0)).unwrap();
        with["mean_episode_return"] = (-2.0).into();
        std::fs::write(
            dir.path().join("metrics.jsonl"),
            format!("{old}\n{new}\n{with}\n"),
        )
        .unwrap();
        let m = read_metrics(dir.path()).unwrap();
        let got: Vec<_> = m
            .iter()
            .map(|x| (x.iteration, x.success_rate, x.mean_episode_return))
            .collect();
        assert_eq!(
            got,
            [(1, None, None), (2, None, None), (3, Some(0.0), Some(-2.0))]
        );
    }

    #[test]
    fn a_torn_metrics_line_is_skipped_a_bad_one_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let line = |i| serde_json::to_string(&it(i, 3, 0.5)).unwrap();
        let torn = &line(1)[..40];
        // What a kill mid-line and the learner's restart (which ends the line) leave.
        std::fs::write(
            dir.path().join("metrics.jsonl"),
            format!("{}\n{torn}\n{}\n", line(0), line(1)),
        )
        .unwrap();
        let m = read_metrics(dir.path()).unwrap();
        assert_eq!(m.iter().map(|x| x.iteration).collect::<Vec<_>>(), [0, 1]);
        std::fs::write(
            dir.path().join("metrics.jsonl"),
            format!("{}\n{{\"iteration\": \"x\"}}\n", line(0)),
        )
        .unwrap();
        let e = format!("{:#}", read_metrics(dir.path()).unwrap_err());
        assert!(e.contains("metrics.jsonl:2"), "{e}");
    }

    #[test]
    fn summary_has_one_row_per_phase_and_alpha_and_drops_redone_iterations() {
        let mut m = Vec::new();
        let mut push = |i: u64, phase: &str, alpha: f32, eps: u64, rate: f32| {
            let mut x = it(i, eps, rate);
            x.phase = phase.into();
            x.alpha = alpha;
            x.env_steps = 100;
            x.collect_time_s = 1.0;
            x.learn_time_s = 2.0;
            x.wall_time_s = i as f64 * 3.5;
            m.push(x);
        };
        push(0, "joint_wrench", 1.0, 10, 0.0);
        push(1, "joint_wrench", 1.0, 30, 1.0);
        push(2, "adaptation", 0.8, 20, 0.5);
        // A crash after iteration 3; the resume redid 3 from the checkpoint at 3.
        push(3, "adaptation", 0.8, 99, 0.0);
        push(3, "adaptation", 0.8, 20, 1.0);
        push(4, "joint_wrench", 0.8, 0, 0.0);
        let s = summarize(&m, 3);
        assert_eq!(s.iterations, 5);
        assert_eq!(s.env_steps, 500);
        assert_eq!(s.episodes, 80);
        assert_eq!(s.wall_time_s, 14.0);
        assert_eq!((s.collect_time_s, s.learn_time_s), (5.0, 10.0));
        let rows: Vec<_> = s
            .phases
            .iter()
            .map(|p| {
                (
                    p.phase.as_str(),
                    p.alpha,
                    p.first_iteration,
                    p.last_iteration,
                )
            })
            .collect();
        assert_eq!(
            rows,
            [
                ("joint_wrench", 1.0, 0, 1),
                ("adaptation", 0.8, 2, 3),
                ("joint_wrench", 0.8, 4, 4)
            ]
        );
        assert_eq!(s.phases[0].success_rate, Some(0.75));
        assert_eq!(s.phases[1].success_rate, Some(0.75));
        assert_eq!(s.phases[1].episodes, 40);
        assert_eq!(s.phases[2].success_rate, None, "no episode ended");
        // Last 3 iterations: 20 at 0.5, 20 at 1.0, 0 episodes.
        assert_eq!(s.final_success_rate, Some(0.75));
        assert_eq!(
            (s.final_phase.as_str(), s.final_alpha),
            ("joint_wrench", 0.8)
        );
    }

    #[test]
    fn phase_table_has_a_row_per_phase_and_marks_the_current_one() {
        let mut m = Vec::new();
        for (i, phase, alpha, zeta, replay) in [
            (0, "joint_wrench", 1.0, 0.5, None),
            (1, "joint_wrench", 1.0, 0.99, None),
            (2, "adaptation", 0.8, 0.3, Some(1.0)),
            (3, "adaptation", 0.8, 0.7, Some(0.8)),
            (4, "joint_wrench", 0.8, 0.2, None),
        ] {
            let mut x = it(i, if i == 4 { 0 } else { 4 }, 0.5);
            x.phase = phase.into();
            x.alpha = alpha;
            x.zeta = zeta;
            x.replay_scale = replay;
            m.push(x);
        }
        let t = phase_table(&summarize(&m, 3));
        let rows: Vec<&str> = t.lines().skip(2).collect();
        assert_eq!(
            rows,
            [
                "| 0-1 | Joint+Wrench | 1.0 | 2 | 0.500 | 0.990 | - |",
                "| 2-3 | adaptation | 0.8 | 2 | 0.500 | 0.700 | 0.800 |",
                "| 4-4 | Joint+Wrench (in progress) | 0.8 | 1 | - | 0.200 | - |",
            ]
        );
        m.last_mut().unwrap().phase = "done".into();
        let t = phase_table(&summarize(&m, 3));
        assert!(
            t.ends_with("| 4-4 | done | 0.8 | 1 | - | 0.200 | - |\n"),
            "{t}"
        );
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
