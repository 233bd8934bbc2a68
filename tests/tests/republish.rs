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

/// The only publication of a version reached no actor (a learner whose link to the router
/// dropped as it published): the actor asks the latched copy again after
/// `POLICY_REFETCH_AFTER` and acts on it, long before the learner's `republish_after`.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn actor_asks_again_for_a_policy_it_missed() {
    const RUN: &str = "refetch";
    let (router, bus) = warl_tests::loopback_router().await;
    let (env, dims) = warl_tests::go2_reach();
    let model = warl_policy::ActorCritic::new(
        dims.obs_dim,
        dims.num_joints,
        dims.wrench_dim,
        dims.critic_obs_dim,
        &warl_policy::PolicyConfig {
            actor_hidden: vec![32],
            critic_hidden: vec![32],
            init_noise_std: 1.0,
            max_noise_std: None,
        },
        3,
    )
    .unwrap();
    let update = warl_proto::PolicyUpdate {
        version: 0,
        attempt: 0,
        weights: model.to_safetensors_bytes().unwrap(),
        obs_mean: vec![0.0; dims.obs_dim],
        obs_var: vec![1.0; dims.obs_dim],
        obs_count: 1.0,
    };

    // A learner that never publishes: its latched copy answers every query but the first
    // (the actor's own on joining), so only asking again can reach it.
    let learner = warl_bus::open(&bus).await.unwrap();
    let key = keys::policy(RUN).unwrap();
    let queryable = learner.declare_queryable(key.clone()).await.unwrap();
    let queries = Arc::new(std::sync::atomic::AtomicU32::new(0));
    let server = tokio::spawn({
        let (key, queries, payload) = (key.clone(), queries.clone(), update.encode());
        async move {
            while let Ok(q) = queryable.recv_async().await {
                if queries.fetch_add(1, Ordering::Relaxed) > 0 {
                    q.reply(key.clone(), payload.clone()).await.unwrap();
                }
            }
        }
    });
    let rollouts = learner
        .declare_subscriber(keys::rollouts(RUN, "a0").unwrap())
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_secs(1)).await;

    let stop = Arc::new(AtomicBool::new(false));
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
            max_iterations: Some(1),
            test_scale_rewards: None,
        },
        stop.clone(),
    ));
    let batch = tokio::time::timeout(Duration::from_secs(30), rollouts.recv_async())
        .await
        .expect("a rollout batch of the missed version within 30 s")
        .unwrap();
    let batch = warl_proto::RolloutBatch::decode(
        &batch.payload().to_bytes(),
        &warl_proto::Limits::default(),
    )
    .unwrap();
    assert_eq!(batch.policy_version, 0);
    assert!(
        queries.load(Ordering::Relaxed) >= 2,
        "the batch came from asking again"
    );
    let a = tokio::time::timeout(Duration::from_secs(15), actor)
        .await
        .expect("actor stops after its one iteration")
        .unwrap()
        .expect("actor ok");
    assert_eq!(a.iterations, 1);
    stop.store(true, Ordering::Relaxed);
    server.abort();
    let _ = learner.close().await;
    let _ = router.close().await;
}
