//! Standing accuracy probe: `cargo run --release --example probe -- ROBOT MODEL ITERS`.
use warl_sim::{Env, EnvConfig, EnvSpec, JointModel, Wrench};
fn main() {
    let a: Vec<String> = std::env::args().collect();
    let robot = a.get(1).cloned().unwrap_or("go2".into());
    let model = if a.get(2).map(|s| s.as_str()) == Some("multibody") {
        JointModel::Multibody
    } else {
        JointModel::Impulse
    };
    let iters: usize = a.get(3).and_then(|s| s.parse().ok()).unwrap_or(1);
    let mut c = EnvConfig::load(&robot, "reach").unwrap();
    c.sim.joint_model = model;
    c.sim.solver_iterations = iters;
    if let Some(n) = a.get(4).and_then(|s| s.parse().ok()) {
        c.sim.stabilization_iterations = n;
    }
    c.sim.warmstart_joints = a.get(5).map(|s| s == "warm").unwrap_or(false);
    let (c_stab, c_warm) = (c.sim.stabilization_iterations, c.sim.warmstart_joints);
    let spec = EnvSpec::new(c).unwrap();
    let mut env = Env::new(&spec, 0, 1);
    let q_def = spec.cfg.robot.q_def.clone();
    let (mut lo, mut hi, mut drift) = (f32::MAX, f32::MIN, 0.0f32);
    let t0 = std::time::Instant::now();
    for _ in 0..500 {
        env.simulate(&spec, &q_def, Wrench::ZERO);
        let z = env.rw.torso().translation().z;
        lo = lo.min(z);
        hi = hi.max(z);
        for (q, d) in env.joint_positions().iter().zip(&q_def) {
            drift = drift.max((q - d).abs());
        }
    }
    println!("{robot} {model:?} iters {iters} stab {} warm {}: z [{lo:.4}, {hi:.4}] joint offset {drift:.3} rad, {:.1} us/physics step", c_stab, c_warm, t0.elapsed().as_secs_f64() / 2000.0 * 1e6);
}
