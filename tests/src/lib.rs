//! Integration tests live in `tests/`; this is what they share: a loopback router and the
//! model dimensions of a Go2 on the reach task.

use std::path::PathBuf;
use std::time::Duration;

use warl_bus::BusConfig;
use warl_learner::service::LearnerServiceConfig;
use warl_learner::PpoConfig;
use warl_policy::{ModelDims, PolicyConfig, WRENCH_DIM};
use warl_proto::{Limits, PolicyUpdate};
use warl_sim::EnvConfig;

/// An in-process Zenoh router on `tcp/127.0.0.1:0` and the client config of its bound port
/// (multicast scouting off). Keep the router session alive for the test.
pub async fn loopback_router() -> (warl_bus::zenoh::Session, BusConfig) {
    let router = warl_bus::router(&["tcp/127.0.0.1:0".into()]).await.unwrap();
    let locs = warl_bus::locators(&router).await;
    let endpoint = locs
        .iter()
        .find(|l| l.starts_with("tcp/127.0.0.1:"))
        .unwrap_or_else(|| panic!("router locators {locs:?}"))
        .clone();
    assert_ne!(endpoint, "tcp/127.0.0.1:0", "the bound port is reported");
    let bus = BusConfig::client([endpoint]);
    assert!(!bus.multicast_scouting);
    (router, bus)
}

/// The Go2 reach environment and the dimensions of a WARL model for it.
pub fn go2_reach() -> (EnvConfig, ModelDims) {
    let env = EnvConfig::load("go2", "reach").unwrap();
    let nj = env.robot.num_joints();
    let (p, q) = warl_sim::task::obs_dims(env.task.kind, nj);
    let dims = ModelDims {
        obs_dim: p + q,
        num_joints: nj,
        wrench_dim: WRENCH_DIM,
        critic_obs_dim: p + q,
    };
    (env, dims)
}

/// A learner of `run` in `run_dir` with one hidden layer of 32 and rsl_rl's PPO defaults,
/// one iteration; tests set what they exercise (`..small_learner(..)`).
pub fn small_learner(run: &str, run_dir: PathBuf, dims: ModelDims) -> LearnerServiceConfig {
    LearnerServiceConfig {
        run: run.into(),
        run_dir,
        dims,
        policy: PolicyConfig {
            actor_hidden: vec![32],
            critic_hidden: vec![32],
            init_noise_std: 1.0,
            max_noise_std: None,
        },
        ppo: PpoConfig::default(),
        seed: 1,
        max_iterations: 1,
        checkpoint_every: 1,
        retention: Default::default(),
        rollout_timeout: Duration::from_secs(2),
        republish_after: Duration::from_secs(1),
        max_policy_lag: 1,
        resume: false,
        fine_tune: false,
        threads: 1,
    }
}

/// The next policy update `s` receives, decoded; panics naming `what` after 20 s.
pub async fn next_policy(s: &mut warl_bus::LatestSubscriber, what: &str) -> PolicyUpdate {
    let sample = tokio::time::timeout(Duration::from_secs(20), s.recv())
        .await
        .unwrap_or_else(|_| panic!("{what} within 20 s"))
        .expect("subscriber open");
    PolicyUpdate::decode(&sample.payload().to_bytes(), &Limits::default()).unwrap()
}
