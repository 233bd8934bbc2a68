//! `warl`: one binary for every role of the WARL actor-learner system and its tools.

mod bench_iteration;
mod distill;
mod eval;
mod export;
mod load;
mod onnx;
mod physics;
mod plot;
mod probe;
mod render;
mod report;
mod roles;
mod scene;
mod train;

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use std::path::PathBuf;

use warl_sim::explore::{explore, ExploreParams};
use warl_sim::{EnvConfig, JointModel};

#[derive(Parser)]
#[command(
    name = "warl",
    version,
    about = "Wrench-Augmented Reinforcement Learning for legged robots"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// The exploration experiment of the paper (Sec. II-B, Fig. 2).
    Explore(ExploreArgs),
    /// Benchmarks (`warl bench sim`, `warl bench ppo`, `warl bench iteration`).
    #[command(subcommand)]
    Bench(BenchCmd),
    /// Train with every role in one process, over Zenoh (router, curriculum, actors, learner).
    Train(roles::TrainArgs),
    /// A Zenoh router (the hub that learner, curriculum and actors connect to).
    Router(roles::RouterArgs),
    /// The learner role: PPO on the actors' rollouts, checkpoints, metrics.
    Learner(roles::LearnerArgs),
    /// The curriculum role: zeta, alpha, phase and the saved wrench (Algorithm 1).
    Curriculum(roles::CurriculumArgs),
    /// An actor role: a shard of simulated robots streaming rollouts.
    Actor(roles::ActorArgs),
    /// Evaluate a checkpoint's joint policy (no wrench unless --alpha > 0), or a student.
    Eval(eval::EvalArgs),
    /// Write a student, or a run's joint policy, as an ONNX file (normaliser folded in).
    Export(export::ExportArgs),
    /// Print a task's scene as JSON (robot, physics, rules, terrain boxes, the settled start)
    /// for a second simulator (scripts/sim2sim.sh).
    Scene(scene::SceneArgs),
    /// Teacher-student step: DAgger from a trained joint policy to pi_s(a | o_prop history).
    Distill(distill::DistillArgs),
    /// Draw one eval episode as a PNG filmstrip: collision shapes and terrain from rapier.
    Render(render::RenderArgs),
    /// PNG learning curves of a run (reward, success, alpha, per-term rewards, steps/s).
    Plot(report::PlotArgs),
    /// Exit 0 when a role's process is alive on the bus (its liveliness token): a health check.
    Probe(probe::ProbeArgs),
    /// Print a run's telemetry topics live (curriculum state, learner stats).
    Watch(report::WatchArgs),
}

/// Robot and task selection shared by commands: a built-in name or a path to a `.toml`.
#[derive(Args, Clone)]
struct EnvArgs {
    /// Robot: `go2`, `kleiyn`, or a robot TOML file.
    #[arg(long, default_value = "go2")]
    robot: String,
    /// Joint model override: `impulse` or `multibody` (default: configs/sim.toml).
    #[arg(long, value_parser = parse_joint_model)]
    joint_model: Option<JointModel>,
    /// rapier solver iterations override (default: configs/sim.toml).
    #[arg(long)]
    solver_iterations: Option<usize>,
}

fn parse_joint_model(s: &str) -> Result<JointModel, String> {
    match s {
        "impulse" => Ok(JointModel::Impulse),
        "multibody" => Ok(JointModel::Multibody),
        _ => Err(format!("`{s}`: expected `impulse` or `multibody`")),
    }
}

impl EnvArgs {
    fn config(&self, task: &str) -> Result<EnvConfig> {
        let mut c = EnvConfig::load(&self.robot, task)?;
        if let Some(m) = self.joint_model {
            c.sim.joint_model = m;
        }
        if let Some(n) = self.solver_iterations {
            c.sim.solver_iterations = n;
        }
        c.sim.validate()?;
        Ok(c)
    }
}

#[derive(Args)]
struct ExploreArgs {
    #[command(flatten)]
    env: EnvArgs,
    #[arg(long, default_value_t = 100)]
    robots: usize,
    #[arg(long, default_value_t = 10.0)]
    seconds: f32,
    #[arg(long, default_value_t = 1)]
    threads: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
    /// Draw the trajectories per scale (top view and height over time) to this PNG.
    #[arg(long)]
    plot: Option<PathBuf>,
}

#[derive(Subcommand)]
enum BenchCmd {
    /// Whole environment step throughput (control, physics, observations, rewards, resets).
    Sim(BenchSimArgs),
    /// One PPO minibatch step of the default network on candle (CPU).
    Ppo(BenchPpoArgs),
    /// Whole training iterations through the real roles: where the time goes, and the
    /// bound the piece benchmarks set.
    Iteration(bench_iteration::BenchIterationArgs),
}

#[derive(Args)]
struct BenchPpoArgs {
    #[arg(long, default_value_t = 4096)]
    batch: usize,
    #[arg(long, default_value_t = 1)]
    threads: usize,
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct BenchSimArgs {
    #[command(flatten)]
    env: EnvArgs,
    #[arg(long, default_value = "reach")]
    task: String,
    #[arg(long, default_value_t = 64)]
    envs: usize,
    #[arg(long, default_value_t = 1)]
    threads: usize,
    #[arg(long, default_value_t = 5.0)]
    seconds: f64,
    #[arg(long)]
    json: bool,
}

/// Zenoh's RX runtime threads (its default: 2) for every session of this process, unless
/// `ZENOH_RUNTIME` is set. A blocking (`CongestionControl::Block`) forward waits on the RX
/// worker that received the message: in `warl train`, two actors' rollouts forwarded by the
/// in-process router to a full learner link held both default workers, so the learner's own
/// RX task never ran to drain that link; zenoh closed the transport after
/// `wait_before_close`, the batches were lost and the run stalled (seen on resumes). Blocked
/// threads cost no CPU; 16 keeps a worker free for up to ~12 actor shards per process.
const ZENOH_RX_THREADS: usize = 16;

/// Runs an async command on a multi-thread runtime (zenoh needs one). The runtime is shut
/// down with a timeout, not dropped: a role stopped while zenoh's blocking `open` waits for
/// its router leaves that thread behind, and a plain drop would wait for it forever.
fn run_async<T>(f: impl std::future::Future<Output = Result<T>>) -> Result<T> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("tokio runtime")?;
    let r = rt.block_on(f);
    rt.shutdown_timeout(std::time::Duration::from_secs(5));
    r
}

fn main() -> Result<()> {
    // Before any thread starts: keep the learner's large tensor buffers for reuse.
    warl_policy::tune_allocator();
    if std::env::var_os("ZENOH_RUNTIME").is_none() {
        // Read once by zenoh at its first runtime use; no other thread exists yet.
        std::env::set_var(
            "ZENOH_RUNTIME",
            format!("(rx: (worker_threads: {ZENOH_RX_THREADS}))"),
        );
    }
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "info,zenoh=warn,zenoh_transport=warn".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    match cli.cmd {
        Cmd::Explore(a) => cmd_explore(a),
        Cmd::Bench(BenchCmd::Sim(a)) => cmd_bench_sim(a),
        Cmd::Bench(BenchCmd::Ppo(a)) => cmd_bench_ppo(a),
        Cmd::Bench(BenchCmd::Iteration(a)) => run_async(bench_iteration::run(a)),
        Cmd::Train(a) => run_async(roles::train(a)),
        Cmd::Router(a) => run_async(roles::router(a)),
        Cmd::Learner(a) => run_async(roles::learner(a)),
        Cmd::Curriculum(a) => run_async(roles::curriculum(a)),
        Cmd::Actor(a) => run_async(roles::actor(a)),
        Cmd::Eval(a) => eval::run(a),
        Cmd::Export(a) => export::run(a),
        Cmd::Scene(a) => scene::run(a),
        Cmd::Distill(a) => distill::run(a),
        Cmd::Render(a) => render::run(a),
        Cmd::Plot(a) => report::plot(a),
        Cmd::Watch(a) => run_async(report::watch(a)),
        Cmd::Probe(a) => run_async(probe::probe(a)),
    }
}

fn cmd_bench_ppo(a: BenchPpoArgs) -> Result<()> {
    anyhow::ensure!(a.batch >= 2, "--batch: must be at least 2");
    anyhow::ensure!(a.threads >= 1, "--threads: must be at least 1");
    let r = warl_learner::bench_ppo_step(a.batch, a.threads).context("bench ppo")?;
    if a.json {
        println!("{}", serde_json::to_string(&r)?);
    } else {
        println!("{r:?}");
    }
    Ok(())
}

fn cmd_explore(a: ExploreArgs) -> Result<()> {
    anyhow::ensure!(a.robots > 0, "--robots: must be at least 1");
    anyhow::ensure!(
        a.seconds > 0.0 && a.seconds <= 600.0,
        "--seconds: must be in (0, 600]"
    );
    let cfg = a.env.config("explore")?;
    let params = ExploreParams {
        robots: a.robots,
        seconds: a.seconds,
        threads: a.threads,
        seed: a.seed,
        ..Default::default()
    };
    let report = explore(cfg, &params)?;
    if let Some(path) = &a.plot {
        let dt = a.seconds as f64
            / report
                .scales
                .first()
                .map(|s| s.trajectories.first().map_or(1, |t| t.len().max(1)))
                .unwrap_or(1) as f64;
        let mut charts = Vec::new();
        for s in &report.scales {
            let name = format!("f_max {} N, tau_max {} N m", s.force_max, s.torque_max);
            let top = s
                .trajectories
                .iter()
                .enumerate()
                .map(|(i, t)| plot::Series {
                    label: format!("{i}"),
                    points: t.iter().map(|d| (d[0] as f64, d[1] as f64)).collect(),
                });
            charts.push((
                format!("{name}: top view"),
                "x (m)",
                "y (m)",
                top.collect(),
                false,
                true,
            ));
        }
        for s in &report.scales {
            let name = format!("f_max {} N, tau_max {} N m", s.force_max, s.torque_max);
            let z = s
                .trajectories
                .iter()
                .enumerate()
                .map(|(i, t)| plot::Series {
                    label: format!("{i}"),
                    points: t
                        .iter()
                        .enumerate()
                        .map(|(k, d)| (k as f64 * dt, d[2] as f64))
                        .collect(),
                });
            charts.push((
                format!("{name}: height"),
                "t (s)",
                "z - z0 (m)",
                z.collect(),
                false,
                false,
            ));
        }
        plot::grid(path, report.scales.len(), &charts)?;
    }
    if a.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        println!(
            "robot {} | {} robots | {} s",
            report.robot, report.robots, report.seconds
        );
        for s in &report.scales {
            println!(
                "  ({:>6} N, {:>5} N m): horizontal median {:.2} m, p90 {:.2}, max {:.2} | vertical median {:.2} m, max {:.2}",
                s.force_max, s.torque_max, s.horizontal_m.median, s.horizontal_m.p90, s.horizontal_m.max,
                s.vertical_m.median, s.vertical_m.max
            );
        }
    }
    Ok(())
}

fn cmd_bench_sim(a: BenchSimArgs) -> Result<()> {
    anyhow::ensure!(a.envs > 0, "--envs: must be at least 1");
    anyhow::ensure!(a.threads > 0, "--threads: must be at least 1");
    let cfg = a.env.config(&a.task)?;
    let r = warl_sim::bench::bench_sim(cfg, a.envs, a.threads, a.seconds).context("bench sim")?;
    if a.json {
        println!("{}", serde_json::to_string(&r)?);
    } else {
        println!(
            "{} envs x {} threads ({}, {} solver iterations): {:.0} policy steps/s, {:.1} core-us per physics step",
            r.envs, r.threads, r.joint_model, r.solver_iterations, r.policy_steps_per_s, r.physics_step_us
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    /// clap's consistency checks (unique argument ids and flags across flattened groups);
    /// they run in builds with debug assertions, where a clash panics every invocation.
    #[test]
    fn cli_definition_is_consistent() {
        use clap::CommandFactory;
        super::Cli::command().debug_assert();
    }
}
