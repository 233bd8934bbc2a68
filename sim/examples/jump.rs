//! Jump feasibility probe: how high can the robot jump on its joints alone?
//!
//! `cargo run --release -p warl-sim --example jump -- [ROBOT] [impulse|multibody] [ITERS]`
//!
//! Scripted open-loop jumps (stand, crouch, extend, tuck) over a grid of poses and timings,
//! with no wrench. Prints, for the best trials, the peak base height, the peak of the robot's
//! lowest point (the clearance a hurdle needs) and the take-off vertical speed. A 0.5 m hurdle
//! needs a lowest point above 0.5 m while crossing it.
use warl_sim::{Env, EnvConfig, EnvSpec, JointModel, Wrench};

struct Trial {
    crouch: (f32, f32),
    crouch_steps: u32,
    extend: (f32, f32),
    extend_steps: u32,
    rear_delay: u32,
}

#[derive(Default, Debug, Clone, Copy)]
struct Outcome {
    base_peak: f32,
    lowest_peak: f32,
    vz_peak: f32,
}

fn pose(q_def: &[f32], front: (f32, f32), rear: (f32, f32)) -> Vec<f32> {
    let mut q = q_def.to_vec();
    for leg in 0..4 {
        let (t, c) = if leg < 2 { front } else { rear };
        q[leg * 3 + 1] = t;
        q[leg * 3 + 2] = c;
    }
    q
}

fn run(spec: &EnvSpec, t: &Trial) -> Outcome {
    let mut env = Env::new(spec, 0, 1);
    let q_def = spec.cfg.robot.q_def.clone();
    let clamp = |q: Vec<f32>| -> Vec<f32> {
        q.iter()
            .enumerate()
            .map(|(j, x)| x.clamp(spec.q_lo[j], spec.q_hi[j]))
            .collect()
    };
    let crouch = clamp(pose(&q_def, t.crouch, t.crouch));
    let extend = clamp(pose(&q_def, t.extend, t.extend));
    let half = clamp(pose(&q_def, t.extend, t.crouch));
    let tuck = clamp(pose(&q_def, (1.6, -2.5), (1.6, -2.5)));
    let mut out = Outcome::default();
    let z0 = env.rw.torso().translation().z;
    let mut airborne_seen = false;
    for step in 0..(t.crouch_steps + t.extend_steps + t.rear_delay + 60) {
        let q = if step < t.crouch_steps {
            &crouch
        } else if step < t.crouch_steps + t.extend_steps {
            if step < t.crouch_steps + t.rear_delay {
                &half
            } else {
                &extend
            }
        } else {
            &tuck
        };
        env.simulate(spec, q, Wrench::ZERO);
        let torso = env.rw.torso();
        let z = torso.translation().z;
        out.vz_peak = out.vz_peak.max(torso.linvel().z);
        out.base_peak = out.base_peak.max(z - z0 + spec.cfg.robot.z_star);
        let h = &env.rw.handles;
        let lowest = h
            .foot_colliders
            .iter()
            .chain(&h.link_colliders)
            .map(|c| env.rw.world.colliders[*c].compute_aabb().mins.z)
            .fold(f32::MAX, f32::min);
        if lowest > 0.02 {
            airborne_seen = true;
        }
        if airborne_seen {
            out.lowest_peak = out.lowest_peak.max(lowest);
        }
    }
    out
}

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let robot = a.get(1).cloned().unwrap_or("go2".into());
    let mut c = EnvConfig::load(&robot, "reach").expect("config");
    if a.get(2).map(|s| s.as_str()) == Some("multibody") {
        c.sim.joint_model = JointModel::Multibody;
    }
    if let Some(n) = a.get(3).and_then(|s| s.parse().ok()) {
        c.sim.solver_iterations = n;
    }
    println!(
        "robot {robot} model {:?} solver_iterations {}",
        c.sim.joint_model, c.sim.solver_iterations
    );
    let spec = EnvSpec::new(c).expect("spec");
    println!(
        "mass {:.2} kg, q_lo {:?}, q_hi {:?}",
        spec.handles.total_mass,
        &spec.q_lo[..3],
        &spec.q_hi[..3]
    );
    let mut results = Vec::new();
    for &tc in &[1.0f32, 1.4, 1.8] {
        for &cc in &[-2.0f32, -2.4, -2.7] {
            for &cs in &[10u32, 25] {
                for &te in &[-0.2f32, 0.2, 0.6] {
                    for &ce in &[-0.8f32, -1.1] {
                        for &es in &[4u32, 8, 12] {
                            for &rd in &[0u32, 2] {
                                let t = Trial {
                                    crouch: (tc, cc),
                                    crouch_steps: cs,
                                    extend: (te, ce),
                                    extend_steps: es,
                                    rear_delay: rd,
                                };
                                let o = run(&spec, &t);
                                results.push((o, t));
                            }
                        }
                    }
                }
            }
        }
    }
    results.sort_by(|a, b| b.0.lowest_peak.total_cmp(&a.0.lowest_peak));
    for (o, t) in results.iter().take(8) {
        println!(
            "lowest_peak {:.3} m  base_peak {:.3} m  vz_peak {:.2} m/s  crouch {:?} x{}  extend {:?} x{} rear_delay {}",
            o.lowest_peak, o.base_peak, o.vz_peak, t.crouch, t.crouch_steps, t.extend, t.extend_steps, t.rear_delay
        );
    }
}
