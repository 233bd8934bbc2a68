//! The learner role: publishes versioned weights, gathers the live actors' rollouts for that
//! version, runs PPO, checkpoints, and reports stats, all over Zenoh.
//!
//! Iterations are synchronous (rsl_rl's shape, distributed): version v is published, the
//! learner waits for every live actor's batch for v (or `rollout_timeout` once at least one
//! arrived), drops batches older than `max_policy_lag` versions, trains, and publishes v + 1.
//! Observations arrive raw; they are normalised with the statistics shipped with v (so the
//! behaviour log-probs match), and only then are the statistics updated for v + 1.
//!
//! [`run_learner`] is the loop; its parts live in [`crate::gather`] (collecting a version's
//! batches), [`crate::checkpoint`] and [`crate::metrics`].

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tracing::{info, warn};
use warl_bus::zenoh::Session;
use warl_bus::{
    Latched, LatestSubscriber, LiveSet, Qos, TypedSubscriber, ROLE_ACTOR, ROLE_LEARNER,
};
use warl_proto::{keys, CurriculumState, Limits, Phase, PolicyUpdate, RolloutBatch};

use crate::checkpoint::{io_err, load_checkpoint, save_and_prune, Retention};
use crate::gather::{storage_from_batches, Gatherer};
use crate::metrics::{mean_times, IterationMetrics, IterationTiming, Measured, MetricsLog};
use crate::quarantine::Quarantine;
use crate::{LearnerError, Ppo, PpoConfig, UpdateStats};
use warl_policy::{ActorCritic, ModelDims, ObsNormalizer, PolicyConfig};

#[derive(Debug, Clone)]
pub struct LearnerServiceConfig {
    pub run: String,
    pub run_dir: PathBuf,
    pub dims: ModelDims,
    pub policy: PolicyConfig,
    pub ppo: PpoConfig,
    pub seed: u64,
    /// Stop once this many iterations are done (counting those of a resumed run).
    pub max_iterations: u64,
    pub checkpoint_every: u64,
    /// Which checkpoints survive the next save (default: all).
    pub retention: Retention,
    /// After the first batch of a version arrives, wait at most this long for the rest.
    pub rollout_timeout: Duration,
    /// No batch of the current version at all this long after publishing it: publish the
    /// same weights again with the next `attempt` (a lost weights message or a lost batch
    /// would otherwise leave learner and actors waiting for each other forever).
    pub republish_after: Duration,
    /// Batches more than this many versions old are dropped (and counted).
    pub max_policy_lag: u64,
    pub resume: bool,
    /// Fine-tuning a finished run: with `resume`, Adam starts afresh rather than from the
    /// checkpoint's optimizer state (results/ keeps a run's weights only), and a done
    /// curriculum does not stop the learner: pi_j trains on, joint-only, to `max_iterations`.
    pub fine_tune: bool,
    /// Threads each minibatch's rows are split over ([`Ppo::set_threads`]).
    pub threads: usize,
}

#[derive(Debug, Clone, Default)]
pub struct LearnerReport {
    pub iterations: u64,
    pub last: Option<IterationMetrics>,
}

pub(crate) fn bus(e: warl_bus::BusError) -> LearnerError {
    LearnerError::InvalidInput(format!("bus: {e}"))
}

fn key(k: Result<String, warl_proto::ProtoError>) -> crate::Result<String> {
    k.map_err(|e| LearnerError::InvalidInput(e.to_string()))
}

/// Runs the learner until `max_iterations`, `shutdown`, or the curriculum is done.
/// `on_iteration` sees every iteration's metrics (the CLI's progress bar).
pub async fn run_learner(
    session: Session,
    cfg: LearnerServiceConfig,
    shutdown: Arc<AtomicBool>,
    mut on_iteration: impl FnMut(&IterationMetrics) + Send,
) -> crate::Result<LearnerReport> {
    std::fs::create_dir_all(&cfg.run_dir).map_err(|e| io_err(&cfg.run_dir, e))?;
    let resumed = cfg.resume && cfg.run_dir.join("checkpoints/latest.json").exists();
    let (mut ppo, mut norm, mut iteration, wall0) = start(&cfg, resumed)?;
    ppo.set_threads(cfg.threads);
    let mut t = Topics::declare(&session, &cfg.run).await?;
    let mut log = MetricsLog::open(&cfg.run_dir, resumed.then_some(iteration))?;
    let mut gather = Gatherer::new(
        cfg.dims,
        cfg.max_policy_lag,
        cfg.rollout_timeout,
        cfg.republish_after,
    );
    let mut failures = Failures::default();
    let mut cstate: Option<CurriculumState> = None;
    let mut report = LearnerReport::default();
    let started = Instant::now();
    let wall = |started: Instant| wall0 + started.elapsed().as_secs_f64();
    // Every checkpoint of the run: the model and optimiser as they are, pruned as configured.
    let save = |ppo: &Ppo, norm: &ObsNormalizer, iteration: u64| {
        save_and_prune(
            &cfg.run_dir,
            cfg.retention,
            ppo,
            norm,
            iteration,
            cfg.seed,
            wall(started),
        )
    };
    // The attempt number the version is published with next (actors act again on a higher
    // attempt only: the version is collected again after an undone update).
    let mut next_attempt = 0u32;

    while iteration < cfg.max_iterations && !shutdown.load(Ordering::Relaxed) {
        let version = iteration;
        let it_start = Instant::now();
        let mut update = policy_update(&ppo, &norm, version, next_attempt)?;
        t.policy.publish(update.encode()).await.map_err(bus)?;
        let publish_s = it_start.elapsed().as_secs_f64();

        // Collect: this version's rollouts from the live actors.
        let Some(g) = gather
            .collect(
                &mut update,
                &t.policy,
                &t.rollouts,
                &t.live,
                &failures.quarantine,
                iteration,
                &shutdown,
            )
            .await?
        else {
            break; // shutdown while waiting
        };
        t.latest_curriculum(&mut cstate);

        // Learn. An update that fails is undone and the version collected again ([`Failures`]).
        let t1 = Instant::now();
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ version.wrapping_mul(0x9E37_79B9));
        let (undo, norm_before) = (ppo.undo_point(), norm.clone());
        let (stats, env_steps, storage_s, normalizer_s) =
            match learn(&mut ppo, &mut norm, &g.batches, &mut rng) {
                Ok(x) => x,
                Err(e) => {
                    ppo.undo(undo, &update.weights)?;
                    norm = norm_before;
                    gather.dropped += g.batches.len() as u64;
                    let live_now = t.live.live(ROLE_ACTOR);
                    let seed = cfg.seed ^ version;
                    if let Some(stop) = failures.on_failed_update(
                        &mut ppo, &norm, &g.batches, &update, &live_now, seed, e,
                    )? {
                        // The model is the one before the failures: keep it, then stop.
                        save(&ppo, &norm, iteration)?;
                        return Err(LearnerError::InvalidInput(format!(
                            "{stop}; checkpoint {iteration} written"
                        )));
                    }
                    next_attempt = update.attempt + 1;
                    continue;
                }
            };
        failures.failed_updates = 0;
        next_attempt = 0;
        gather.mark_used(&g.batches);
        let learn_time_s = t1.elapsed().as_secs_f64();

        // Record: metrics.jsonl, telemetry, checkpoint.
        iteration += 1;
        let m = IterationMetrics::new(Measured {
            version,
            gathered: &g,
            env_steps,
            stats: &stats,
            curriculum: cstate.as_ref(),
            wrench_dim: cfg.dims.wrench_dim,
            learn_time_s,
            dropped: gather.dropped,
            rejected: t.rollouts.rejected(),
            quarantined: failures.quarantine.active(iteration),
            wall_time_s: wall(started),
            timing: IterationTiming {
                iteration_s: it_start.elapsed().as_secs_f64(),
                publish_s,
                first_batch_s: g.first_batch_s,
                slowest_actor_s: g.collect_time_s - g.first_batch_s,
                decode_s: g.decode_s,
                storage_s,
                update: ppo.last_update_times(),
                normalizer_s,
                learn_threads: ppo.threads(),
                actor: mean_times(&g.batches),
            },
        });
        log.write(&m)?;
        let phase = cstate.as_ref().map_or(Phase::JointWrench, |c| c.phase);
        t.publish_stats(&session, &m, &cfg.run, phase, &gather.known_actors)
            .await?;
        on_iteration(&m);
        report.iterations += 1;
        report.last = Some(m);
        if iteration % cfg.checkpoint_every.max(1) == 0 {
            save(&ppo, &norm, iteration)?;
        }
        if phase == Phase::Done && cfg.dims.wrench_dim > 0 && !cfg.fine_tune {
            info!(
                iteration,
                "curriculum done: alpha < epsilon, joint-only policy"
            );
            break;
        }
    }
    save(&ppo, &norm, iteration)?;
    info!(iteration, "learner stopped; checkpoint written");
    Ok(report)
}

/// The model, normaliser, iteration count and training wall time to start from: the run's
/// latest checkpoint when resuming, a fresh model otherwise.
fn start(
    cfg: &LearnerServiceConfig,
    resumed: bool,
) -> crate::Result<(Ppo, ObsNormalizer, u64, f64)> {
    if !resumed {
        let d = cfg.dims;
        let model = ActorCritic::new(
            d.obs_dim,
            d.num_joints,
            d.wrench_dim,
            d.critic_obs_dim,
            &cfg.policy,
            cfg.seed,
        )?;
        return Ok((
            Ppo::new(model, cfg.ppo.clone())?,
            ObsNormalizer::new(d.obs_dim),
            0,
            0.0,
        ));
    }
    let (mut p, n, m) = load_checkpoint(&cfg.run_dir, cfg.ppo.clone(), !cfg.fine_tune)?;
    if m.dims != cfg.dims {
        return Err(LearnerError::InvalidInput(format!(
            "resume: checkpoint dims {:?} differ from this run's {:?}",
            m.dims, cfg.dims
        )));
    }
    info!(
        iteration = m.iteration,
        lr = m.learning_rate,
        "resumed from checkpoint"
    );
    if p.model().max_noise_std() != cfg.policy.max_noise_std {
        info!(
            checkpoint = ?p.model().max_noise_std(),
            config = ?cfg.policy.max_noise_std,
            "policy.max_noise_std: the training config's value replaces the checkpoint's"
        );
        p.model_mut().set_max_noise_std(cfg.policy.max_noise_std)?;
    }
    Ok((p, n, m.iteration, m.wall_time_s))
}

/// The learner's Zenoh endpoints.
struct Topics {
    _alive: warl_bus::zenoh::liveliness::LivelinessToken,
    policy: Latched,
    rollouts: TypedSubscriber<RolloutBatch>,
    curriculum: LatestSubscriber,
    stats_key: String,
    live: LiveSet,
}

impl Topics {
    async fn declare(session: &Session, run: &str) -> crate::Result<Self> {
        let _alive = warl_bus::declare_alive(session, run, ROLE_LEARNER, "0")
            .await
            .map_err(bus)?;
        let policy = Latched::declare(session, key(keys::policy(run))?, Qos::Bulk)
            .await
            .map_err(bus)?;
        let rollouts = TypedSubscriber::<RolloutBatch>::declare(
            session,
            key(keys::rollouts_all(run))?,
            256,
            Limits::default(),
        )
        .await
        .map_err(bus)?;
        let curriculum = warl_bus::subscribe_with_latest(
            session,
            key(keys::curriculum_state(run))?,
            8,
            Duration::from_secs(2),
        )
        .await
        .map_err(bus)?;
        let stats_key = key(keys::learner_stats(run))?;
        let live = LiveSet::declare(session, run).await.map_err(bus)?;
        Ok(Self {
            _alive,
            policy,
            rollouts,
            curriculum,
            stats_key,
            live,
        })
    }

    /// The newest curriculum state received since the last call, if any (undecodable ones
    /// are skipped: the subscriber counts them).
    fn latest_curriculum(&mut self, cstate: &mut Option<CurriculumState>) {
        while let Some(s) = self.curriculum.try_recv() {
            if let Ok(cs) = CurriculumState::from_json(s.payload().to_bytes()) {
                *cstate = Some(cs);
            }
        }
    }

    /// The iteration's `learner/stats` telemetry (docs/telemetry.md); a message that does not
    /// encode is logged and skipped, a bus failure is an error.
    async fn publish_stats(
        &self,
        session: &Session,
        m: &IterationMetrics,
        run: &str,
        phase: Phase,
        known_actors: &[String],
    ) -> crate::Result<()> {
        match m.learner_stats(run, phase, known_actors.to_vec()).to_json() {
            Ok(j) => warl_bus::publish_telemetry(session, &self.stats_key, j)
                .await
                .map_err(bus),
            Err(e) => {
                warn!(error = %e, "stats not published");
                Ok(())
            }
        }
    }
}

/// The weights message of `version`: the model and the normaliser the actors act with.
fn policy_update(
    ppo: &Ppo,
    norm: &ObsNormalizer,
    version: u64,
    attempt: u32,
) -> crate::Result<PolicyUpdate> {
    Ok(PolicyUpdate {
        version,
        attempt,
        weights: ppo.model().to_safetensors_bytes()?,
        obs_mean: norm.state().mean.iter().map(|x| *x as f32).collect(),
        obs_var: norm.state().var.iter().map(|x| *x as f32).collect(),
        obs_count: norm.count() as f64,
    })
}

/// PPO on one version's batches, then the normaliser update: the stats, the env steps, and the
/// seconds spent building the storage and updating the normaliser. Batches pass the decoders'
/// checks, yet an iteration's rollouts can still be unusable (too few samples for the
/// minibatches, values so large that GAE or the gradient overflows): the error is returned,
/// and the caller undoes the update.
fn learn(
    ppo: &mut Ppo,
    norm: &mut ObsNormalizer,
    batches: &[RolloutBatch],
    rng: &mut ChaCha8Rng,
) -> crate::Result<(UpdateStats, u64, f64, f64)> {
    tokio::task::block_in_place(|| {
        let t_storage = Instant::now();
        let storage = storage_from_batches(batches, ppo.model(), norm)?;
        let storage_s = t_storage.elapsed().as_secs_f64();
        let n = storage.num_steps * storage.num_envs;
        let stats = ppo.update(&storage, rng)?;
        let t_norm = Instant::now();
        for b in batches {
            norm.update(&b.obs, (b.num_steps * b.num_envs) as usize)?;
        }
        Ok((stats, n as u64, storage_s, t_norm.elapsed().as_secs_f64()))
    })
}

/// Consecutive failed updates no single actor explains after which the learner gives up (with
/// a checkpoint of the model before them): one unusable iteration is collected again, and an
/// actor whose batch alone fails the update is quarantined instead ([`crate::quarantine`]);
/// a model that keeps diverging (or a lone actor that keeps sending unusable batches) stops
/// the run, with the actors of each failed iteration named in the warnings.
pub(crate) const MAX_FAILED_UPDATES: u32 = 3;

/// The actors whose batch alone fails the update (each tried on the current weights and
/// undone after; [`crate::quarantine::culprits`] decides).
fn culprits_of(
    ppo: &mut Ppo,
    norm: &ObsNormalizer,
    batches: &[RolloutBatch],
    weights: &[u8],
    seed: u64,
) -> crate::Result<Vec<String>> {
    let mut alone = Vec::with_capacity(batches.len());
    for b in batches {
        let point = ppo.undo_point();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let r = storage_from_batches(std::slice::from_ref(b), ppo.model(), norm)
            .and_then(|s| ppo.update(&s, &mut rng));
        ppo.undo(point, weights)?;
        alone.push(r.is_err());
    }
    let ids: Vec<String> = batches.iter().map(|b| b.actor_id.clone()).collect();
    Ok(crate::quarantine::culprits(&ids, |i| alone[i]))
}

/// What the learner does about updates that fail (already undone): quarantine the actors
/// whose batch alone fails it, or count the failure, and stop after [`MAX_FAILED_UPDATES`] in a
/// row or once every live actor is quarantined.
#[derive(Default)]
struct Failures {
    /// Consecutive iterations whose update failed and was undone.
    failed_updates: u32,
    quarantine: Quarantine,
}

impl Failures {
    /// None: collect the version again. Some: stop the run, for the reason given.
    #[allow(clippy::too_many_arguments)]
    fn on_failed_update(
        &mut self,
        ppo: &mut Ppo,
        norm: &ObsNormalizer,
        batches: &[RolloutBatch],
        update: &PolicyUpdate,
        live_actors: &[String],
        seed: u64,
        e: LearnerError,
    ) -> crate::Result<Option<String>> {
        let (version, iteration) = (update.version, update.version);
        // Whose rollouts are unusable? Each batch alone, on a copy that is undone.
        let culprits = if batches.len() > 1 {
            tokio::task::block_in_place(|| culprits_of(ppo, norm, batches, &update.weights, seed))?
        } else {
            Vec::new()
        };
        if !culprits.is_empty() {
            for a in &culprits {
                let until = self.quarantine.add(a, iteration);
                warn!(actor = %a, version, until_iteration = until, error = %e, "quarantined: this actor's rollouts alone make the update fail; its batches are dropped until then");
            }
            if !live_actors.is_empty()
                && live_actors
                    .iter()
                    .all(|a| self.quarantine.holds(a, iteration))
            {
                return Ok(Some(format!(
                    "every live actor is quarantined ({}): no healthy actor left",
                    self.quarantine.active(iteration).join(", ")
                )));
            }
            return Ok(None);
        }
        self.failed_updates += 1;
        let actors: Vec<&str> = batches.iter().map(|b| b.actor_id.as_str()).collect();
        let failed_updates = self.failed_updates;
        warn!(version, error = %e, ?actors, failed_updates, "update failed on this iteration's rollouts: undone, collecting the version again");
        if failed_updates >= MAX_FAILED_UPDATES {
            return Ok(Some(format!(
                "{failed_updates} updates in a row failed (last: {e})"
            )));
        }
        Ok(None)
    }
}
