//! A version whose rollouts never arrive (a lost weights message or a lost batch) must not
//! stall the run: the learner publishes the same weights again with the next attempt, and
//! an actor acts on it.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use warl_actor::{run_actor, ActorConfig};
use warl_learner::service::run_learner;
use warl_proto::keys;

const RUN: &str = "republish";

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn learner_republishes_a_version_that_got_no_batch() {
    let tmp = tempfile::tempdir().unwrap();
    let (router, bus) = warl_tests::loopback_router().await;

    // A live actor that never answers: its batch of version 0 is "lost".
    let ghost = warl_bus::open(&bus).await.unwrap();
    let _ghost_token = warl_bus::declare_alive(&ghost, RUN, warl_bus::ROLE_ACTOR, "ghost")
        .await
        .unwrap();
    let observer = warl_bus::open(&bus).await.unwrap();
    let mut policy = warl_bus::subscribe_with_latest(
        &observer,
        keys::policy(RUN).unwrap(),
        8,
        Duration::from_secs(2),
    )
    .await
    .unwrap();

    let (env, dims) = warl_tests::go2_reach();
    let stop = Arc::new(AtomicBool::new(false));
    let learner = tokio::spawn(run_learner(
        warl_bus::open(&bus).await.unwrap(),
        warl_tests::small_learner(RUN, tmp.path().join(RUN), dims),
        stop.clone(),
        |_| {},
    ));

    // Version 0 goes out (attempt 0; the observer may miss it if its subscription is still
    // propagating), then again with a higher attempt and the same weights.
    let first = warl_tests::next_policy(&mut policy, "version 0").await;
    assert_eq!(first.version, 0);
    let mut again = first.clone();
    while again.attempt == 0 {
        again = warl_tests::next_policy(&mut policy, "a republication of version 0").await;
    }
    assert_eq!(again.version, 0, "republished, not a new version");
    assert!(again.attempt >= 1);
    assert_eq!(again.weights, first.weights, "the same weights");
    assert_eq!(again.obs_mean, first.obs_mean);

    // An actor that acts on what is published now lets the iteration finish (the ghost's
    // batch is waited for only `rollout_timeout` once a batch arrived).
    let actor = tokio::spawn(run_actor(
        warl_bus::open(&bus).await.unwrap(),
        ActorConfig {
            run: RUN.into(),
            id: "a0".into(),
            env,
            envs: 2,
            threads: 1,
            seed: 5,
            steps_per_iteration: 8,
            wrench_actions: true,
            wrench_penalty: true,
            curriculum_wait: Duration::from_millis(100),
            max_iterations: None,
            test_scale_rewards: None,
        },
        stop.clone(),
    ));
    let report = tokio::time::timeout(Duration::from_secs(40), learner)
        .await
        .expect("the learner finishes its iteration")
        .unwrap()
        .expect("learner ok");
    assert_eq!(report.iterations, 1);
    stop.store(true, Ordering::Relaxed);
    let a = tokio::time::timeout(Duration::from_secs(15), actor)
        .await
        .expect("actor stops")
        .unwrap()
        .expect("actor ok");
    assert!(a.iterations >= 1, "{a:?}");
    let _ = observer.close().await;
    let _ = ghost.close().await;
    let _ = router.close().await;
}
