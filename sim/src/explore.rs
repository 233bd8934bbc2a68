//! The exploration experiment of Sec. II-B (Fig. 2): how far Gaussian-noise actions carry
//! 100 robots in 10 s, for joint actions alone and with wrench actions of growing scale.
//!
//! Joint and wrench actions are drawn i.i.d. from N(0, I) at every policy step; joints follow
//! eq. (2) with lambda_joint, the wrench eq. (3) (no sigmoid scale, no alpha). Robots are
//! never reset. Distances are the largest reached over the run, from each robot's start.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;
use serde::Serialize;

use crate::config::EnvConfig;
use crate::env::{Env, EnvSpec};
use crate::wrench::exploration_wrench;
use crate::SimError;

#[derive(Debug, Clone)]
pub struct ExploreParams {
    pub robots: usize,
    pub seconds: f32,
    pub lambda_joint: f32,
    pub lambda_wrench: f32,
    /// (f_max N, tau_max N m) pairs.
    pub scales: Vec<(f32, f32)>,
    pub threads: usize,
    pub seed: u64,
}

impl Default for ExploreParams {
    /// The paper's settings.
    fn default() -> Self {
        Self {
            robots: 100,
            seconds: 10.0,
            lambda_joint: 0.2,
            lambda_wrench: 0.5,
            scales: vec![(0.0, 0.0), (100.0, 10.0), (500.0, 100.0), (1000.0, 100.0)],
            threads: 1,
            seed: 0,
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub median: f64,
    pub p90: f64,
    pub max: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct ScaleResult {
    pub force_max: f32,
    pub torque_max: f32,
    pub horizontal_m: Summary,
    pub vertical_m: Summary,
    /// Robots whose state went non-finite (stopped there, distance so far kept).
    pub non_finite: usize,
    /// Per robot, per policy step: base position relative to its start (for plots).
    #[serde(skip)]
    pub trajectories: Vec<Vec<[f32; 3]>>,
}

#[derive(Debug, Clone, Serialize)]
pub struct ExploreReport {
    pub robot: String,
    pub seconds: f32,
    pub robots: usize,
    pub lambda_joint: f32,
    pub lambda_wrench: f32,
    pub scales: Vec<ScaleResult>,
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

fn summary(mut v: Vec<f64>) -> Summary {
    v.sort_by(|a, b| a.total_cmp(b));
    Summary {
        median: quantile(&v, 0.5),
        p90: quantile(&v, 0.9),
        max: v.last().copied().unwrap_or(0.0),
    }
}

pub fn explore(mut cfg: EnvConfig, p: &ExploreParams) -> Result<ExploreReport, SimError> {
    cfg.task.episode_s = p.seconds.max(cfg.task.episode_s);
    let spec = EnvSpec::new(cfg)?;
    let nj = spec.num_joints();
    let steps = (p.seconds / spec.cfg.sim.policy_dt()).round() as usize;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(p.threads.max(1))
        .build()
        .map_err(|e| SimError::Robot(format!("thread pool: {e}")))?;
    let max_speed = spec.cfg.sim.max_body_speed;
    let mut scales = Vec::new();
    for (si, &(f_max, tau_max)) in p.scales.iter().enumerate() {
        let runs: Vec<(Vec<[f32; 3]>, bool)> = pool.install(|| {
            (0..p.robots)
                .into_par_iter()
                .map(|i| {
                    let mut env = Env::new(&spec, i as u32, p.seed);
                    let mut rng =
                        ChaCha8Rng::seed_from_u64(p.seed ^ ((si as u64) << 32) ^ i as u64);
                    let n = Normal::new(0.0f32, 1.0).expect("unit normal");
                    let start = env.rw.torso().translation();
                    let (mut a, mut q_ref) = (vec![0.0; nj], vec![0.0; nj]);
                    let mut traj = Vec::with_capacity(steps);
                    for _ in 0..steps {
                        a.iter_mut().for_each(|x| *x = n.sample(&mut rng));
                        let aw: [f32; 6] = std::array::from_fn(|_| n.sample(&mut rng));
                        spec.joint_targets(&a, p.lambda_joint, &mut q_ref);
                        let w = exploration_wrench(&aw, p.lambda_wrench, f_max, tau_max);
                        env.simulate(&spec, &q_ref, w);
                        if !env.rw.is_sane(max_speed) {
                            return (traj, true);
                        }
                        let d = env.rw.torso().translation() - start;
                        traj.push([d.x, d.y, d.z]);
                    }
                    (traj, false)
                })
                .collect()
        });
        let horiz = runs
            .iter()
            .map(|(t, _)| {
                t.iter()
                    .map(|d| (d[0] as f64).hypot(d[1] as f64))
                    .fold(0.0, f64::max)
            })
            .collect();
        let vert = runs
            .iter()
            .map(|(t, _)| t.iter().map(|d| (d[2] as f64).abs()).fold(0.0, f64::max))
            .collect();
        scales.push(ScaleResult {
            force_max: f_max,
            torque_max: tau_max,
            horizontal_m: summary(horiz),
            vertical_m: summary(vert),
            non_finite: runs.iter().filter(|r| r.1).count(),
            trajectories: runs.into_iter().map(|r| r.0).collect(),
        });
    }
    Ok(ExploreReport {
        robot: spec.cfg.robot.name.clone(),
        seconds: p.seconds,
        robots: p.robots,
        lambda_joint: p.lambda_joint,
        lambda_wrench: p.lambda_wrench,
        scales,
    })
}
