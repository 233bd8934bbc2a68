//! The role subcommands: `train` (all roles in one process), `router`, `learner`,
//! `curriculum`, `actor`.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use tracing::{info, warn};

use crate::train::{open_unless_stopped, shutdown_on_signals, BusArgs, RunArgs};

#[derive(Args)]
pub struct TrainArgs {
    #[command(flatten)]
    pub run: RunArgs,
    /// Actor shards (each simulates --envs robots).
    #[arg(long)]
    pub actors: Option<usize>,
    /// Continue the named run from its latest checkpoint (iteration, lr, alpha...).
    #[arg(long)]
    pub resume: Option<String>,
    /// With --resume: fine-tune a finished run. Its joint policy trains on, joint-only, past
    /// the curriculum's end to --iterations, with Adam started afresh (results/ keeps a run's
    /// weights, not its optimizer state); e.g. under a config's `[randomization]`.
    #[arg(long, requires = "resume")]
    pub fine_tune: bool,
    /// Hide the progress bar (logs only).
    #[arg(long)]
    pub no_progress: bool,
}

#[derive(Args)]
pub struct RouterArgs {
    #[command(flatten)]
    pub bus: BusArgs,
}

#[derive(Args)]
pub struct LearnerArgs {
    #[command(flatten)]
    pub run: RunArgs,
    #[command(flatten)]
    pub bus: BusArgs,
    /// Resume from the run directory's latest checkpoint if there is one.
    #[arg(long)]
    pub resume: bool,
    /// With --resume: fine-tune a finished run (see `warl train --fine-tune`).
    #[arg(long, requires = "resume")]
    pub fine_tune: bool,
}

#[derive(Args)]
pub struct CurriculumArgs {
    #[command(flatten)]
    pub run: RunArgs,
    #[command(flatten)]
    pub bus: BusArgs,
    /// Restore the run directory's curriculum.json if there is one.
    #[arg(long)]
    pub resume: bool,
}

#[derive(Args)]
pub struct ActorArgs {
    #[command(flatten)]
    pub run: RunArgs,
    #[command(flatten)]
    pub bus: BusArgs,
    /// Actor id (unique within the run); default: hostname-pid.
    #[arg(long)]
    pub id: Option<String>,
    #[arg(long)]
    pub threads: Option<usize>,
    /// Test only: multiply every reward this actor sends by this factor (finite but absurd
    /// rollouts: the learner's quarantine test).
    #[arg(long, hide = true)]
    pub test_scale_rewards: Option<f32>,
}

fn progress(enabled: bool, total: u64, start: u64) -> ProgressBar {
    let pb = if enabled {
        ProgressBar::new(total)
    } else {
        ProgressBar::hidden()
    };
    pb.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] it {pos}/{len} ETA {eta_precise} | {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    pb.set_position(start);
    // A resumed run's jump to `start` is not progress: the ETA counts from here.
    pb.reset_eta();
    pb
}

/// The progress bar's message, as rsl_rl's console log: where an iteration's time went.
fn progress_message(m: &warl_learner::metrics::IterationMetrics) -> String {
    format!(
        "{:.0} steps/s (collect {:.2} s, learn {:.2} s) | reward {:.3} | success {} | alpha {:.3} | {}",
        m.env_steps as f64 / (m.collect_time_s + m.learn_time_s).max(1e-9),
        m.collect_time_s,
        m.learn_time_s,
        m.mean_reward,
        m.success_rate
            .map_or_else(|| "-".to_string(), |s| format!("{s:.2}")),
        m.alpha,
        m.phase
    )
}

pub async fn train(a: TrainArgs) -> Result<()> {
    let (plan, last) = train_run(a).await?;
    if let Some(m) = last {
        println!(
            "{}",
            serde_json::json!({
                "run": plan.run, "dir": plan.run_dir, "iterations": m.iteration + 1,
                "success_rate": m.success_rate, "mean_reward": m.mean_reward,
                "alpha": m.alpha, "phase": m.phase, "wall_time_s": m.wall_time_s,
            })
        );
    }
    Ok(())
}

/// Every role in this process until the learner stops; the plan it ran and the last
/// iteration's metrics (`warl train`, `warl bench iteration`).
pub async fn train_run(
    a: TrainArgs,
) -> Result<(
    crate::train::Plan,
    Option<warl_learner::metrics::IterationMetrics>,
)> {
    let mut run_args = a.run.clone();
    let resume = a.resume.is_some();
    if let Some(r) = &a.resume {
        run_args.run = r.clone();
    }
    let plan = run_args.plan(a.actors)?;
    if !resume && plan.run_dir.join("checkpoints/latest.json").exists() {
        anyhow::bail!(
            "run `{}` already has checkpoints in {}: use --resume {} to continue it, or another --run name",
            plan.run,
            plan.run_dir.display(),
            plan.run
        );
    }
    plan.write_snapshot(&a.run.robot, &a.run.task, resume)?;
    let shutdown = shutdown_on_signals();
    // The embedded default: a router on a free loopback port, every role a client of it.
    let router = warl_bus::router(&["tcp/127.0.0.1:0".to_string()]).await?;
    let locs = warl_bus::locators(&router).await;
    let endpoint = locs.first().cloned().context("router has no locator")?;
    info!(%endpoint, run = %plan.run, dir = %plan.run_dir.display(), "embedded router up");
    let bus = warl_bus::BusConfig::client([endpoint]);

    let cur_session = warl_bus::open(&bus).await?;
    let cur_cfg = plan.curriculum_config(resume);
    // The curriculum stops after the learner, not on the signal: it must still count the
    // learner's last iterations, or curriculum.json lags the checkpoint it is resumed with.
    let cur_stop = Arc::new(AtomicBool::new(false));
    let cur_stop2 = cur_stop.clone();
    let cur_task = tokio::spawn(async move {
        warl_curriculum::service::run_curriculum(cur_session, cur_cfg, cur_stop2).await
    });

    let mut actor_tasks = Vec::new();
    for i in 0..plan.train.run.actors {
        let s = warl_bus::open(&bus).await?;
        let cfg = plan.actor_config(&format!("actor-{i}"), i as u64);
        let stop = shutdown.clone();
        actor_tasks.push(tokio::spawn(async move {
            warl_actor::run_actor(s, cfg, stop).await
        }));
    }
    let learner_session = warl_bus::open(&bus).await?;
    let lcfg = plan.learner_config(resume, a.fine_tune);
    let start = if resume {
        read_iteration(&plan.run_dir)
    } else {
        0
    };
    let pb = progress(!a.no_progress, lcfg.max_iterations, start);
    let pb2 = pb.clone();
    let result =
        warl_learner::service::run_learner(learner_session, lcfg, shutdown.clone(), move |m| {
            pb2.set_position(m.iteration + 1);
            pb2.set_message(progress_message(m));
        })
        .await;
    pb.finish();
    shutdown.store(true, Ordering::Relaxed);
    for t in actor_tasks {
        match tokio::time::timeout(Duration::from_secs(30), t).await {
            Ok(Ok(Ok(r))) => info!(
                iterations = r.iterations,
                env_steps = r.env_steps,
                "actor finished"
            ),
            Ok(Ok(Err(e))) => warn!(error = %e, "actor failed"),
            _ => warn!("actor did not stop in time"),
        }
    }
    // Stats published just before the learner returned are still on their way.
    tokio::time::sleep(Duration::from_millis(500)).await;
    cur_stop.store(true, Ordering::Relaxed);
    match tokio::time::timeout(Duration::from_secs(10), cur_task).await {
        Ok(Ok(Ok(c))) => info!(
            alpha = c.alpha(),
            phase = c.phase().as_str(),
            "curriculum finished"
        ),
        Ok(Ok(Err(e))) => warn!(error = %e, "curriculum failed"),
        _ => warn!("curriculum did not stop in time"),
    }
    let r = result.context("learner")?;
    Ok((plan, r.last))
}

fn read_iteration(dir: &std::path::Path) -> u64 {
    std::fs::read(dir.join("checkpoints/latest.json"))
        .ok()
        .and_then(|b| serde_json::from_slice::<warl_learner::checkpoint::CheckpointMeta>(&b).ok())
        .map_or(0, |m| m.iteration)
}

pub async fn router(a: RouterArgs) -> Result<()> {
    let mut cfg = a.bus.config()?;
    cfg.mode = warl_bus::Mode::Router;
    if cfg.listen.is_empty() && cfg.config_file.is_none() {
        cfg.listen = vec!["tcp/0.0.0.0:7447".into()];
    }
    let stop = shutdown_on_signals();
    let Some(s) = open_unless_stopped(&cfg, &stop).await? else {
        return Ok(());
    };
    info!(locators = ?warl_bus::locators(&s).await, "router up");
    while !stop.load(Ordering::Relaxed) {
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    let _ = s.close().await;
    Ok(())
}

pub async fn learner(a: LearnerArgs) -> Result<()> {
    let plan = a.run.plan(None)?;
    if !a.resume && plan.run_dir.join("checkpoints/latest.json").exists() {
        anyhow::bail!(
            "run `{}` has checkpoints: pass --resume to continue it",
            plan.run
        );
    }
    plan.write_snapshot(&a.run.robot, &a.run.task, a.resume)?;
    let stop = shutdown_on_signals();
    let Some(s) = open_unless_stopped(&a.bus.config()?, &stop).await? else {
        return Ok(());
    };
    let r = warl_learner::service::run_learner(
        s,
        plan.learner_config(a.resume, a.fine_tune),
        stop,
        |m| {
            info!(
                iteration = m.iteration,
                reward = m.mean_reward,
                success = ?m.success_rate,
                alpha = m.alpha,
                phase = %m.phase,
                actors = ?m.actors,
                "iteration"
            );
        },
    )
    .await?;
    info!(iterations = r.iterations, "learner done");
    Ok(())
}

pub async fn curriculum(a: CurriculumArgs) -> Result<()> {
    let plan = a.run.plan(None)?;
    // A fresh curriculum saves over the run's state at its first stats message: alpha, the
    // phase and W_saved would be lost while the learner continues from its checkpoint.
    let state = warl_curriculum::service::state_path(&plan.run_dir);
    if !a.resume && state.exists() {
        anyhow::bail!(
            "run `{}` has a saved curriculum ({}): pass --resume to continue it",
            plan.run,
            state.display()
        );
    }
    let stop = shutdown_on_signals();
    let Some(s) = open_unless_stopped(&a.bus.config()?, &stop).await? else {
        return Ok(());
    };
    let c =
        warl_curriculum::service::run_curriculum(s, plan.curriculum_config(a.resume), stop).await?;
    info!(
        alpha = c.alpha(),
        phase = c.phase().as_str(),
        "curriculum stopped"
    );
    Ok(())
}

/// This host's name as an id part (`/etc/hostname`, id characters only; `actor` if none): the
/// first half of an actor's default id `<host>-<pid>`, which `warl probe --this-host` matches.
pub fn host_name() -> String {
    let host = std::fs::read_to_string("/etc/hostname").unwrap_or_default();
    let host: String = host
        .trim()
        .chars()
        .filter(|c| c.is_ascii_alphanumeric() || *c == '-' || *c == '_')
        .collect();
    if host.is_empty() {
        "actor".into()
    } else {
        host
    }
}

pub async fn actor(a: ActorArgs) -> Result<()> {
    let plan = a.run.plan(None)?;
    let id = match &a.id {
        Some(i) => i.clone(),
        None => {
            format!("{}-{}", host_name(), std::process::id())
        }
    };
    warl_proto::keys::validate_id("actor", &id).map_err(|e| anyhow::anyhow!("--id: {e}"))?;
    // Seed from the id, not the pid: every container's process is pid 1.
    let index = id.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x100_0000_01b3)
    });
    let mut cfg = plan.actor_config(&id, index);
    if let Some(t) = a.threads {
        anyhow::ensure!(t > 0, "--threads: must be at least 1");
        cfg.threads = t;
    }
    if let Some(k) = a.test_scale_rewards {
        anyhow::ensure!(k.is_finite(), "--test-scale-rewards: must be finite");
        warn!(
            factor = k,
            "test only: this actor scales every reward it sends"
        );
        cfg.test_scale_rewards = Some(k);
    }
    let stop = shutdown_on_signals();
    let Some(s) = open_unless_stopped(&a.bus.config()?, &stop).await? else {
        return Ok(());
    };
    let r = warl_actor::run_actor(s, cfg, stop).await?;
    info!(
        iterations = r.iterations,
        env_steps = r.env_steps,
        "actor stopped"
    );
    Ok(())
}
