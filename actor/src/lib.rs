//! warl-actor: a shard of robots simulated in rapier, acting with the latest policy and
//! streaming rollouts to the learner over Zenoh.
//!
//! One iteration (paper Sec. IV-D: 48 policy steps per robot):
//! 1. wait for a policy version newer than the last one used (a ring channel of one: only
//!    the newest weights matter), and for the curriculum state that applies to it;
//! 2. set the wrench source from the curriculum phase (Algorithm 1): alpha * pi_w in the
//!    Joint+Wrench phase, sigma * W_saved(t) in the Joint-only adaptation phase, none once
//!    the curriculum is done or in the baseline;
//! 3. collect 48 steps with batched candle inference on the normalised observations;
//! 4. publish one [`RolloutBatch`] (raw observations; the learner owns normalisation) and
//!    one [`EpisodeBatch`] (episode reports and the wrench sequences of successful
//!    Joint+Wrench episodes, for the curriculum's saved wrench).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tracing::{debug, info, warn};
use warl_bus::zenoh::Session;
use warl_bus::{Qos, ROLE_ACTOR};
use warl_policy::{ActorCritic, NormalizerState, ObsNormalizer};
use warl_proto::{
    keys, CollectTimes, CurriculumState, EpisodeBatch, EpisodeReport, Limits, Phase, PolicyUpdate,
    RolloutBatch, SavedWrench, WrenchSequence,
};
use warl_sim::{EnvConfig, ReplayFeedback, VecEnv, WrenchSource, WRENCH_ACTION_DIM};

// The simulator's wrench action and the wire's are the same 7 numbers (eq. 5).
const _: () = assert!(WRENCH_ACTION_DIM == warl_proto::WRENCH_DIM as usize);

#[derive(Debug, thiserror::Error)]
pub enum ActorError {
    #[error("sim: {0}")]
    Sim(#[from] warl_sim::SimError),
    #[error("bus: {0}")]
    Bus(#[from] warl_bus::BusError),
    #[error("proto: {0}")]
    Proto(#[from] warl_proto::ProtoError),
    #[error("policy: {0}")]
    Policy(#[from] warl_policy::PolicyError),
    #[error("policy version {version}: {reason}")]
    BadPolicy { version: u64, reason: String },
}

pub type Result<T> = std::result::Result<T, ActorError>;

/// No policy to act on for this long: ask the learner's latched copy again. A learner whose
/// link to the router drops for a moment (a TLS client reconnecting) loses what it published
/// meanwhile; without asking, learner and actor would wait for each other until the learner's
/// `republish_after` (minutes). Asking again returns a version already used when the learner
/// is merely busy learning, and that one is ignored.
pub const POLICY_REFETCH_AFTER: Duration = Duration::from_secs(5);

/// What an actor needs besides its Zenoh session.
#[derive(Debug, Clone)]
pub struct ActorConfig {
    pub run: String,
    pub id: String,
    pub env: EnvConfig,
    pub envs: usize,
    pub threads: usize,
    pub seed: u64,
    /// Policy steps per iteration (paper: 48).
    pub steps_per_iteration: usize,
    /// Whether the action space holds the wrench (false for the joint-only baseline).
    pub wrench_actions: bool,
    /// The no-wrench penalty (off in the "w/o wrench reward" ablation).
    pub wrench_penalty: bool,
    /// How long to wait for the curriculum state of a new policy version before acting on
    /// the latest one known.
    pub curriculum_wait: Duration,
    /// Stop after this many iterations (None: until shutdown).
    pub max_iterations: Option<u64>,
    /// Test only (`warl actor --test-scale-rewards`): multiply every reward sent by this
    /// factor, a misbehaving host whose batches are finite but absurd. None in real runs.
    pub test_scale_rewards: Option<f32>,
}

/// Totals of one actor run.
#[derive(Debug, Clone, Default)]
pub struct ActorReport {
    pub iterations: u64,
    pub env_steps: u64,
    pub episodes: u64,
    pub rejected_messages: u64,
}

/// The wrench source for a curriculum state (Algorithm 1).
pub fn wrench_source(
    state: Option<&CurriculumState>,
    saved: &Arc<Vec<[f32; 6]>>,
    wrench_actions: bool,
) -> WrenchSource {
    match state {
        _ if !wrench_actions => WrenchSource::None,
        // Before the curriculum speaks, Algorithm 1 starts in Joint+Wrench with alpha = 1.
        None => WrenchSource::Policy { alpha: 1.0 },
        Some(s) => match s.phase {
            Phase::JointWrench => WrenchSource::Policy { alpha: s.alpha },
            Phase::Adaptation => WrenchSource::Replay {
                scale: s.replay_scale,
                saved: saved.clone(),
                feedback: (s.replay_feedback > 0.0).then_some(ReplayFeedback {
                    share: s.replay_feedback,
                    alpha: s.feedback_alpha,
                }),
            },
            Phase::Done => WrenchSource::None,
        },
    }
}

/// Runs one actor until `shutdown` is set, the session closes, or `max_iterations`.
pub async fn run_actor(
    session: Session,
    cfg: ActorConfig,
    shutdown: Arc<AtomicBool>,
) -> Result<ActorReport> {
    let limits = Limits::default();
    let _token = warl_bus::declare_alive(&session, &cfg.run, ROLE_ACTOR, &cfg.id).await?;
    let mut policy_sub = warl_bus::subscribe_with_latest(
        &session,
        keys::policy(&cfg.run)?,
        1,
        Duration::from_secs(2),
    )
    .await?;
    let mut state_sub = warl_bus::subscribe_with_latest(
        &session,
        keys::curriculum_state(&cfg.run)?,
        4,
        Duration::from_secs(2),
    )
    .await?;
    let mut wrench_sub = warl_bus::subscribe_with_latest(
        &session,
        keys::curriculum_wrench(&cfg.run)?,
        1,
        Duration::from_secs(2),
    )
    .await?;
    let rollout_key = keys::rollouts(&cfg.run, &cfg.id)?;
    let episode_key = keys::episodes(&cfg.run, &cfg.id)?;
    // A learner that restarts (resume) republishes the version whose rollouts it lost:
    // forget the last version used whenever the learner leaves.
    let live = warl_bus::LiveSet::declare(&session, &cfg.run).await?;
    let rollout_pub = warl_bus::declare_publisher(&session, rollout_key.clone(), Qos::Bulk).await?;
    let episode_pub = warl_bus::declare_publisher(&session, episode_key.clone(), Qos::Bulk).await?;

    let mut env = tokio::task::block_in_place(|| {
        VecEnv::new(
            cfg.env.clone(),
            cfg.envs,
            cfg.threads,
            cfg.seed,
            cfg.wrench_actions,
        )
    })?;
    env.set_wrench_penalty(cfg.wrench_penalty);
    env.stagger_episodes();
    let task_name = env.spec.cfg.task.name.clone();
    info!(actor = %cfg.id, envs = cfg.envs, obs_dim = env.obs_dim(), "actor ready");

    let mut report = ActorReport::default();
    // (version, attempt) of the last policy acted on.
    let mut last_version: Option<(u64, u32)> = None;
    let mut state: Option<CurriculumState> = None;
    let mut saved: Arc<Vec<[f32; 6]>> = Arc::new(Vec::new());
    let mut saved_version = 0u64;
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0xA5A5_5A5A);
    // A learner that left (and came back) restarts its versions from its checkpoint: the
    // version it publishes next is acted on even though it is older than ours.
    let mut learner_departures = live.departures(warl_bus::ROLE_LEARNER);
    let mut learner_was_gone = false;
    // When the previous batch went out, and how long encoding and publishing it took.
    let (mut published_at, mut publish_prev_s) = (Instant::now(), 0.0f32);
    // When a policy was last acted on or asked for (see POLICY_REFETCH_AFTER).
    let mut policy_asked_at = Instant::now();

    while !shutdown.load(Ordering::Relaxed) {
        if cfg.max_iterations.is_some_and(|m| report.iterations >= m) {
            break;
        }
        if live.live(warl_bus::ROLE_LEARNER).is_empty() {
            learner_was_gone = true;
        }
        // 1. The newest policy (ignore anything not newer than what we used).
        if policy_asked_at.elapsed() >= POLICY_REFETCH_AFTER {
            policy_asked_at = Instant::now();
            match policy_sub.refetch(&session, Duration::from_secs(2)).await {
                Ok(got) => debug!(actor = %cfg.id, got, "asked for the latest policy again"),
                Err(e) => warn!(actor = %cfg.id, error = %e, "asking for the latest policy failed"),
            }
        }
        let update = tokio::select! {
            s = policy_sub.recv() => match s { Some(s) => s, None => break },
            _ = tokio::time::sleep(Duration::from_millis(50)) => continue,
        };
        let (received_at, policy_wait_s) = (Instant::now(), published_at.elapsed().as_secs_f32());
        let bytes = update.payload().to_bytes();
        let up = match PolicyUpdate::decode(&bytes, &limits) {
            Ok(u) => u,
            Err(e) => {
                report.rejected_messages += 1;
                warn!(actor = %cfg.id, error = %e, "rejected policy update");
                continue;
            }
        };
        let departures = live.departures(warl_bus::ROLE_LEARNER);
        if (learner_was_gone || departures != learner_departures)
            && !live.live(warl_bus::ROLE_LEARNER).is_empty()
        {
            learner_was_gone = false;
            learner_departures = departures;
            if last_version.take().is_some() {
                info!(actor = %cfg.id, "learner restarted: acting on the version it publishes");
            }
        }
        if !acts_on(last_version, up.version, up.attempt) {
            continue;
        }
        policy_asked_at = Instant::now();
        let version = up.version;
        let (m, n) = match load_policy(&up, &env) {
            Ok(x) => x,
            Err(e) => {
                report.rejected_messages += 1;
                warn!(actor = %cfg.id, version, error = %e, "rejected policy update");
                continue;
            }
        };
        let policy_load_s = received_at.elapsed().as_secs_f32();
        // 2. The curriculum state for this version (published right after the learner's
        //    stats for the previous one); act on the latest known one after a grace period.
        let waiting_since = Instant::now();
        let deadline = tokio::time::Instant::now() + cfg.curriculum_wait;
        loop {
            while let Some(s) = state_sub.try_recv() {
                match CurriculumState::from_json(s.payload().to_bytes()) {
                    Ok(cs) if state.as_ref().is_none_or(|o| cs.iteration >= o.iteration) => {
                        state = Some(cs)
                    }
                    Ok(_) => {}
                    Err(e) => {
                        report.rejected_messages += 1;
                        warn!(actor = %cfg.id, error = %e, "rejected curriculum state");
                    }
                }
            }
            if state.as_ref().is_some_and(|s| s.iteration >= version)
                || tokio::time::Instant::now() >= deadline
            {
                break;
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        while let Some(s) = wrench_sub.try_recv() {
            match SavedWrench::decode(&s.payload().to_bytes(), &limits) {
                Ok(w) if w.version >= saved_version => {
                    saved_version = w.version;
                    saved = Arc::new(w.steps);
                }
                Ok(_) => {}
                Err(e) => {
                    report.rejected_messages += 1;
                    warn!(actor = %cfg.id, error = %e, "rejected saved wrench");
                }
            }
        }
        let curriculum_wait_s = waiting_since.elapsed().as_secs_f32();
        let source = wrench_source(state.as_ref(), &saved, cfg.wrench_actions);
        env.set_wrench_source(source);
        env.set_iteration(version);

        // 3. Collect.
        // Simulation and inference are CPU-bound: keep them off the async workers, and keep
        // the policy's matrix products on this thread (actors sharing rayon's global pool
        // wait on each other).
        let (mut batch, episodes) = tokio::task::block_in_place(|| {
            warl_policy::single_threaded(|| {
                collect(
                    &mut env,
                    &m,
                    &n,
                    cfg.steps_per_iteration,
                    &mut rng,
                    version,
                    &cfg.id,
                    &task_name,
                )
            })
        })?;
        if let Some(k) = cfg.test_scale_rewards {
            batch.rewards.iter_mut().for_each(|r| *r *= k);
        }
        last_version = Some((version, up.attempt));
        batch.times.policy_wait_s = policy_wait_s;
        batch.times.policy_load_s = policy_load_s;
        batch.times.curriculum_wait_s = curriculum_wait_s;
        batch.times.publish_prev_s = publish_prev_s;

        // 4. Publish.
        let publish_start = Instant::now();
        report.env_steps += (batch.num_steps * batch.num_envs) as u64;
        report.episodes += episodes.episodes.len() as u64;
        warl_bus::publish(&rollout_pub, batch.encode()).await?;
        warl_bus::publish(&episode_pub, episodes.encode()).await?;
        (published_at, publish_prev_s) = (Instant::now(), publish_start.elapsed().as_secs_f32());
        report.iterations += 1;
    }
    info!(actor = %cfg.id, iterations = report.iterations, "actor stopping");
    Ok(report)
}

/// Whether a policy update is acted on, given the (version, attempt) used last: a newer
/// version, or the same version republished (a higher attempt: the learner got no batch of
/// it, so ours was lost or never made). A duplicate or an older version is ignored.
pub fn acts_on(last: Option<(u64, u32)>, version: u64, attempt: u32) -> bool {
    match last {
        None => true,
        Some((v, a)) => version > v || (version == v && attempt > a),
    }
}

fn load_policy(up: &PolicyUpdate, env: &VecEnv) -> Result<(ActorCritic, ObsNormalizer)> {
    let m = ActorCritic::from_safetensors_bytes(&up.weights)?;
    let d = m.dims();
    let bad = |reason: String| ActorError::BadPolicy {
        version: up.version,
        reason,
    };
    if d.obs_dim != env.obs_dim() || d.num_joints != env.num_joints() {
        return Err(bad(format!(
            "policy expects obs {} / joints {}, this env has {} / {}",
            d.obs_dim,
            d.num_joints,
            env.obs_dim(),
            env.num_joints()
        )));
    }
    // `collect` feeds the critic the policy's own observation and samples a wrench when
    // the env takes one: a policy built otherwise would fail mid-collection (ending the
    // actor) or fill batches the learner rejects.
    if d.critic_obs_dim != d.obs_dim {
        return Err(bad(format!(
            "policy's critic reads {} dims, actors feed it the {}-dim observation",
            d.critic_obs_dim, d.obs_dim
        )));
    }
    let env_wrench = env.action_dim() - env.num_joints();
    if d.wrench_dim != env_wrench {
        return Err(bad(format!(
            "policy has a {}-dim wrench head, this env takes {env_wrench} wrench actions",
            d.wrench_dim
        )));
    }
    if up.obs_mean.len() != d.obs_dim || up.obs_var.len() != d.obs_dim {
        return Err(bad(format!(
            "normaliser has {} entries, obs_dim is {}",
            up.obs_mean.len(),
            d.obs_dim
        )));
    }
    let n = ObsNormalizer::from_state(NormalizerState {
        mean: up.obs_mean.iter().map(|x| *x as f64).collect(),
        var: up.obs_var.iter().map(|x| *x as f64).collect(),
        count: up.obs_count as u64,
        eps: warl_policy::normalizer::DEFAULT_EPS,
        clip: warl_policy::normalizer::DEFAULT_CLIP,
        until: None,
    })?;
    Ok((m, n))
}

/// Collects `steps` policy steps from every env of the shard.
#[allow(clippy::too_many_arguments)]
pub fn collect(
    env: &mut VecEnv,
    model: &ActorCritic,
    norm: &ObsNormalizer,
    steps: usize,
    rng: &mut ChaCha8Rng,
    version: u64,
    actor_id: &str,
    task: &str,
) -> Result<(RolloutBatch, EpisodeBatch)> {
    let n = env.num_envs();
    let od = env.obs_dim();
    let nj = env.num_joints();
    let wrench_dim = if env.action_dim() > nj {
        WRENCH_ACTION_DIM
    } else {
        0
    };
    let sample_wrench =
        matches!(env.wrench_source(), WrenchSource::Policy { .. }) && wrench_dim > 0;
    // The frozen pi_w's share of the replay acts with its mean; it is not trained, so its
    // actions stay out of the batch and the log-probabilities.
    let feedback = wrench_dim > 0
        && matches!(env.wrench_source(), WrenchSource::Replay { feedback: Some(f), .. } if f.share > 0.0);
    let ad = env.action_dim();
    let tn = steps * n;
    let mut b = RolloutBatch {
        actor_id: actor_id.to_string(),
        policy_version: version,
        num_steps: steps as u32,
        num_envs: n as u32,
        obs_dim: od as u32,
        num_joints: nj as u32,
        wrench_dim: if sample_wrench { wrench_dim as u32 } else { 0 },
        wrench_active: sample_wrench,
        obs: Vec::with_capacity(tn * od),
        joint_actions: Vec::with_capacity(tn * nj),
        wrench_actions: Vec::with_capacity(if sample_wrench { tn * wrench_dim } else { 0 }),
        joint_mean: Vec::with_capacity(tn * nj),
        wrench_mean: Vec::with_capacity(if sample_wrench { tn * wrench_dim } else { 0 }),
        log_probs: Vec::with_capacity(tn),
        values: Vec::with_capacity(tn),
        rewards: Vec::with_capacity(tn),
        dones: Vec::with_capacity(tn),
        timeouts: Vec::with_capacity(tn),
        bootstrap_values: Vec::with_capacity(tn),
        last_values: Vec::new(),
        reward_terms: Vec::new(),
        episodes: Vec::new(),
        non_finite_resets: 0,
        times: Default::default(),
    };
    let names = env.term_names();
    let mut term_sums = vec![0.0f64; names.len()];
    let mut eb = EpisodeBatch {
        actor_id: actor_id.to_string(),
        policy_version: version,
        episodes: Vec::new(),
        wrench_sequences: Vec::new(),
    };
    let mut actions = vec![0.0f32; n * ad];
    let mut normed = vec![0.0f32; n * od];
    let started = Instant::now();
    env.take_times();
    let (mut forward, mut stepping) = (Duration::ZERO, Duration::ZERO);
    for _ in 0..steps {
        let raw = env.observations();
        b.obs.extend_from_slice(raw);
        let t_forward = Instant::now();
        normed.copy_from_slice(raw);
        norm.normalize(&mut normed)?;
        let act = model.act(&normed, n, rng, sample_wrench)?;
        let frozen_wrench = if feedback {
            Some(model.wrench_mean(&normed, n)?)
        } else {
            None
        };
        forward += t_forward.elapsed();
        env.pack_actions(
            &act.joint_actions,
            act.wrench_actions.as_deref().or(frozen_wrench.as_deref()),
            &mut actions,
        );
        b.joint_actions.extend_from_slice(&act.joint_actions);
        b.joint_mean.extend_from_slice(&act.joint_mean);
        if let (Some(w), Some(m)) = (&act.wrench_actions, &act.wrench_mean) {
            b.wrench_actions.extend_from_slice(w);
            b.wrench_mean.extend_from_slice(m);
        }
        b.log_probs.extend_from_slice(&act.log_probs);
        b.values.extend_from_slice(&act.values);
        let t_step = Instant::now();
        let out = env.step(&actions)?;
        stepping += t_step.elapsed();
        b.rewards.extend_from_slice(&out.rewards);
        b.dones.extend(out.terminated.iter().map(|d| *d as u8));
        b.timeouts.extend(out.truncated.iter().map(|d| *d as u8));
        b.non_finite_resets += out.non_finite_resets;
        for (k, s) in term_sums.iter_mut().enumerate() {
            *s += out
                .terms
                .iter()
                .skip(k)
                .step_by(names.len())
                .map(|x| *x as f64)
                .sum::<f64>();
        }
        // Time-outs bootstrap from the critic's value of the true final observation.
        let mut boot = vec![0.0f32; n];
        let idx: Vec<usize> = (0..n).filter(|i| out.truncated[*i]).collect();
        if !idx.is_empty() {
            let t_values = Instant::now();
            let mut fo = Vec::with_capacity(idx.len() * od);
            for &i in &idx {
                fo.extend_from_slice(&out.final_obs[i * od..(i + 1) * od]);
            }
            norm.normalize(&mut fo)?;
            let v = model.values(&fo, idx.len())?;
            forward += t_values.elapsed();
            for (k, &i) in idx.iter().enumerate() {
                boot[i] = v[k];
            }
        }
        b.bootstrap_values.extend_from_slice(&boot);
        for e in &out.episodes {
            let rep = wire_report(e, task);
            if let (true, Some(w)) = (e.success, &e.wrench) {
                eb.wrench_sequences.push(WrenchSequence {
                    env: e.env,
                    steps: w.clone(),
                });
            }
            b.episodes.push(rep.clone());
            eb.episodes.push(rep);
        }
    }
    let t_values = Instant::now();
    normed.copy_from_slice(env.observations());
    norm.normalize(&mut normed)?;
    b.last_values = model.values(&normed, n)?;
    forward += t_values.elapsed();
    let (physics_s, task_s) = env.take_times();
    b.times = CollectTimes {
        env_step_s: stepping.as_secs_f32(),
        physics_s: physics_s as f32,
        task_s: task_s as f32,
        policy_forward_s: forward.as_secs_f32(),
        collect_s: started.elapsed().as_secs_f32(),
        ..CollectTimes::default()
    };
    b.reward_terms = names
        .iter()
        .zip(term_sums)
        .map(|(k, v)| (k.to_string(), v as f32))
        .collect();
    Ok((b, eb))
}

/// The one conversion from the simulator's record of an episode (with the physics figures
/// that `warl eval` reports and the applied wrench) to the wire report the curriculum and
/// the learner receive (the outcome only, with the task's name; its wrench travels as a
/// [`WrenchSequence`]).
fn wire_report(e: &warl_sim::EpisodeReport, task: &str) -> EpisodeReport {
    EpisodeReport {
        env: e.env,
        task: task.to_string(),
        success: e.success,
        length: e.length,
        stay_in_place: e.stay_in_place,
        terminated: e.terminated,
        non_finite: e.non_finite,
        ret: e.ret,
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::{acts_on, load_policy, wrench_source};
    use warl_policy::{ActorCritic, PolicyConfig};
    use warl_proto::{CurriculumState, Phase, PolicyUpdate};
    use warl_sim::{EnvConfig, VecEnv, WrenchSource};

    #[test]
    fn each_phase_applies_its_wrench_alpha_pi_w_sigma_w_saved_or_none() {
        let state = |phase, alpha, replay_scale| CurriculumState {
            run: "r".into(),
            cycle: 1,
            phase,
            alpha,
            zeta: 0.5,
            delta_zeta: 0.0,
            iteration: 9,
            phase_iterations: 2,
            episodes_in_phase: 40,
            saved_wrench_version: 1,
            saved_wrench_len: 2,
            cap_fired: false,
            mode: "warl".into(),
            replay_scale,
            replay_feedback: 0.0,
            feedback_alpha: 0.8,
        };
        let saved = Arc::new(vec![[1.0f32; 6]; 2]);
        let src = |s: Option<&CurriculumState>, w: bool| wrench_source(s, &saved, w);
        // Algorithm 1 starts in Joint+Wrench at alpha 1, before the curriculum speaks.
        assert!(matches!(src(None, true), WrenchSource::Policy { alpha } if alpha == 1.0));
        let jw = state(Phase::JointWrench, 0.64, 1.0);
        assert!(matches!(src(Some(&jw), true), WrenchSource::Policy { alpha } if alpha == 0.64));
        let ad = state(Phase::Adaptation, 0.64, 0.8);
        match src(Some(&ad), true) {
            WrenchSource::Replay {
                scale,
                saved: s,
                feedback: None,
            } => {
                assert_eq!(scale, 0.8);
                assert!(Arc::ptr_eq(&s, &saved), "replays the published W_saved");
            }
            other => panic!("adaptation replays, got {other:?}"),
        }
        // With replay_feedback the frozen pi_w's share and alpha come from the state.
        let fb = CurriculumState {
            replay_feedback: 0.25,
            ..ad.clone()
        };
        match src(Some(&fb), true) {
            WrenchSource::Replay {
                scale,
                feedback: Some(f),
                ..
            } => assert_eq!((scale, f.share, f.alpha), (0.8, 0.25, 0.8)),
            other => panic!("adaptation replays with feedback, got {other:?}"),
        }
        let done = state(Phase::Done, 0.005, 0.0);
        assert!(matches!(src(Some(&done), true), WrenchSource::None));
        // A policy without wrench actions (the joint-only baseline) never gets one.
        assert!(matches!(src(Some(&jw), false), WrenchSource::None));
        assert!(matches!(src(None, false), WrenchSource::None));
    }

    #[test]
    fn policies_that_collect_could_not_run_are_rejected_up_front() {
        let env = VecEnv::new(EnvConfig::load("go2", "reach").unwrap(), 1, 1, 0, true).unwrap();
        let (od, nj) = (env.obs_dim(), env.num_joints());
        let p = PolicyConfig {
            actor_hidden: vec![8],
            critic_hidden: vec![8],
            init_noise_std: 1.0,
            max_noise_std: None,
        };
        let update = |m: ActorCritic| PolicyUpdate {
            version: 3,
            attempt: 0,
            weights: m.to_safetensors_bytes().unwrap(),
            obs_mean: vec![0.0; od],
            obs_var: vec![1.0; od],
            obs_count: 1.0,
        };
        let ok = ActorCritic::new(od, nj, 7, od, &p, 0).unwrap();
        assert!(load_policy(&update(ok), &env).is_ok());
        let privileged_critic = ActorCritic::new(od, nj, 7, od + 5, &p, 0).unwrap();
        let e = load_policy(&update(privileged_critic), &env).unwrap_err();
        assert!(e.to_string().contains("critic reads"), "{e}");
        let joint_only = ActorCritic::new(od, nj, 0, od, &p, 0).unwrap();
        let e = load_policy(&update(joint_only), &env).unwrap_err();
        assert!(e.to_string().contains("wrench head"), "{e}");
    }

    #[test]
    fn acts_on_new_versions_and_republished_attempts_only() {
        assert!(acts_on(None, 0, 0));
        assert!(acts_on(Some((3, 0)), 4, 0));
        assert!(
            !acts_on(Some((3, 0)), 3, 0),
            "a duplicate of the version used"
        );
        assert!(
            !acts_on(Some((3, 1)), 2, 5),
            "an older version, whatever its attempt"
        );
        assert!(
            acts_on(Some((3, 0)), 3, 1),
            "the learner republished: our batch was lost"
        );
        assert!(!acts_on(Some((3, 2)), 3, 1));
    }
}
