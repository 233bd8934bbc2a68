//! The vectorised environment: same seed same trajectories, thread-count independence,
//! automatic resets, non-finite states caught, time-outs distinct from terminations.

use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use warl_sim::{EnvConfig, VecEnv};

fn rollout(threads: usize, seed: u64, steps: usize) -> (Vec<f32>, Vec<f32>) {
    let c = EnvConfig::load("go2", "reach").unwrap();
    let mut env = VecEnv::new(c, 6, threads, seed, true).unwrap();
    let ad = env.action_dim();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let n = Normal::new(0.0f32, 1.0).unwrap();
    let mut rewards = Vec::new();
    env.set_wrench_source(warl_sim::WrenchSource::Policy { alpha: 1.0 });
    for _ in 0..steps {
        let a: Vec<f32> = (0..6 * ad).map(|_| n.sample(&mut rng)).collect();
        let out = env.step(&a).unwrap();
        rewards.extend_from_slice(&out.rewards);
    }
    (env.observations().to_vec(), rewards)
}

#[test]
fn same_seed_same_trajectory_any_thread_count() {
    let (o1, r1) = rollout(1, 3, 60);
    let (o2, r2) = rollout(2, 3, 60);
    let (o3, r3) = rollout(1, 3, 60);
    assert_eq!(o1, o3, "same seed, same observations");
    assert_eq!(r1, r3);
    assert_eq!(o1, o2, "thread count must not change results");
    assert_eq!(r1, r2);
}

#[test]
fn episodes_time_out_and_reset() {
    let mut c = EnvConfig::load("go2", "reach").unwrap();
    c.task.episode_s = 0.4; // 20 policy steps
    let mut env = VecEnv::new(c, 3, 1, 0, false).unwrap();
    let a = vec![0.0; 3 * env.action_dim()];
    let mut reports = 0;
    for k in 1..=40 {
        let out = env.step(&a).unwrap();
        if k % 20 == 0 {
            assert!(out.truncated.iter().all(|t| *t), "time-out at step {k}");
            assert!(
                out.terminated.iter().all(|t| !*t),
                "a time-out is not a termination"
            );
            assert_eq!(out.episodes.len(), 3);
            for e in &out.episodes {
                assert_eq!(e.length, 20);
                assert!(!e.terminated);
            }
            reports += out.episodes.len();
        } else {
            assert!(out.truncated.iter().all(|t| !*t));
        }
    }
    assert_eq!(reports, 6);
    for e in env.envs() {
        assert_eq!(e.episode_step(), 0, "reset after the time-out");
    }
}

/// `n` robots on reach with 20-step episodes, their clocks staggered.
fn staggered_reach(n: usize) -> VecEnv {
    let mut c = EnvConfig::load("go2", "reach").unwrap();
    c.task.episode_s = 0.4; // 20 policy steps
    let mut env = VecEnv::new(c, n, 1, 0, false).unwrap();
    env.stagger_episodes();
    env
}

#[test]
fn staggered_starts_spread_time_outs_and_skip_the_partial_first_episode() {
    let mut env = staggered_reach(16);
    let starts: Vec<u32> = env.envs().iter().map(|e| e.episode_step()).collect();
    assert!(
        starts
            .iter()
            .collect::<std::collections::BTreeSet<_>>()
            .len()
            > 4,
        "{starts:?}"
    );
    let a = vec![0.0; 16 * env.action_dim()];
    let mut reported = 0;
    let mut timeouts = 0;
    for _ in 0..20 {
        let out = env.step(&a).unwrap();
        timeouts += out.truncated.iter().filter(|t| **t).count();
        reported += out.episodes.len();
    }
    // Every env timed out once within 20 steps, but none of those partial episodes counts,
    // except for envs that started at step 0 (a full episode).
    assert_eq!(timeouts, 16);
    assert_eq!(reported, starts.iter().filter(|s| **s == 0).count());
    for _ in 0..20 {
        reported += env.step(&a).unwrap().episodes.len();
    }
    assert!(reported >= 16, "full episodes are reported after the first");
}

#[test]
fn no_episode_that_ends_within_one_episode_length_of_a_stagger_is_reported() {
    // Inside that window only early failures can end; reporting them would read the success
    // rate as ~0 after every actor restart.
    let mut env = staggered_reach(16);
    let j = env
        .envs()
        .iter()
        .position(|e| e.episode_step() >= 10)
        .expect("some env starts its clock in the second half");
    let a = vec![0.0; 16 * env.action_dim()];
    let step = |env: &mut VecEnv| {
        let out = env.step(&a).unwrap();
        let mine: Vec<_> = out
            .episodes
            .iter()
            .filter(|e| e.env == j as u32)
            .cloned()
            .collect();
        (mine, out.non_finite_resets)
    };
    for _ in 0..12 {
        step(&mut env); // env j's shortened first episode ends within these
    }
    assert!(
        env.envs()[j].episode_step() < 12,
        "env j is in its second episode"
    );
    // Its second episode fails at age 13 < 20: not reported.
    env.envs_mut()[j].corrupt_state();
    let (mine, resets) = step(&mut env);
    assert_eq!(resets, 1);
    assert!(
        mine.is_empty(),
        "a failure inside the burn-in was reported: {mine:?}"
    );
    for _ in 0..10 {
        step(&mut env);
    }
    // Age 24: the same failure is reported now.
    env.envs_mut()[j].corrupt_state();
    let (mine, _) = step(&mut env);
    assert_eq!(mine.len(), 1);
    assert!(mine[0].non_finite && !mine[0].success);
}

#[test]
fn non_finite_state_is_caught_and_reset_without_poisoning_the_batch() {
    let c = EnvConfig::load("go2", "reach").unwrap();
    let mut env = VecEnv::new(c, 4, 2, 0, false).unwrap();
    let a = vec![0.0; 4 * env.action_dim()];
    for _ in 0..5 {
        env.step(&a).unwrap();
    }
    env.envs_mut()[2].corrupt_state();
    let out = env.step(&a).unwrap();
    assert_eq!(out.non_finite_resets, 1);
    assert!(out.terminated[2]);
    assert!(out
        .episodes
        .iter()
        .any(|e| e.env == 2 && e.non_finite && !e.success));
    assert!(
        out.obs.iter().all(|x| x.is_finite()),
        "no NaN leaks into the batch"
    );
    assert!(out.rewards.iter().all(|x| x.is_finite()));
    assert_eq!(env.envs()[2].episode_step(), 0);
    assert_eq!(env.envs()[1].episode_step(), 6, "other envs untouched");
    // NaN actions are caught the same way.
    let mut bad = a.clone();
    bad[0] = f32::NAN;
    let out = env.step(&bad).unwrap();
    assert!(out.obs.iter().all(|x| x.is_finite()));
    let caught = out.non_finite_resets as u64;
    assert_eq!(env.total_non_finite_resets(), 1 + caught);
}

#[test]
fn wrong_action_length_is_an_error_naming_the_field() {
    let c = EnvConfig::load("go2", "reach").unwrap();
    let mut env = VecEnv::new(c, 2, 1, 0, false).unwrap();
    let err = env.step(&[0.0; 5]).unwrap_err().to_string();
    assert!(err.contains("actions"), "{err}");
}

/// `VecEnv::pack_actions`: each robot's joint actions, then its wrench action where the env
/// takes one (zero without a wrench output); a joint-only env takes the joints alone.
#[test]
fn pack_actions_lays_out_joints_then_the_wrench_per_robot() {
    let cfg = warl_sim::EnvConfig::load("go2", "reach").unwrap();
    let n = 3;
    let wrench_env = warl_sim::VecEnv::new(cfg.clone(), n, 1, 0, true).unwrap();
    let (nj, ad) = (wrench_env.num_joints(), wrench_env.action_dim());
    let w = warl_sim::WRENCH_ACTION_DIM;
    assert_eq!(ad, nj + w);
    let joint: Vec<f32> = (0..n * nj).map(|i| i as f32).collect();
    let wrench: Vec<f32> = (0..n * w).map(|i| -1.0 - i as f32).collect();
    let mut out = vec![f32::NAN; n * ad];
    wrench_env.pack_actions(&joint, Some(&wrench), &mut out);
    for i in 0..n {
        assert_eq!(&out[i * ad..i * ad + nj], &joint[i * nj..(i + 1) * nj]);
        assert_eq!(&out[i * ad + nj..(i + 1) * ad], &wrench[i * w..(i + 1) * w]);
    }
    wrench_env.pack_actions(&joint, None, &mut out);
    assert!(
        out.chunks(ad).all(|r| r[nj..].iter().all(|x| *x == 0.0)),
        "no wrench: zeros"
    );
    let joint_env = warl_sim::VecEnv::new(cfg, n, 1, 0, false).unwrap();
    let mut out = vec![f32::NAN; n * nj];
    joint_env.pack_actions(&joint, Some(&wrench), &mut out);
    assert_eq!(out, joint, "a joint-only env ignores a wrench output");
}
