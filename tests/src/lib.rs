//! Integration tests live in `tests/`; this is what they share: a loopback router and the
//! model dimensions of a Go2 on the reach task.

use warl_bus::BusConfig;
use warl_learner::{ModelDims, WRENCH_DIM};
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
