//! `warl bench sim`: throughput of the whole environment step (control, physics,
//! observations, rewards, resets), measured like `shared/bench/mujoco-go2`: joint targets
//! are the default pose plus N(0, 0.05 rad) noise, refreshed at the policy rate.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::Serialize;
use std::time::Instant;

use crate::config::EnvConfig;
use crate::env::VecEnv;
use crate::SimError;

#[derive(Debug, Clone, Serialize)]
pub struct SimBenchReport {
    /// Env policy steps per wall-clock second, all threads together.
    pub policy_steps_per_s: f64,
    /// Core-microseconds per physics step of one robot (wall time x threads / steps): the
    /// figure comparable with MuJoCo's single-core `physics_step_us`.
    pub physics_step_us: f64,
    pub envs: usize,
    pub threads: usize,
    pub joint_model: &'static str,
    pub solver_iterations: usize,
    pub seconds: f64,
    /// Mean base height at the end (a standing robot should stay near z*).
    pub base_height_end: f64,
    pub non_finite_resets: u64,
}

pub fn bench_sim(
    cfg: EnvConfig,
    envs: usize,
    threads: usize,
    seconds: f64,
) -> Result<SimBenchReport, SimError> {
    let decimation = cfg.sim.decimation as f64;
    let solver_iterations = cfg.sim.solver_iterations;
    let joint_model = cfg.sim.joint_model.name();
    let mut env = VecEnv::new(cfg, envs, threads, 0, false)?;
    let nj = env.num_joints();
    let spec = env.spec.clone();
    let scale: Vec<f32> = (0..nj)
        .map(|j| 0.05 / (spec.cfg.robot.q_range[j] * spec.cfg.sim.lambda_joint))
        .collect();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let normal = Normal::new(0.0f32, 1.0).expect("unit normal");
    let mut actions = vec![0.0f32; envs * nj];
    let mut steps = 0u64;
    let t0 = Instant::now();
    while t0.elapsed().as_secs_f64() < seconds {
        for (i, a) in actions.iter_mut().enumerate() {
            *a = normal.sample(&mut rng) * scale[i % nj];
        }
        env.step(&actions)?;
        steps += 1;
    }
    let el = t0.elapsed().as_secs_f64();
    let total = (steps * envs as u64) as f64;
    let base_height_end = env
        .envs()
        .iter()
        .map(|e| e.rw.torso().translation().z as f64)
        .sum::<f64>()
        / envs as f64;
    Ok(SimBenchReport {
        policy_steps_per_s: total / el,
        physics_step_us: el * threads as f64 / (total * decimation) * 1e6,
        envs,
        threads,
        joint_model,
        solver_iterations,
        seconds: el,
        base_height_end,
        non_finite_resets: env.total_non_finite_resets(),
    })
}
