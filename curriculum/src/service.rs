//! The curriculum role over Zenoh: consumes episode reports, ends one curriculum iteration
//! per learner iteration (on `learner/stats`), persists its state with the run, and
//! publishes alpha, phase, zeta and W_saved for actors and any telemetry subscriber.
//!
//! Topics (latched, so a late joiner gets the current value on subscribing):
//! - `warl/<run>/curriculum/state`: [`CurriculumState`] JSON; its `iteration` is the policy
//!   version the state applies to;
//! - `warl/<run>/curriculum/wrench`: [`SavedWrench`] (postcard + raw f32).

use std::collections::{BTreeMap, HashMap};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use tracing::{info, warn};
use warl_bus::zenoh::Session;
use warl_bus::{Latched, Qos, TypedSubscriber, ROLE_CURRICULUM};
use warl_proto::{
    keys, CurriculumState, EpisodeBatch, LearnerStats, Limits, SavedWrench, SavedWrenchJson,
};

use crate::{CurriculumConfig, SwitchingCurriculum};

#[derive(Debug, Clone)]
pub struct CurriculumServiceConfig {
    pub run: String,
    pub run_dir: PathBuf,
    pub config: CurriculumConfig,
    /// Restore `curriculum.json` from the run directory if present.
    pub resume: bool,
}

#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    #[error("curriculum: {0}")]
    Curriculum(#[from] crate::CurriculumError),
    #[error("bus: {0}")]
    Bus(#[from] warl_bus::BusError),
    #[error("proto: {0}")]
    Proto(#[from] warl_proto::ProtoError),
}

/// The telemetry message for the curriculum's current state, applying to policy `version`.
pub fn state_message(run: &str, c: &SwitchingCurriculum, version: u64) -> CurriculumState {
    let s = c.summary();
    CurriculumState {
        run: run.to_string(),
        cycle: s.cycle as u32,
        phase: c.phase(),
        alpha: c.alpha() as f32,
        zeta: s.zeta as f32,
        delta_zeta: s.delta_zeta.unwrap_or(0.0) as f32,
        iteration: version,
        phase_iterations: s.phase_iterations,
        episodes_in_phase: s.episodes_in_phase,
        saved_wrench_version: s.saved_wrench_version,
        saved_wrench_len: s.saved_wrench_len as u32,
        cap_fired: s.cap_fired,
        mode: s.mode.to_string(),
        replay_scale: c.replay_scale() as f32,
        replay_feedback: c.replay_feedback() as f32,
        feedback_alpha: c.feedback_alpha() as f32,
    }
}

/// Where a run keeps its curriculum: `<run_dir>/curriculum.json`.
pub fn state_path(run_dir: &std::path::Path) -> std::path::PathBuf {
    run_dir.join("curriculum.json")
}

pub async fn run_curriculum(
    session: Session,
    cfg: CurriculumServiceConfig,
    shutdown: Arc<AtomicBool>,
) -> Result<SwitchingCurriculum, ServiceError> {
    let limits = Limits::default();
    let path = state_path(&cfg.run_dir);
    let mut cur = if cfg.resume && path.exists() {
        let c = SwitchingCurriculum::load(&path)?;
        info!(
            alpha = c.alpha(),
            phase = c.phase().as_str(),
            iteration = c.iteration(),
            "curriculum restored"
        );
        c
    } else {
        SwitchingCurriculum::new(cfg.config.clone())?
    };
    let _ = std::fs::create_dir_all(&cfg.run_dir);
    let _token = warl_bus::declare_alive(&session, &cfg.run, ROLE_CURRICULUM, "0").await?;
    let state_pub =
        Latched::declare(&session, keys::curriculum_state(&cfg.run)?, Qos::Telemetry).await?;
    let wrench_pub =
        Latched::declare(&session, keys::curriculum_wrench(&cfg.run)?, Qos::Bulk).await?;
    // The same W_saved as JSON with alpha and the replay scale, for clients outside Rust.
    let wrench_json_pub = Latched::declare(
        &session,
        keys::curriculum_wrench_json(&cfg.run)?,
        Qos::Telemetry,
    )
    .await?;
    let episodes = TypedSubscriber::<EpisodeBatch>::declare(
        &session,
        keys::episodes_all(&cfg.run)?,
        256,
        limits,
    )
    .await?;
    let stats = TypedSubscriber::<LearnerStats>::declare(
        &session,
        keys::learner_stats(&cfg.run)?,
        64,
        limits,
    )
    .await?;
    // The phase each published policy version was collected under: episodes of an older
    // phase must not count toward the current phase's zeta.
    let mut serial_of: HashMap<u64, u64> = HashMap::new();
    let mut version = cur.iteration();
    serial_of.insert(version, cur.phase_serial());
    let publish_state = |cur: &SwitchingCurriculum, version: u64| -> Result<_, ServiceError> {
        let state = state_message(&cfg.run, cur, version);
        let wrench = SavedWrenchJson {
            run: cfg.run.clone(),
            version: cur.saved_wrench().version,
            alpha: state.alpha,
            replay_scale: state.replay_scale,
            steps: cur.saved_wrench().steps.clone(),
        };
        Ok((state.to_json()?, wrench.to_json()?))
    };
    let (state_json, wrench_json) = publish_state(&cur, version)?;
    state_pub.publish(state_json).await?;
    wrench_json_pub.publish(wrench_json).await?;
    let mut wrench_version = cur.saved_wrench().version;
    wrench_pub
        .publish(
            SavedWrench {
                version: wrench_version,
                steps: cur.saved_wrench().steps.clone(),
            }
            .encode(),
        )
        .await?;
    info!(run = %cfg.run, mode = cur.mode().as_str(), "curriculum service ready");
    while !shutdown.load(Ordering::Relaxed) {
        tokio::select! {
            b = episodes.recv() => {
                let Some(b) = b else { break };
                let b = b.msg;
                let serial = serial_of.get(&b.policy_version).copied().unwrap_or_else(|| cur.phase_serial());
                let seqs: BTreeMap<u32, &Vec<[f32; 6]>> = b.wrench_sequences.iter().map(|s| (s.env, &s.steps)).collect();
                for e in &b.episodes {
                    let w = if e.success { seqs.get(&e.env).map(|v| v.as_slice()) } else { None };
                    if let Err(err) = cur.record_episode_in_phase(serial, e.success, w) {
                        warn!(error = %err, "episode not recorded");
                    }
                }
            }
            s = stats.recv() => {
                let Some(s) = s else { break };
                let v = s.msg.iteration;
                if let Some(t) = cur.end_iteration() {
                    info!(from = t.from.as_str(), to = t.to.as_str(), alpha = t.alpha_after, cycle = t.cycle, iteration = v, reason = ?t.reason, "curriculum phase switch");
                }
                // Saturating: the iteration comes from the network (no overflow panic or wrap).
                version = v.saturating_add(1);
                if let Some(before) = cur.align_iteration(version) {
                    warn!(curriculum = before, learner = version, "iteration count taken from the learner (it resumed from an older checkpoint, or this curriculum missed iterations)");
                }
                serial_of.insert(version, cur.phase_serial());
                serial_of.retain(|k, _| k.saturating_add(16) >= version);
                if let Err(e) = cur.save(&path) {
                    warn!(error = %e, "curriculum state not persisted");
                }
                let (state_json, wrench_json) = publish_state(&cur, version)?;
                state_pub.publish(state_json).await?;
                wrench_json_pub.publish(wrench_json).await?;
                if cur.saved_wrench().version != wrench_version {
                    wrench_version = cur.saved_wrench().version;
                    wrench_pub.publish(SavedWrench { version: wrench_version, steps: cur.saved_wrench().steps.clone() }.encode()).await?;
                    info!(version = wrench_version, len = cur.saved_wrench().steps.len(), "saved wrench updated");
                }
            }
            _ = tokio::time::sleep(Duration::from_millis(200)) => {}
        }
    }
    let _ = cur.save(&path);
    Ok(cur)
}
