//! Training configuration and the four roles (router, learner, curriculum, actor), run as
//! separate processes or all in one (`warl train`), always talking over Zenoh.

// `!(x > 0.0)` is deliberate throughout: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use tracing::{info, warn};
use warl_bus::BusConfig;
use warl_curriculum::{CurriculumConfig, Mode};
use warl_learner::PpoConfig;
use warl_policy::{ModelDims, PolicyConfig};
use warl_sim::{EnvConfig, Randomization};

pub const DEFAULT_TRAIN: &str = include_str!("../../configs/train/default.toml");

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunParams {
    pub steps_per_iteration: usize,
    pub max_iterations: u64,
    pub checkpoint_every: u64,
    /// Checkpoints kept: the newest `keep_checkpoints` and every iteration divisible by
    /// `keep_checkpoint_every` (0: none of those); older ones are deleted after each save.
    #[serde(default = "default_keep_checkpoints")]
    pub keep_checkpoints: u64,
    #[serde(default = "default_keep_checkpoint_every")]
    pub keep_checkpoint_every: u64,
    pub seed: u64,
    pub actors: usize,
    pub envs_per_actor: usize,
    pub threads_per_actor: usize,
    /// Threads the learner splits each minibatch's rows over (0: one per core). Actors idle
    /// while the learner learns, so in `warl train` the learner may use every core.
    #[serde(default)]
    pub learner_threads: usize,
    pub rollout_timeout_s: f64,
    /// No batch of a version at all this long after its weights went out: publish them again.
    #[serde(default = "default_republish_after_s")]
    pub republish_after_s: f64,
    pub max_policy_lag: u64,
    pub curriculum_wait_s: f64,
    pub scale_delta_to_batch: bool,
}

// For configs (and run snapshots) written before these keys existed; the values are those of
// configs/train/default.toml.
fn default_keep_checkpoints() -> u64 {
    5
}
fn default_keep_checkpoint_every() -> u64 {
    500
}
fn default_republish_after_s() -> f64 {
    120.0
}

/// `configs/train/*.toml`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    pub run: RunParams,
    pub policy: PolicyConfig,
    pub ppo: PpoConfig,
    pub curriculum: CurriculumConfig,
    /// `warl distill` (the teacher-student step); absent in configs that predate it.
    #[serde(default)]
    pub distill: warl_learner::DistillConfig,
    /// Physics drawn per episode, for `warl train`'s actors and `warl distill` (not in the
    /// paper: off unless set; docs/deviations.md, "Domain randomisation").
    #[serde(default, skip_serializing_if = "Randomization::is_off")]
    pub randomization: Randomization,
    /// Reward terms not in the paper (off unless set; docs/deviations.md, "Target rate").
    #[serde(default, skip_serializing_if = "Regularization::is_off")]
    pub regularization: Regularization,
}

/// `[regularization]`: reward terms a run adds to Tables II-III, for deployable motions.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Regularization {
    /// `rewards.target_rate`: the weight of `|q_ref(t) - q_ref(t-1)|^2`, per second (<= 0).
    #[serde(default)]
    pub target_rate: f32,
}

impl Regularization {
    pub fn is_off(&self) -> bool {
        self.target_rate == 0.0
    }

    fn validate(&self) -> Result<()> {
        if !(self.target_rate.is_finite() && self.target_rate <= 0.0) {
            bail!(
                "regularization.target_rate: must be finite and <= 0 (a penalty), got {}",
                self.target_rate
            );
        }
        Ok(())
    }
}

impl TrainConfig {
    pub fn load(path: Option<&Path>) -> Result<Self> {
        let (text, what) = match path {
            Some(p) => (
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?,
                p.display().to_string(),
            ),
            None => (
                DEFAULT_TRAIN.to_string(),
                "configs/train/default.toml (embedded)".into(),
            ),
        };
        let c: Self =
            toml::from_str(&text).with_context(|| format!("{what}: invalid training config"))?;
        c.validate().with_context(|| what.clone())?;
        Ok(c)
    }
    pub fn validate(&self) -> Result<()> {
        let r = &self.run;
        if r.steps_per_iteration == 0 || r.steps_per_iteration > 1024 {
            bail!("run.steps_per_iteration: must be in 1..=1024");
        }
        if r.actors == 0 {
            bail!("run.actors: must be at least 1");
        }
        if r.envs_per_actor == 0 || r.envs_per_actor > 65536 {
            bail!("run.envs_per_actor: must be in 1..=65536");
        }
        if r.threads_per_actor == 0 {
            bail!("run.threads_per_actor: must be at least 1");
        }
        if r.learner_threads > 256 {
            bail!(
                "run.learner_threads: must be at most 256 (0: one per core), got {}",
                r.learner_threads
            );
        }
        // Seconds become `Duration`s, which hold neither inf nor ~1e19 s: bounded at a day.
        for (field, v, zero_ok) in [
            ("rollout_timeout_s", r.rollout_timeout_s, false),
            ("republish_after_s", r.republish_after_s, false),
            ("curriculum_wait_s", r.curriculum_wait_s, true),
        ] {
            let low_ok = if zero_ok { v >= 0.0 } else { v > 0.0 };
            if !(low_ok && v <= MAX_WAIT_S) {
                bail!(
                    "run.{field}: must be {} and at most {MAX_WAIT_S} s (a day), got {v}",
                    if zero_ok { ">= 0" } else { "> 0" }
                );
            }
        }
        if r.checkpoint_every == 0 {
            bail!("run.checkpoint_every: must be at least 1");
        }
        if r.keep_checkpoints == 0 {
            bail!("run.keep_checkpoints: must be at least 1 (the newest checkpoint is needed to resume)");
        }
        self.policy.validate().context("policy")?;
        self.ppo.validate().context("ppo")?;
        self.curriculum.validate().context("curriculum")?;
        self.distill.validate()?;
        self.randomization.validate("train")?;
        self.regularization.validate()?;
        Ok(())
    }
}

/// Upper bound of the `[run]` waits and timeouts, in seconds.
const MAX_WAIT_S: f64 = 86_400.0;

/// Zenoh connection flags shared by every role.
#[derive(clap::Args, Clone, Debug)]
pub struct BusArgs {
    /// Endpoints to connect to, e.g. tcp/router:7447 (repeatable).
    #[arg(long)]
    pub connect: Vec<String>,
    /// Endpoints to listen on, e.g. tcp/0.0.0.0:7447 (repeatable).
    #[arg(long)]
    pub listen: Vec<String>,
    /// A Zenoh JSON5 config file (TLS, authentication, access control...).
    #[arg(long)]
    pub zenoh_config: Option<PathBuf>,
    /// Zenoh mode: client (default when --connect is given), peer, or router; without
    /// either flag, the --zenoh-config file's mode (else peer).
    /// (Not `--mode`: the roles also take the run's `--mode`, the curriculum mode.)
    #[arg(long = "zenoh-mode")]
    pub zenoh_mode: Option<String>,
}

impl BusArgs {
    pub fn config(&self) -> Result<BusConfig> {
        let mode = match &self.zenoh_mode {
            Some(m) => m
                .parse()
                .map_err(|e: String| anyhow::anyhow!("--zenoh-mode: {e}"))?,
            None if !self.connect.is_empty() => warl_bus::Mode::Client,
            // A config file's own mode holds unless a flag says otherwise (its endpoints
            // too: BusConfig sets endpoints only from non-empty flags).
            None => match &self.zenoh_config {
                Some(p) => warl_bus::file_mode(p)
                    .map_err(|e| anyhow::anyhow!("--zenoh-config: {e}"))?
                    .unwrap_or(warl_bus::Mode::Peer),
                None => warl_bus::Mode::Peer,
            },
        };
        Ok(BusConfig {
            mode,
            connect: self.connect.clone(),
            listen: self.listen.clone(),
            config_file: self.zenoh_config.clone(),
            multicast_scouting: false,
        })
    }
}

/// Run selection shared by learner, curriculum and actors.
#[derive(clap::Args, Clone, Debug)]
pub struct RunArgs {
    /// Run name: the Zenoh key prefix warl/<run>/ and the directory runs/<run>.
    #[arg(long, default_value = "default")]
    pub run: String,
    /// Where run directories live.
    #[arg(long, default_value = "runs")]
    pub runs_dir: PathBuf,
    /// Task: hurdle-jump, ledge-jump, gap-leap, island-traverse, backflip, barrel-roll,
    /// reach (flat goal 1 m ahead), or a task TOML.
    #[arg(long, default_value = "reach")]
    pub task: String,
    /// Robot: go2, kleiyn, or a robot TOML.
    #[arg(long, default_value = "go2")]
    pub robot: String,
    /// Training config TOML (default: configs/train/default.toml, embedded).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// warl (default), no-switch, no-wrench-reward, or baseline (paper Sec. V-B).
    #[arg(long)]
    pub mode: Option<String>,
    #[arg(long)]
    pub seed: Option<u64>,
    #[arg(long)]
    pub iterations: Option<u64>,
    /// Envs per actor.
    #[arg(long)]
    pub envs: Option<usize>,
    /// rapier solver iterations (default: what the run was trained with when it exists,
    /// else configs/sim.toml or the robot file). Recorded in run.json.
    #[arg(long)]
    pub solver_iterations: Option<usize>,
}

/// Everything the roles derive from the files and flags.
#[derive(Debug, Clone)]
pub struct Plan {
    pub run: String,
    pub run_dir: PathBuf,
    pub train: TrainConfig,
    pub env: EnvConfig,
    pub mode: Mode,
    pub dims: ModelDims,
}

pub fn parse_mode(s: &str) -> Result<Mode> {
    serde_json::from_value(serde_json::Value::String(s.to_string())).map_err(|_| {
        anyhow::anyhow!("--mode `{s}`: expected warl, no-switch, no-wrench-reward or baseline")
    })
}

impl RunArgs {
    pub fn plan(&self, actors_override: Option<usize>) -> Result<Plan> {
        warl_proto::keys::validate_id("run", &self.run)
            .map_err(|e| anyhow::anyhow!("--run: {e}"))?;
        let mut train = TrainConfig::load(self.config.as_deref())?;
        if let Some(m) = &self.mode {
            train.curriculum.mode = parse_mode(m)?;
        }
        if let Some(s) = self.seed {
            train.run.seed = s;
        }
        if let Some(i) = self.iterations {
            train.run.max_iterations = i;
        }
        if let Some(e) = self.envs {
            if e == 0 {
                bail!("--envs: must be at least 1");
            }
            train.run.envs_per_actor = e;
        }
        if let Some(a) = actors_override {
            if a == 0 {
                bail!("--actors: must be at least 1");
            }
            train.run.actors = a;
        }
        let mut env = EnvConfig::load(&self.robot, &self.task)?;
        crate::physics::apply(
            &mut env,
            self.solver_iterations,
            crate::physics::recorded_solver_iterations(&self.runs_dir.join(&self.run))?,
        )?;
        env.sim.randomization = train.randomization.clone();
        env.rewards.target_rate = train.regularization.target_rate;
        let nj = env.robot.num_joints();
        let (p, q) = warl_sim::task::obs_dims(env.task.kind, nj);
        let mode = train.curriculum.mode;
        let wrench_dim = if mode == Mode::Baseline {
            0
        } else {
            warl_policy::WRENCH_DIM
        };
        let dims = ModelDims {
            obs_dim: p + q,
            num_joints: nj,
            wrench_dim,
            critic_obs_dim: p + q,
        };
        if train.run.scale_delta_to_batch {
            let episode_steps = (env.task.episode_s / env.sim.policy_dt()).round() as u64;
            let robots = (train.run.actors * train.run.envs_per_actor) as u64;
            let e = warl_curriculum::episodes_per_iteration(
                robots,
                train.run.steps_per_iteration as u64,
                episode_steps,
            );
            let scaled = train
                .curriculum
                .delta_zeta_unit
                .scale_delta(
                    train.curriculum.delta,
                    warl_curriculum::PAPER_EPISODES_PER_ITERATION,
                    e,
                )
                .map_err(|e| anyhow::anyhow!("curriculum.delta: {e}"))?;
            info!(
                paper_delta = train.curriculum.delta,
                delta = scaled,
                episodes_per_iteration = e,
                "delta scaled to this batch"
            );
            train.curriculum.delta = scaled;
        }
        train.validate()?;
        Ok(Plan {
            run: self.run.clone(),
            run_dir: self.runs_dir.join(&self.run),
            train,
            env,
            mode,
            dims,
        })
    }
}

impl Plan {
    pub fn learner_config(
        &self,
        resume: bool,
        fine_tune: bool,
    ) -> warl_learner::service::LearnerServiceConfig {
        warl_learner::service::LearnerServiceConfig {
            run: self.run.clone(),
            run_dir: self.run_dir.clone(),
            dims: self.dims,
            policy: self.train.policy.clone(),
            ppo: self.train.ppo.clone(),
            seed: self.train.run.seed,
            max_iterations: self.train.run.max_iterations,
            checkpoint_every: self.train.run.checkpoint_every,
            retention: warl_learner::checkpoint::Retention {
                keep_last: self.train.run.keep_checkpoints,
                keep_every: self.train.run.keep_checkpoint_every,
            },
            rollout_timeout: Duration::from_secs_f64(self.train.run.rollout_timeout_s),
            republish_after: Duration::from_secs_f64(self.train.run.republish_after_s),
            max_policy_lag: self.train.run.max_policy_lag,
            resume,
            fine_tune,
            threads: match self.train.run.learner_threads {
                0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
                n => n,
            },
        }
    }
    pub fn curriculum_config(
        &self,
        resume: bool,
    ) -> warl_curriculum::service::CurriculumServiceConfig {
        warl_curriculum::service::CurriculumServiceConfig {
            run: self.run.clone(),
            run_dir: self.run_dir.clone(),
            config: self.train.curriculum.clone(),
            resume,
        }
    }
    pub fn actor_config(&self, id: &str, index: u64) -> warl_actor::ActorConfig {
        warl_actor::ActorConfig {
            run: self.run.clone(),
            id: id.to_string(),
            env: self.env.clone(),
            envs: self.train.run.envs_per_actor,
            threads: self.train.run.threads_per_actor,
            seed: self
                .train
                .run
                .seed
                .wrapping_mul(1_000_003)
                .wrapping_add(index),
            steps_per_iteration: self.train.run.steps_per_iteration,
            wrench_actions: self.mode != Mode::Baseline,
            wrench_penalty: warl_curriculum::wrench_penalty_enabled(self.mode),
            curriculum_wait: Duration::from_secs_f64(self.train.run.curriculum_wait_s),
            max_iterations: None,
            test_scale_rewards: None,
        }
    }
    /// Config snapshot written into the run directory.
    ///
    /// On a resume the `[curriculum]` section is the one persisted in `curriculum.json`
    /// (where there is one), because the curriculum service continues with that and ignores
    /// this invocation's: a snapshot of the flags and files alone claimed settings the run
    /// did not use.
    pub fn write_snapshot(&self, robot: &str, task: &str, resume: bool) -> Result<()> {
        std::fs::create_dir_all(&self.run_dir)
            .with_context(|| format!("creating {}", self.run_dir.display()))?;
        let mut train = self.train.clone();
        let mut header = format!(
            "# warl run `{}`: robot `{robot}`, task `{task}`\n",
            self.run
        );
        let persisted = warl_curriculum::service::state_path(&self.run_dir);
        if resume && persisted.exists() {
            let c = warl_curriculum::SwitchingCurriculum::load(&persisted)
                .with_context(|| format!("reading {}", persisted.display()))?;
            train.curriculum = c.config().clone();
            header.push_str(&format!(
                "# resumed at iteration {}: [curriculum] is the persisted one (curriculum.json), \
                 which the run continues with; the other sections are this invocation's\n",
                c.iteration()
            ));
        }
        let t = format!("{header}{}", toml::to_string_pretty(&train)?);
        let meta = serde_json::json!({
            "robot": robot, "task": task, "mode": self.mode.as_str(), "dims": self.dims,
            "sim": {
                "solver_iterations": self.env.sim.solver_iterations,
                "randomization": self.env.sim.randomization,
            },
            "rewards": {"target_rate": self.env.rewards.target_rate},
        });
        // Rewritten on every start, resumes included: a crash mid-write must not truncate
        // the run's record (distill and eval read run.json).
        for (name, bytes) in [
            ("config.toml", t.into_bytes()),
            ("run.json", serde_json::to_vec_pretty(&meta)?),
        ] {
            let p = self.run_dir.join(name);
            warl_durable::write(&p, &bytes).with_context(|| format!("writing {}", p.display()))?;
        }
        Ok(())
    }
}

/// Sets the flag on SIGINT or SIGTERM.
///
/// The handlers are registered before this returns, not in the spawned task: a signal that
/// came between the call and the task's first poll would otherwise take the default action
/// and end the process by signal, with nothing saved (a role stopped while it starts up).
pub fn shutdown_on_signals() -> Arc<AtomicBool> {
    let flag = Arc::new(AtomicBool::new(false));
    let f = flag.clone();
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        match (
            signal(SignalKind::terminate()),
            signal(SignalKind::interrupt()),
        ) {
            (Ok(mut term), Ok(mut int)) => {
                tokio::spawn(async move {
                    tokio::select! {
                        _ = term.recv() => {}
                        _ = int.recv() => {}
                    }
                    info!("shutdown requested");
                    f.store(true, Ordering::Relaxed);
                });
            }
            (Err(e), _) | (_, Err(e)) => {
                warn!(error = %e, "no signal handler: SIGTERM and SIGINT end this process as they come")
            }
        }
    }
    #[cfg(not(unix))]
    tokio::spawn(async move {
        let _ = tokio::signal::ctrl_c().await;
        info!("shutdown requested");
        f.store(true, Ordering::Relaxed);
    });
    flag
}

/// Opens a role's session unless `stop` is set first: a client waits in `open` until its
/// router is reachable, and a SIGTERM in that wait must end the role cleanly (`None`).
///
/// zenoh's `open(..).await` blocks the thread that awaits it (its future is
/// `ready(wait())`), so the open runs in a task of its own and this one watches the flag. A
/// role that stops here leaves that task blocked: main's runtime is shut down with a timeout.
pub async fn open_unless_stopped(
    cfg: &BusConfig,
    stop: &AtomicBool,
) -> Result<Option<warl_bus::zenoh::Session>> {
    let cfg = cfg.clone();
    let mut open = tokio::spawn(async move { warl_bus::open(&cfg).await });
    loop {
        tokio::select! {
            r = &mut open => return Ok(Some(r.context("the task opening the session")??)),
            _ = tokio::time::sleep(Duration::from_millis(100)) => {
                if stop.load(Ordering::Relaxed) {
                    info!("stopped before the session opened");
                    return Ok(None);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `[distill]` may be absent from a config (serde fills it from code): the embedded
    /// default file and the code must then agree, or the two would drift silently.
    fn bus_args(file: Option<&Path>, connect: &[&str], mode: Option<&str>) -> BusArgs {
        BusArgs {
            connect: connect.iter().map(|s| s.to_string()).collect(),
            listen: vec![],
            zenoh_config: file.map(Path::to_path_buf),
            zenoh_mode: mode.map(str::to_string),
        }
    }

    /// `--zenoh-config FILE` alone: the file's mode and endpoints hold (every role builds
    /// its session from these flags); a flag still overrides the file.
    #[test]
    fn a_config_file_alone_keeps_its_mode_and_endpoints() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("client.json5");
        std::fs::write(
            &f,
            r#"{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:7999"] } }"#,
        )
        .unwrap();
        let c = bus_args(Some(&f), &[], None).config().unwrap();
        assert_eq!(c.mode, warl_bus::Mode::Client);
        let z = c.to_zenoh_config().unwrap();
        assert_eq!(z.get_json("mode").unwrap(), "\"client\"");
        assert!(z
            .get_json("connect/endpoints")
            .unwrap()
            .contains("tcp/127.0.0.1:7999"));
        let c = bus_args(Some(&f), &[], Some("peer")).config().unwrap();
        assert_eq!(
            c.mode,
            warl_bus::Mode::Peer,
            "--zenoh-mode overrides the file"
        );
        let c = bus_args(Some(&f), &["tcp/127.0.0.1:7000"], None)
            .config()
            .unwrap();
        let z = c.to_zenoh_config().unwrap();
        assert!(
            z.get_json("connect/endpoints").unwrap().contains("7000"),
            "--connect overrides"
        );
        // No mode in the file: peer, as without a file; a bad mode names the flag.
        let g = dir.path().join("empty.json5");
        std::fs::write(&g, "{}").unwrap();
        assert_eq!(
            bus_args(Some(&g), &[], None).config().unwrap().mode,
            warl_bus::Mode::Peer
        );
        std::fs::write(&g, r#"{ mode: "hub" }"#).unwrap();
        let e = bus_args(Some(&g), &[], None).config().unwrap_err();
        assert!(format!("{e:#}").contains("--zenoh-config"), "{e:#}");
    }

    /// The same over real Zenoh: a role whose only bus flag is a client file reaches the
    /// router the file names (it used to open as a peer with no endpoint and wait forever).
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_client_from_a_file_alone_reaches_its_router() {
        let router = warl_bus::router(&["tcp/127.0.0.1:0".to_string()])
            .await
            .unwrap();
        let ep = warl_bus::locators(&router).await[0].clone();
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("client.json5");
        std::fs::write(
            &f,
            format!(r#"{{ mode: "client", connect: {{ endpoints: ["{ep}"] }} }}"#),
        )
        .unwrap();
        let cfg = bus_args(Some(&f), &[], None).config().unwrap();
        let s = tokio::time::timeout(Duration::from_secs(10), warl_bus::open(&cfg))
            .await
            .expect("a client of the file's router opens")
            .unwrap();
        let sub = router.declare_subscriber("warl/file/test").await.unwrap();
        let mut got = None;
        for _ in 0..50 {
            warl_bus::publish_telemetry(&s, "warl/file/test", "hello".to_string())
                .await
                .unwrap();
            if let Ok(Ok(x)) =
                tokio::time::timeout(Duration::from_millis(100), sub.recv_async()).await
            {
                got = Some(x.payload().to_bytes().to_vec());
                break;
            }
        }
        assert_eq!(
            got.as_deref(),
            Some(&b"hello"[..]),
            "the router got the client's message"
        );
        let _ = s.close().await;
        let _ = router.close().await;
    }

    #[test]
    fn embedded_distill_section_equals_the_code_defaults() {
        let t = TrainConfig::load(None).unwrap();
        assert_eq!(t.distill, warl_learner::DistillConfig::default());
    }

    /// `[regularization]` is off by default (the paper's rewards), round-trips through the
    /// run's config snapshot, and a bonus (a positive weight) is refused by name.
    #[test]
    fn regularization_is_off_by_default_and_a_penalty_only() {
        let t = TrainConfig::load(None).unwrap();
        assert!(t.regularization.is_off());
        assert!(!toml::to_string_pretty(&t)
            .unwrap()
            .contains("regularization"));
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("c.toml");
        let on = DEFAULT_TRAIN.replace("# target_rate = -0.16", "target_rate = -0.05");
        assert_ne!(
            on, DEFAULT_TRAIN,
            "the default config shows the switch, commented out"
        );
        std::fs::write(&f, &on).unwrap();
        let t = TrainConfig::load(Some(&f)).unwrap();
        assert_eq!(t.regularization.target_rate, -0.05);
        let back: TrainConfig = toml::from_str(&toml::to_string_pretty(&t).unwrap()).unwrap();
        assert_eq!(back.regularization, t.regularization);
        std::fs::write(&f, on.replace("-0.05", "0.05")).unwrap();
        let e = format!("{:#}", TrainConfig::load(Some(&f)).unwrap_err());
        assert!(e.contains("regularization.target_rate"), "{e}");
    }
}
