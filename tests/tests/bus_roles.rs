//! Every role in one process as tokio tasks, each with its own Zenoh client session of an
//! in-process router on a loopback port (multicast scouting off): curriculum, one actor and
//! the learner run three iterations; telemetry is checked from outside, including a
//! curriculum-state subscriber that joins late.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};

use warl_actor::{run_actor, ActorConfig};
use warl_bus::BusConfig;
use warl_curriculum::service::{run_curriculum, CurriculumServiceConfig};
use warl_curriculum::CurriculumConfig;
use warl_learner::metrics::IterationMetrics;
use warl_learner::service::{run_learner, LearnerServiceConfig};
use warl_learner::PpoConfig;
use warl_policy::PolicyConfig;
use warl_proto::{keys, CurriculumState, LearnerStats, Phase};

const RUN: &str = "busroles";

async fn late_state(bus: &BusConfig) -> CurriculumState {
    let s = warl_bus::open(bus).await.expect("late session");
    let mut sub = warl_bus::subscribe_with_latest(
        &s,
        keys::curriculum_state(RUN).unwrap(),
        4,
        Duration::from_secs(2),
    )
    .await
    .expect("late subscriber");
    let sample = tokio::time::timeout(Duration::from_secs(5), sub.recv())
        .await
        .expect("a late joiner gets the current curriculum state")
        .expect("subscriber open");
    let st = CurriculumState::from_json(sample.payload().to_bytes()).expect("valid state JSON");
    drop(sub);
    let _ = s.close().await;
    st
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn roles_as_tasks_over_a_loopback_router() {
    let t0 = Instant::now();
    let tmp = tempfile::tempdir().unwrap();
    let run_dir = tmp.path().join(RUN);

    let (router, bus) = warl_tests::loopback_router().await;

    // An outside observer of the learner's telemetry, subscribed before the run.
    let observer = warl_bus::open(&bus).await.unwrap();
    let stats_sub = observer
        .declare_subscriber(keys::learner_stats(RUN).unwrap())
        .await
        .unwrap();

    let (env, dims) = warl_tests::go2_reach();
    let stop = Arc::new(AtomicBool::new(false));

    let cur_task = tokio::spawn(run_curriculum(
        warl_bus::open(&bus).await.unwrap(),
        CurriculumServiceConfig {
            run: RUN.into(),
            run_dir: run_dir.clone(),
            config: CurriculumConfig::default(),
            resume: false,
        },
        stop.clone(),
    ));
    let actor_task = tokio::spawn(run_actor(
        warl_bus::open(&bus).await.unwrap(),
        ActorConfig {
            run: RUN.into(),
            id: "a0".into(),
            env,
            envs: 4,
            threads: 1,
            seed: 11,
            steps_per_iteration: 48,
            wrench_actions: true,
            wrench_penalty: true,
            curriculum_wait: Duration::from_secs(2),
            max_iterations: None,
            test_scale_rewards: None,
        },
        stop.clone(),
    ));
    let (tx, rx) = mpsc::channel::<IterationMetrics>();
    let learner_task = tokio::spawn(run_learner(
        warl_bus::open(&bus).await.unwrap(),
        LearnerServiceConfig {
            run: RUN.into(),
            run_dir: run_dir.clone(),
            dims,
            policy: PolicyConfig {
                actor_hidden: vec![64, 64],
                critic_hidden: vec![64, 64],
                init_noise_std: 1.0,
                max_noise_std: None,
            },
            ppo: PpoConfig::default(),
            seed: 3,
            max_iterations: 3,
            checkpoint_every: 2,
            retention: Default::default(),
            rollout_timeout: Duration::from_secs(5),
            republish_after: Duration::from_secs(120),
            max_policy_lag: 1,
            resume: false,
            fine_tune: false,
            threads: 2,
        },
        stop.clone(),
        move |m| {
            let _ = tx.send(m.clone());
        },
    ));

    // A late joiner mid-run (after the first iteration) gets the state at once.
    let first = tokio::task::spawn_blocking(move || {
        let m = rx.recv_timeout(Duration::from_secs(40));
        (m, rx)
    })
    .await
    .unwrap();
    let (first, rx) = (first.0.expect("a first iteration within 40 s"), first.1);
    assert_eq!(first.iteration, 0);
    let mid = late_state(&bus).await;
    assert_eq!(mid.run, RUN);
    assert!(mid.iteration <= 3, "{mid:?}");
    // A client publishing garbage on both wrench topics: the actor rejects the binary one
    // (it never reads the JSON one) and goes on collecting.
    for key in [
        keys::curriculum_wrench(RUN).unwrap(),
        keys::curriculum_wrench_json(RUN).unwrap(),
    ] {
        warl_bus::publish_bulk(&observer, &key, b"WRLW garbage".to_vec())
            .await
            .unwrap();
    }

    let report = tokio::time::timeout(Duration::from_secs(40), learner_task)
        .await
        .expect("learner finishes 3 iterations within 40 s")
        .unwrap()
        .expect("learner ok");
    assert_eq!(report.iterations, 3);
    let seen: Vec<u64> = std::iter::once(first.iteration)
        .chain(rx.try_iter().map(|m| m.iteration))
        .collect();
    assert_eq!(seen, [0, 1, 2], "on_iteration saw every iteration");

    // Metrics written: three lines that parse back, from the one actor.
    let text = std::fs::read_to_string(run_dir.join("metrics.jsonl")).unwrap();
    let lines: Vec<IterationMetrics> = text
        .lines()
        .map(|l| serde_json::from_str(l).expect("metrics line parses"))
        .collect();
    assert_eq!(lines.len(), 3);
    for (i, m) in lines.iter().enumerate() {
        assert_eq!(m.iteration, i as u64);
        assert_eq!(m.actors, ["a0"]);
        assert_eq!(m.env_steps, 4 * 48);
        assert!(m.mean_reward.is_finite() && m.learning_rate > 0.0);
        assert!(m.reward_terms.values().all(|v| v.is_finite()) && !m.reward_terms.is_empty());
        assert_eq!(m.dropped_batches, 0);
        assert_eq!(m.rejected_messages, 0);
        // Where the time went: the actor's own account came over the wire, the parts fit
        // inside the wholes they belong to.
        let t = m.timing.as_ref().expect("timing in metrics");
        assert_eq!(t.learn_threads, 2);
        let a = &t.actor;
        assert!(a.physics_s > 0.0 && a.policy_forward_s > 0.0, "{a:?}");
        assert!(
            a.env_step_s <= a.collect_s && a.policy_forward_s <= a.collect_s,
            "{a:?}"
        );
        assert!(t.update.gradients_s > 0.0 && t.update.gae_s > 0.0, "{t:?}");
        let parts = t.storage_s
            + t.update.gae_s
            + t.update.gather_s
            + t.update.gradients_s
            + t.update.optimizer_s
            + t.normalizer_s;
        assert!(
            parts <= m.learn_time_s + 1e-6,
            "{parts} > learn {}",
            m.learn_time_s
        );
        assert!((t.first_batch_s + t.slowest_actor_s - m.collect_time_s).abs() < 1e-9);
        assert!(t.iteration_s >= m.collect_time_s + m.learn_time_s, "{t:?}");
    }
    let latest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run_dir.join("checkpoints/latest.json")).unwrap())
            .unwrap();
    assert_eq!(latest["iteration"], 3);

    // learner/stats: JSON that decodes (and validates) as LearnerStats, one per iteration.
    let mut stats = Vec::new();
    while stats.len() < 3 {
        let s = tokio::time::timeout(Duration::from_secs(5), stats_sub.recv_async())
            .await
            .expect("three learner/stats messages")
            .unwrap();
        let st = LearnerStats::from_json(s.payload().to_bytes()).expect("valid LearnerStats");
        stats.push(st);
    }
    for (i, s) in stats.iter().enumerate() {
        assert_eq!(s.run, RUN);
        assert_eq!(s.iteration, i as u64);
        assert_eq!(s.policy_version, i as u64);
        assert_eq!(s.live_actors, ["a0"]);
        assert_eq!(s.learning_rate, lines[i].learning_rate);
        assert_eq!(s.mean_reward, lines[i].mean_reward);
    }

    // After the run, a late joiner gets the state for the next policy version (3): the
    // curriculum ended one iteration per learner iteration.
    let deadline = Instant::now() + Duration::from_secs(5);
    let late = loop {
        let st = late_state(&bus).await;
        if st.iteration == 3 || Instant::now() > deadline {
            break st;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    assert_eq!(late.run, RUN);
    assert_eq!(late.iteration, 3, "{late:?}");
    assert_eq!(late.phase, Phase::JointWrench);
    assert_eq!(late.alpha, 1.0);
    assert_eq!(late.mode, "warl");

    stop.store(true, Ordering::Relaxed);
    let a = tokio::time::timeout(Duration::from_secs(15), actor_task)
        .await
        .expect("actor stops")
        .unwrap()
        .expect("actor ok");
    assert!(a.iterations >= 3, "{a:?}");
    // The garbage is counted, unless a real W_saved update replaced it in the actor's
    // one-slot queue before it was read (none happens in three reach iterations).
    if late.saved_wrench_version == 0 {
        assert_eq!(a.rejected_messages, 1, "{a:?}");
    }
    let c = tokio::time::timeout(Duration::from_secs(15), cur_task)
        .await
        .expect("curriculum stops")
        .unwrap()
        .expect("curriculum ok");
    assert_eq!(c.iteration(), 3);
    assert!(run_dir.join("curriculum.json").exists());
    let _ = observer.close().await;
    let _ = router.close().await;
    eprintln!("bus roles test: {:?}", t0.elapsed());
}
