//! Times encode/decode of a full-size rollout (T=48, N=1024, obs=227).
//!
//! `cargo run --release -p warl-proto --example rollout_bench`

use std::time::Instant;

use warl_proto::{Limits, RolloutBatch, WRENCH_DIM};

fn main() {
    let (t, n, obs, j) = (48u32, 1024u32, 227u32, 12u32);
    let tn = (t * n) as usize;
    let fill = |len: usize| {
        (0..len)
            .map(|i| (i % 1000) as f32 * 1e-3)
            .collect::<Vec<f32>>()
    };
    let batch = RolloutBatch {
        actor_id: "bench".into(),
        policy_version: 1,
        num_steps: t,
        num_envs: n,
        obs_dim: obs,
        num_joints: j,
        wrench_dim: WRENCH_DIM,
        wrench_active: true,
        obs: fill(tn * obs as usize),
        joint_actions: fill(tn * j as usize),
        wrench_actions: fill(tn * WRENCH_DIM as usize),
        joint_mean: fill(tn * j as usize),
        wrench_mean: fill(tn * WRENCH_DIM as usize),
        log_probs: fill(tn),
        values: fill(tn),
        rewards: fill(tn),
        dones: vec![0; tn],
        timeouts: vec![0; tn],
        bootstrap_values: fill(tn),
        last_values: fill(n as usize),
        ..RolloutBatch::default()
    };
    let limits = Limits::default();
    let mut best = (f64::MAX, f64::MAX);
    let mut size = 0;
    for _ in 0..5 {
        let t0 = Instant::now();
        let bytes = batch.encode();
        let enc = t0.elapsed().as_secs_f64();
        let t1 = Instant::now();
        let back = RolloutBatch::decode(&bytes, &limits).expect("decode");
        let dec = t1.elapsed().as_secs_f64();
        assert_eq!(back.obs.len(), batch.obs.len());
        size = bytes.len();
        best = (best.0.min(enc), best.1.min(dec));
    }
    let mb = size as f64 / 1e6;
    println!(
        "{mb:.1} MB: encode {:.1} ms ({:.2} GB/s), decode {:.1} ms ({:.2} GB/s)",
        best.0 * 1e3,
        mb / 1e3 / best.0,
        best.1 * 1e3,
        mb / 1e3 / best.1
    );
}
