//! End-to-end tests on real Zenoh sessions over loopback TCP.
//!
//! Each test runs its own router on an ephemeral port (multicast scouting
//! off) and its own run id, so tests never see each other's traffic.

use std::time::Duration;

use warl_bus::zenoh::Session;
use warl_bus::*;
use warl_proto::{keys, CurriculumState, Limits, Phase, RolloutBatch, WRENCH_DIM};

/// Time for declarations to propagate through the router.
const SETTLE: Duration = Duration::from_secs(1);

async fn start_router() -> (Session, String) {
    let router = router(&["tcp/127.0.0.1:0".to_string()]).await.unwrap();
    let endpoint = locators(&router)
        .await
        .into_iter()
        .find(|l| l.starts_with("tcp/127.0.0.1:"))
        .expect("router bound a loopback locator");
    (router, endpoint)
}

async fn client(endpoint: &str) -> Session {
    open(&BusConfig::client([endpoint])).await.unwrap()
}

fn rollout(t: u32, n: u32, obs: u32) -> RolloutBatch {
    let tn = (t * n) as usize;
    let ramp = |len: usize| {
        (0..len)
            .map(|i| (i % 977) as f32 * 0.5 - 100.0)
            .collect::<Vec<f32>>()
    };
    RolloutBatch {
        actor_id: "a0".into(),
        policy_version: 3,
        num_steps: t,
        num_envs: n,
        obs_dim: obs,
        num_joints: 12,
        wrench_dim: WRENCH_DIM,
        wrench_active: true,
        obs: ramp(tn * obs as usize),
        joint_actions: ramp(tn * 12),
        wrench_actions: ramp(tn * WRENCH_DIM as usize),
        joint_mean: ramp(tn * 12),
        wrench_mean: ramp(tn * WRENCH_DIM as usize),
        log_probs: ramp(tn),
        values: ramp(tn),
        rewards: ramp(tn),
        dones: (0..tn).map(|i| i.is_multiple_of(7) as u8).collect(),
        timeouts: (0..tn).map(|i| i.is_multiple_of(11) as u8).collect(),
        bootstrap_values: ramp(tn),
        last_values: ramp(n as usize),
        reward_terms: vec![("track".into(), 1.0)],
        episodes: vec![],
        non_finite_resets: 0,
        times: Default::default(),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bulk_rollout_of_20mb_arrives_intact() {
    let (_router, ep) = start_router().await;
    let (tx, rx) = (client(&ep).await, client(&ep).await);
    let run = "bulk";
    let sub: TypedSubscriber<RolloutBatch> =
        TypedSubscriber::declare(&rx, keys::rollouts_all(run).unwrap(), 4, Limits::default())
            .await
            .unwrap();
    tokio::time::sleep(SETTLE).await;

    let batch = rollout(24, 512, 400);
    let bytes = batch.encode();
    assert!(bytes.len() > 20_000_000, "{} bytes", bytes.len());
    publish_bulk(&tx, &keys::rollouts(run, "a0").unwrap(), bytes)
        .await
        .unwrap();

    let got = tokio::time::timeout(Duration::from_secs(60), sub.recv())
        .await
        .expect("rollout arrives")
        .expect("subscriber open");
    assert_eq!(got.key, "warl/bulk/rollouts/a0");
    assert!(got.msg == batch, "decoded batch differs");
    assert_eq!(sub.rejected(), 0);
}

fn state(iteration: u64) -> CurriculumState {
    CurriculumState {
        run: "latch".into(),
        cycle: 0,
        phase: Phase::JointWrench,
        alpha: 1.0,
        zeta: 0.1,
        delta_zeta: 0.0,
        iteration,
        phase_iterations: iteration,
        episodes_in_phase: 10,
        saved_wrench_version: 0,
        saved_wrench_len: 0,
        cap_fired: false,
        mode: "warl".into(),
        replay_scale: 0.8,
        replay_feedback: 0.0,
        feedback_alpha: 1.0,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn latched_value_reaches_a_late_joiner() {
    let (_router, ep) = start_router().await;
    let publisher = client(&ep).await;
    let key = keys::curriculum_state("latch").unwrap();
    let latched = Latched::declare(&publisher, key.clone(), Qos::Telemetry)
        .await
        .unwrap();
    latched.publish(state(1).to_json().unwrap()).await.unwrap();
    latched.publish(state(2).to_json().unwrap()).await.unwrap();
    tokio::time::sleep(SETTLE).await;

    // Joins after both publications.
    let late = client(&ep).await;
    let mut sub = subscribe_with_latest(&late, key.clone(), 1, Duration::from_secs(5))
        .await
        .unwrap();
    let first = tokio::time::timeout(Duration::from_secs(5), sub.recv())
        .await
        .unwrap()
        .unwrap();
    let got = CurriculumState::from_json(first.payload().to_bytes()).unwrap();
    assert_eq!(got, state(2));

    // Live updates keep flowing after the latched one.
    tokio::time::sleep(SETTLE).await;
    latched.publish(state(3).to_json().unwrap()).await.unwrap();
    let next = tokio::time::timeout(Duration::from_secs(5), sub.recv())
        .await
        .unwrap()
        .unwrap();
    let got = CurriculumState::from_json(next.payload().to_bytes()).unwrap();
    assert_eq!(got, state(3));
    assert_eq!(
        latched.latest(),
        Some(state(3).to_json().unwrap().into_bytes())
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn nothing_latched_yet_means_no_initial_value() {
    let (_router, ep) = start_router().await;
    let s = client(&ep).await;
    let key = keys::policy("empty").unwrap();
    let _latched = Latched::declare(&s, key.clone(), Qos::Bulk).await.unwrap();
    tokio::time::sleep(SETTLE).await;
    let other = client(&ep).await;
    let mut sub = subscribe_with_latest(&other, key, 1, Duration::from_secs(2))
        .await
        .unwrap();
    assert!(sub.try_recv().is_none());
}

/// A value that only the latching side still holds (its publication reached no one): a
/// subscriber that joined before it existed gets it by asking again.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn refetch_gets_a_value_whose_publication_was_missed() {
    let (_router, ep) = start_router().await;
    let key = keys::policy("refetch").unwrap();
    let waiting = client(&ep).await;
    let mut sub = subscribe_with_latest(&waiting, key.clone(), 1, Duration::from_secs(2))
        .await
        .unwrap();
    assert!(sub.try_recv().is_none(), "nothing latched when it joined");

    // The latching side answers queries but publishes nothing (its publication was lost).
    let holder = client(&ep).await;
    let queryable = holder.declare_queryable(key.clone()).await.unwrap();
    let server = tokio::spawn({
        let key = key.clone();
        async move {
            while let Ok(q) = queryable.recv_async().await {
                q.reply(key.clone(), b"v7".to_vec()).await.unwrap();
            }
        }
    });
    assert!(sub.try_recv().is_none(), "no live sample arrives");
    let mut got = false;
    for _ in 0..50 {
        // The queryable's declaration takes a moment to reach the waiting session.
        if sub.refetch(&waiting, Duration::from_secs(1)).await.unwrap() {
            got = true;
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert!(got, "the refetch found the latched value");
    let sample = tokio::time::timeout(Duration::from_secs(5), sub.recv())
        .await
        .unwrap()
        .unwrap();
    assert_eq!(sample.payload().to_bytes().as_ref(), b"v7");
    server.abort();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn liveliness_join_and_leave() {
    let (_router, ep) = start_router().await;
    let run = "live";
    let early = client(&ep).await;
    let _early_token = declare_alive(&early, run, ROLE_ACTOR, "early")
        .await
        .unwrap();
    tokio::time::sleep(SETTLE).await;

    let observer = client(&ep).await;
    let live = LiveSet::declare(&observer, run).await.unwrap();
    // History: the token declared before the subscriber is seen.
    assert!(
        live.wait_until(Duration::from_secs(5), |m| m
            .get(ROLE_ACTOR)
            .is_some_and(|a| a.contains("early")))
            .await,
        "{:?}",
        live.all()
    );

    let actor = client(&ep).await;
    let _token = declare_alive(&actor, run, ROLE_ACTOR, "a1").await.unwrap();
    assert!(
        live.wait_until(Duration::from_secs(5), |m| m
            .get(ROLE_ACTOR)
            .is_some_and(|a| a.contains("a1")))
            .await
    );
    assert_eq!(live.live(ROLE_ACTOR), vec!["a1", "early"]);

    // A clean close announces the departure at once.
    actor.close().await.unwrap();
    assert!(
        live.wait_until(Duration::from_secs(5), |m| !m
            .get(ROLE_ACTOR)
            .is_some_and(|a| a.contains("a1")))
            .await,
        "{:?}",
        live.all()
    );
    assert_eq!(live.live(ROLE_ACTOR), vec!["early"]);
    assert!(live.live(ROLE_LEARNER).is_empty());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn client_started_before_router_connects_when_it_comes_up() {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let ep = format!("tcp/127.0.0.1:{port}");
    let early = tokio::spawn({
        let ep = ep.clone();
        async move { open(&BusConfig::client([ep])).await }
    });
    tokio::time::sleep(Duration::from_millis(1500)).await;
    assert!(
        !early.is_finished(),
        "client gave up before the router existed"
    );

    let _router = router(std::slice::from_ref(&ep)).await.unwrap();
    let early = tokio::time::timeout(Duration::from_secs(30), early)
        .await
        .expect("client connects once the router is up")
        .unwrap()
        .unwrap();

    // And traffic flows through the late router.
    let sub = early.declare_subscriber("warl/order/ping").await.unwrap();
    let other = client(&ep).await;
    tokio::time::sleep(SETTLE).await;
    publish_telemetry(&other, "warl/order/ping", "{}")
        .await
        .unwrap();
    let s = tokio::time::timeout(Duration::from_secs(5), sub.recv_async())
        .await
        .unwrap()
        .unwrap();
    assert_eq!(s.payload().to_bytes().as_ref(), b"{}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn garbage_on_the_rollout_key_is_rejected_and_counted() {
    let (_router, ep) = start_router().await;
    let (tx, rx) = (client(&ep).await, client(&ep).await);
    let run = "junk";
    let sub: TypedSubscriber<RolloutBatch> =
        TypedSubscriber::declare(&rx, keys::rollouts_all(run).unwrap(), 16, Limits::default())
            .await
            .unwrap();
    tokio::time::sleep(SETTLE).await;

    let evil = keys::rollouts(run, "evil").unwrap();
    publish_bulk(&tx, &evil, b"definitely not a rollout".to_vec())
        .await
        .unwrap();
    let mut truncated = rollout(2, 2, 3).encode();
    truncated.truncate(truncated.len() - 3);
    publish_bulk(&tx, &evil, truncated).await.unwrap();
    let good = rollout(2, 2, 3);
    publish_bulk(&tx, &keys::rollouts(run, "a0").unwrap(), good.encode())
        .await
        .unwrap();

    let got = tokio::time::timeout(Duration::from_secs(10), sub.recv())
        .await
        .unwrap()
        .unwrap();
    assert_eq!(got.msg, good);
    assert_eq!(sub.rejected(), 2);
    assert!(sub.try_recv().is_none());
}
