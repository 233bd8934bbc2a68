//! The curriculum service over real Zenoh: episode reports and learner stats in, the
//! published state and saved wrench out, including for a subscriber that joins late.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use warl_bus::BusConfig;
use warl_curriculum::service::{run_curriculum, CurriculumServiceConfig};
use warl_curriculum::CurriculumConfig;
use warl_proto::{
    keys, CurriculumState, EpisodeBatch, EpisodeReport, LearnerStats, Limits, Phase, SavedWrench,
    SavedWrenchJson, WrenchSequence,
};

fn stats(iteration: u64) -> LearnerStats {
    LearnerStats {
        run: "t".into(),
        iteration,
        policy_version: iteration,
        mean_reward: 0.0,
        episodes: 1,
        success_rate: Some(1.0),
        alpha: 1.0,
        phase: Phase::JointWrench,
        policy_loss: 0.0,
        value_loss: 0.0,
        entropy: 0.0,
        kl: 0.0,
        learning_rate: 1e-3,
        collect_steps_per_s: 1.0,
        learn_time_s: 0.0,
        collect_time_s: 0.0,
        policy_lag_max: 0,
        dropped_batches: 0,
        rejected_messages: 0,
        live_actors: vec![],
        quarantined_actors: vec![],
        reward_terms: Default::default(),
    }
}

fn episodes(version: u64, n: u32, wrench: f32) -> EpisodeBatch {
    EpisodeBatch {
        actor_id: "a0".into(),
        policy_version: version,
        episodes: (0..n)
            .map(|env| EpisodeReport {
                env,
                task: "reach".into(),
                success: true,
                length: 10,
                stay_in_place: false,
                terminated: false,
                non_finite: false,
                ret: 1.0,
            })
            .collect(),
        wrench_sequences: (0..n)
            .map(|env| WrenchSequence {
                env,
                steps: vec![[wrench * (env + 1) as f32, 0.0, 0.0, 0.0, 0.0, 0.0]; 10],
            })
            .collect(),
    }
}

async fn latest_state(s: &warl_bus::zenoh::Session) -> Option<CurriculumState> {
    let x = warl_bus::fetch_latest(
        s,
        &keys::curriculum_state("t").unwrap(),
        Duration::from_secs(2),
    )
    .await
    .ok()??;
    CurriculumState::from_json(x.payload().to_bytes()).ok()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn service_switches_phase_and_publishes_state_and_saved_wrench() {
    let router = warl_bus::router(&["tcp/127.0.0.1:0".to_string()])
        .await
        .unwrap();
    let ep = warl_bus::locators(&router).await[0].clone();
    let bus = BusConfig::client([ep]);
    let dir = tempfile::tempdir().unwrap();
    let config = CurriculumConfig {
        n_succ: 4,
        min_phase_episodes: 4,
        // Per-episode delta: a zeta pinned at 1.0 changes by 0 and passes at once.
        delta: 1e-3,
        ..CurriculumConfig::default()
    };
    let stop = Arc::new(AtomicBool::new(false));
    let cfg = CurriculumServiceConfig {
        run: "t".into(),
        run_dir: dir.path().to_path_buf(),
        config,
        resume: false,
    };
    let svc = tokio::spawn(run_curriculum(
        warl_bus::open(&bus).await.unwrap(),
        cfg.clone(),
        stop.clone(),
    ));

    let client = warl_bus::open(&bus).await.unwrap();
    let mut st = None;
    for _ in 0..50 {
        st = latest_state(&client).await;
        if st.is_some() {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let st = st.expect("initial state is latched");
    assert_eq!(
        (st.phase, st.alpha, st.iteration),
        (Phase::JointWrench, 1.0, 0)
    );

    let ekey = keys::episodes("t", "a0").unwrap();
    let skey = keys::learner_stats("t").unwrap();
    // Iteration 0: 4 successful episodes (the first zeta of a phase has no delta yet).
    warl_bus::publish_bulk(&client, &ekey, episodes(0, 4, 10.0).encode())
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    warl_bus::publish_telemetry(&client, &skey, stats(0).to_json().unwrap())
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    // Iteration 1: 4 more successes; zeta stays 1.0, so the phase converges.
    warl_bus::publish_bulk(&client, &ekey, episodes(1, 4, 10.0).encode())
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    warl_bus::publish_telemetry(&client, &skey, stats(1).to_json().unwrap())
        .await
        .unwrap();

    let mut st = None;
    for _ in 0..50 {
        tokio::time::sleep(Duration::from_millis(100)).await;
        st = latest_state(&client).await.filter(|s| s.iteration == 2);
        if st.is_some() {
            break;
        }
    }
    let st = st.expect("state for version 2");
    assert_eq!(st.phase, Phase::Adaptation, "{st:?}");
    assert!(
        (st.alpha - 0.8).abs() < 1e-6,
        "alpha <- sigma alpha: {st:?}"
    );
    assert!((st.replay_scale - 0.8).abs() < 1e-6);
    assert!(st.saved_wrench_version >= 1, "{st:?}");

    // A late joiner gets the saved wrench: the lower median by norm of the first 4
    // sequences (force 10, 20, 30, 40 N -> index 1: 20 N), as is on the first blend.
    let w = warl_bus::fetch_latest(
        &client,
        &keys::curriculum_wrench("t").unwrap(),
        Duration::from_secs(2),
    )
    .await
    .unwrap()
    .expect("saved wrench latched");
    let w = SavedWrench::decode(&w.payload().to_bytes(), &Limits::default()).unwrap();
    assert_eq!(w.steps.len(), 10);
    assert!((w.steps[0][0] - 20.0).abs() < 1e-4, "{:?}", w.steps[0]);

    // The same W_saved as JSON for clients outside Rust, latched, with alpha and the replay
    // scale of the state it goes with.
    let j = warl_bus::fetch_latest(
        &client,
        &keys::curriculum_wrench_json("t").unwrap(),
        Duration::from_secs(2),
    )
    .await
    .unwrap()
    .expect("JSON wrench latched");
    let text = String::from_utf8(j.payload().to_bytes().to_vec()).unwrap();
    let j = SavedWrenchJson::from_json(&text).unwrap();
    assert_eq!((j.run.as_str(), j.version), ("t", w.version), "{text}");
    assert_eq!(j.steps, w.steps);
    assert!((j.alpha - st.alpha).abs() < 1e-6 && (j.replay_scale - st.replay_scale).abs() < 1e-6);
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    for field in [
        "protocol_version",
        "run",
        "version",
        "alpha",
        "replay_scale",
        "steps",
    ] {
        assert!(v.get(field).is_some(), "{field} missing in {text}");
    }

    // Persistence: the state file restores the same phase and alpha.
    stop.store(true, Ordering::Relaxed);
    svc.await.unwrap().unwrap();
    let restored =
        warl_curriculum::SwitchingCurriculum::load(&dir.path().join("curriculum.json")).unwrap();
    assert_eq!(restored.phase(), warl_curriculum::Phase::Adaptation);
    assert!((restored.alpha() - 0.8).abs() < 1e-9);
}

/// The published state carries `replay_feedback`'s share and pi_w's alpha (the actors build
/// the replay from it): one adaptation iteration into a 2-step ramp, k = 0.9, b = 0.5.
#[test]
fn state_message_carries_the_replay_feedback() {
    use warl_curriculum::{Mode, SwitchingCurriculum};
    let mut cur = SwitchingCurriculum::new(CurriculumConfig {
        mode: Mode::Warl,
        delta: 1.0,
        min_phase_episodes: 0,
        max_phase_iterations: None,
        n_succ: 2,
        replay_ramp_iterations: 2,
        replay_feedback: true,
        ..Default::default()
    })
    .unwrap();
    let w = vec![[2.0f32, 0.0, 0.0, 0.0, 0.0, 0.0]; 3];
    let step = |cur: &mut SwitchingCurriculum, wrench: Option<&[[f32; 6]]>| {
        for _ in 0..10 {
            cur.record_episode(true, wrench).unwrap();
        }
        cur.end_iteration();
    };
    while cur.phase() != Phase::Adaptation {
        step(&mut cur, Some(&w));
    }
    let msg = warl_curriculum::service::state_message("r", &cur, 7);
    assert_eq!(
        (msg.replay_scale, msg.replay_feedback, msg.feedback_alpha),
        (1.0, 1.0, 1.0)
    );
    step(&mut cur, None);
    let msg = warl_curriculum::service::state_message("r", &cur, 8);
    let near = |x: f32, y: f32| (x - y).abs() < 1e-6;
    assert!(
        near(msg.replay_scale, 0.9) && near(msg.replay_feedback, 0.5) && msg.feedback_alpha == 1.0,
        "{msg:?}"
    );
    assert!(CurriculumState::from_json(msg.to_json().unwrap()).is_ok());
}
