//! Physics checked against physics: standing under PD, gravity compensation, torque limits.

// Expected values are written as `weight * term`, as in Tables II-III.
#![allow(clippy::neg_multiply, clippy::needless_range_loop)]

use warl_sim::{Env, EnvConfig, EnvSpec, JointModel, Wrench};

fn cfg(robot: &str, model: JointModel) -> EnvConfig {
    let mut c = EnvConfig::load(robot, "reach").unwrap();
    c.sim.joint_model = model;
    c
}

/// Holds q_def under PD for `seconds`, returns (min, max) base height and max joint drift.
fn stand(robot: &str, model: JointModel, seconds: f32) -> (f32, f32, f32) {
    let c = cfg(robot, model);
    let spec = EnvSpec::new(c).unwrap();
    let mut env = Env::new(&spec, 0, 1);
    let q_def = spec.cfg.robot.q_def.clone();
    let steps = (seconds / spec.cfg.sim.policy_dt()) as usize;
    let (mut lo, mut hi, mut drift) = (f32::MAX, f32::MIN, 0.0f32);
    for _ in 0..steps {
        env.simulate(&spec, &q_def, Wrench::ZERO);
        let z = env.rw.torso().translation().z;
        lo = lo.min(z);
        hi = hi.max(z);
        for (q, d) in env.joint_positions().iter().zip(&q_def) {
            drift = drift.max((q - d).abs());
        }
    }
    (lo, hi, drift)
}

#[test]
fn go2_stands_at_z_star_for_10_s() {
    let r: Vec<_> = [JointModel::Impulse, JointModel::Multibody]
        .into_iter()
        .map(|model| {
            let (lo, hi, drift) = stand("go2", model, 10.0);
            eprintln!("go2 {model:?}: z in [{lo:.4}, {hi:.4}], joint offset max {drift:.4} rad");
            (model, lo, hi)
        })
        .collect();
    for (model, lo, hi) in r {
        assert!(
            (lo - 0.30).abs() < 0.03 && (hi - 0.30).abs() < 0.03,
            "{model:?}: z in [{lo}, {hi}]"
        );
    }
}

#[test]
fn kleiyn_stands_at_z_star_for_10_s() {
    let r: Vec<_> = [JointModel::Impulse, JointModel::Multibody]
        .into_iter()
        .map(|model| {
            let (lo, hi, drift) = stand("kleiyn", model, 10.0);
            eprintln!("kleiyn {model:?}: z in [{lo:.4}, {hi:.4}], joint offset max {drift:.4} rad");
            (model, lo, hi)
        })
        .collect();
    for (model, lo, hi) in r {
        assert!(
            (lo - 0.43).abs() < 0.03 && (hi - 0.43).abs() < 0.03,
            "{model:?}: z in [{lo}, {hi}]"
        );
    }
}

/// An upward torso force of m g with the joints held at q_def cancels gravity: a robot
/// released in the air neither falls nor rises.
#[test]
fn upward_force_of_mg_cancels_gravity() {
    for robot in ["go2", "kleiyn"] {
        let mut c = EnvConfig::load(robot, "reach").unwrap();
        c.sim.settle_s = 0.0;
        let spec = EnvSpec::new(c).unwrap();
        let mut env = Env::new(&spec, 0, 1);
        // Lift the whole robot 1 m so that no foot touches the floor.
        for b in spec.handles.bodies.clone() {
            let rb = &mut env.rw.world.bodies[b];
            let mut p = *rb.position();
            p.translation.z += 1.0;
            rb.set_position(p, true);
        }
        let com = |env: &Env| {
            let (mut m, mut z) = (0.0, 0.0);
            for b in &spec.handles.bodies {
                let rb = &env.rw.world.bodies[*b];
                m += rb.mass();
                z += rb.mass() * rb.center_of_mass().z;
            }
            z / m
        };
        let z0 = env.rw.torso().translation().z;
        let mg = spec.handles.total_mass * 9.81;
        let q_def = spec.cfg.robot.q_def.clone();
        let up = Wrench {
            force: rapier3d::math::Vector::new(0.0, 0.0, mg),
            torque: rapier3d::math::Vector::ZERO,
        };
        let mut com0 = 0.0;
        for k in 0..75 {
            // 0.5 s for the unloaded legs to reach q_def, then 1 s measured; the wrench is
            // given in the body frame, so world +z is rotated into it.
            if k == 25 {
                com0 = com(&env);
            }
            let rot = *env.rw.torso().rotation();
            let body = Wrench {
                force: rot.inverse() * up.force,
                torque: up.torque,
            };
            env.simulate(&spec, &q_def, body);
        }
        let dz = com(&env) - com0;
        let vz = env.rw.torso().linvel().z;
        eprintln!("{robot}: m = {:.3} kg, centre of mass dz over 1 s = {dz:.5} m, torso vz = {vz:.5}, tilt {:.3} rad, contacts {}", spec.handles.total_mass, env.rw.torso().rotation().angle_between(rapier3d::math::Rotation::IDENTITY), env.rw.link_contacts());
        // Free fall would drop it g t^2 / 2 = 4.9 m; allow 0.4 % of that (impulse-joint error).
        assert!(
            dz.abs() < 0.02,
            "{robot}: m g upward should hover, moved {dz} m"
        );
        // Without the force it falls about g t^2 / 2 = 4.9 m in 1 s (floor at 1 m below stops it).
        let mut env2 = Env::new(&spec, 0, 1);
        for b in spec.handles.bodies.clone() {
            let rb = &mut env2.rw.world.bodies[b];
            let mut p = *rb.position();
            p.translation.z += 1.0;
            rb.set_position(p, true);
        }
        for _ in 0..10 {
            env2.simulate(&spec, &q_def, Wrench::ZERO);
        }
        let fall = z0 - env2.rw.torso().translation().z;
        // 0.2 s of free fall: g t^2 / 2 = 0.196 m.
        assert!(
            (fall - 0.196).abs() < 0.02,
            "{robot}: free fall of {fall} m in 0.2 s"
        );
    }
}

/// Torques never exceed the limits, even for targets far outside the reachable range.
#[test]
fn torque_limits_hold() {
    let c = EnvConfig::load("go2", "reach").unwrap();
    let spec = EnvSpec::new(c).unwrap();
    let mut env = Env::new(&spec, 0, 1);
    let lim = spec.cfg.robot.torque_limits.clone();
    let mut seen_at_limit = false;
    for k in 0..100 {
        let a: Vec<f32> = (0..12)
            .map(|j| if (j + k) % 2 == 0 { 50.0 } else { -50.0 })
            .collect();
        let mut q_ref = vec![0.0; 12];
        spec.joint_targets(&a, 1.0, &mut q_ref);
        for j in 0..12 {
            assert!(
                q_ref[j] >= spec.q_lo[j] - 1e-6 && q_ref[j] <= spec.q_hi[j] + 1e-6,
                "target outside joint limits"
            );
        }
        env.simulate(&spec, &q_ref, Wrench::ZERO);
        for (t, l) in env.torques().iter().zip(&lim) {
            assert!(t.abs() <= l + 1e-4, "torque {t} over limit {l}");
            seen_at_limit |= (t.abs() - l).abs() < 1e-3;
        }
    }
    assert!(
        seen_at_limit,
        "large errors should saturate some joint at its limit"
    );
}

/// The body-frame wrench is rotated into the world by the torso orientation.
#[test]
fn wrench_frame_rotation() {
    use rapier3d::math::{Rotation, Vector};
    let w = Wrench {
        force: Vector::new(10.0, 0.0, 0.0),
        torque: Vector::new(0.0, 0.0, 2.0),
    };
    let yaw90 = Rotation::from_rotation_z(std::f32::consts::FRAC_PI_2);
    let ww = w.to_world(yaw90);
    assert!((ww.force - Vector::new(0.0, 10.0, 0.0)).length() < 1e-5);
    assert!((ww.torque - Vector::new(0.0, 0.0, 2.0)).length() < 1e-5);
    let pitch90 = Rotation::from_rotation_y(std::f32::consts::FRAC_PI_2);
    let wp = w.to_world(pitch90);
    assert!((wp.force - Vector::new(0.0, 0.0, -10.0)).length() < 1e-5);
    // In simulation: a robot turned 90 deg in yaw pushed along its own +x moves along world +y.
    let mut c = EnvConfig::load("go2", "reach").unwrap();
    c.sim.settle_s = 0.0;
    let spec = EnvSpec::new(c).unwrap();
    let mut env = Env::new(&spec, 0, 1);
    for b in spec.handles.bodies.clone() {
        let rb = &mut env.rw.world.bodies[b];
        let p = *rb.position();
        let mut np = rapier3d::math::Pose::from_rotation(yaw90) * p;
        np.translation.z += 1.0;
        rb.set_position(np, true);
    }
    let q_def = spec.cfg.robot.q_def.clone();
    let mg = spec.handles.total_mass * 9.81;
    let p0 = env.rw.torso().translation();
    for _ in 0..10 {
        let rot = *env.rw.torso().rotation();
        let f = Vector::new(100.0, 0.0, 0.0) + rot.inverse() * Vector::new(0.0, 0.0, mg);
        env.simulate(
            &spec,
            &q_def,
            Wrench {
                force: f,
                torque: Vector::ZERO,
            },
        );
    }
    let d = env.rw.torso().translation() - p0;
    assert!(
        d.y > 0.05 && d.x.abs() < 0.2 * d.y,
        "moved {d:?}, expected along +y"
    );
}

#[test]
fn policy_wrench_matches_eqs_5_to_8() {
    use warl_sim::wrench::{exploration_wrench, policy_wrench};
    // a_scale = 0 -> sigmoid 0.5; lambda_w 0.5; alpha 0.8.
    let a = [1.0, -4.0, 0.0, 0.5, 3.0, -1.0, 0.0];
    let w = policy_wrench(&a, 0.5, 1000.0, 100.0, 0.8);
    let k = 0.5 * 0.8;
    assert!((w.force.x - 1000.0 * 0.5 * k).abs() < 1e-3);
    assert!((w.force.y - 1000.0 * -1.0 * k).abs() < 1e-3); // clipped
    assert!(w.force.z.abs() < 1e-6);
    assert!((w.torque.x - 100.0 * 0.25 * k).abs() < 1e-4);
    assert!((w.torque.y - 100.0 * 1.0 * k).abs() < 1e-4);
    assert!((w.torque.z - 100.0 * -0.5 * k).abs() < 1e-4);
    let e = exploration_wrench(&[1.0, 3.0, -0.4, 0.0, 0.0, 10.0], 0.5, 500.0, 100.0);
    assert_eq!(e.to_array(), [250.0, 500.0, -100.0, 0.0, 0.0, 100.0]);
}

/// The replay with feedback (`ReplayFeedback`): `scale ((1 - b) W_saved(t) + b pi_w(s))`,
/// pi_w's part by eqs. (5)-(8) at the feedback's alpha; b = 0 (or no pi_w action) is the
/// plain replay, b = 1 the closed-loop wrench alone, and past W_saved's end only pi_w's
/// part is left.
#[test]
fn replay_feedback_blends_saved_and_policy_wrench() {
    use std::sync::Arc;
    use warl_sim::wrench::policy_wrench;
    use warl_sim::{ReplayFeedback, WrenchSource};
    let c = EnvConfig::load("go2", "reach").unwrap();
    let spec = EnvSpec::new(c.clone()).unwrap();
    let s = &c.sim;
    let env = Env::new(&spec, 0, 7);
    let saved = Arc::new(vec![[100.0, -20.0, 300.0, 1.0, 2.0, -3.0]]);
    let a = [1.0, -4.0, 0.5, 0.5, 3.0, -1.0, 0.3];
    let closed = policy_wrench(&a, s.lambda_wrench, s.f_max, s.tau_max, 0.8).to_array();
    let at = |share: Option<f32>, action: Option<&[f32]>| {
        let src = WrenchSource::Replay {
            scale: 0.9,
            saved: saved.clone(),
            feedback: share.map(|b| ReplayFeedback {
                share: b,
                alpha: 0.8,
            }),
        };
        env.wrench_for(&spec, &src, action).to_array()
    };
    let close = |x: [f32; 6], y: [f32; 6]| {
        x.iter()
            .zip(y)
            .all(|(p, q)| (p - q).abs() <= 1e-3 * (1.0 + q.abs()))
    };
    let plain = saved[0].map(|w| 0.9 * w);
    assert!(close(at(None, Some(&a)), plain));
    assert!(close(at(Some(0.0), Some(&a)), plain));
    assert!(
        close(at(Some(0.7), None), plain),
        "no pi_w action: the plain replay"
    );
    assert!(close(at(Some(1.0), Some(&a)), closed.map(|w| 0.9 * w)));
    let want: [f32; 6] = std::array::from_fn(|k| 0.9 * (0.75 * saved[0][k] + 0.25 * closed[k]));
    assert!(
        close(at(Some(0.25), Some(&a)), want),
        "{:?} vs {want:?}",
        at(Some(0.25), Some(&a))
    );
    let past_end = WrenchSource::Replay {
        scale: 0.9,
        saved: Arc::new(Vec::new()),
        feedback: Some(ReplayFeedback {
            share: 0.25,
            alpha: 0.8,
        }),
    };
    let w = env.wrench_for(&spec, &past_end, Some(&a)).to_array();
    assert!(close(w, closed.map(|w| 0.9 * 0.25 * w)), "{w:?}");
}

/// A staggered start (`Env::stagger`) runs the clock ahead, but the robot starts from rest,
/// as W_saved was recorded: the replay starts at W_saved's first step, not at the clock's.
#[test]
fn replay_after_a_staggered_start_begins_at_w_saved_first_step() {
    use std::sync::Arc;
    use warl_sim::WrenchSource;
    let c = EnvConfig::load("go2", "reach").unwrap();
    let spec = EnvSpec::new(c).unwrap();
    let saved: Arc<Vec<[f32; 6]>> = Arc::new(
        (0..spec.episode_steps)
            .map(|k| [k as f32 + 1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
            .collect(),
    );
    let src = WrenchSource::Replay {
        scale: 1.0,
        saved,
        feedback: None,
    };
    let mut env = Env::new(&spec, 0, 3);
    let mut seed = 0;
    while env.episode_step() == 0 {
        // Any index whose random start is not step 0 shows it.
        env = Env::new(&spec, 0, 3 + seed);
        env.stagger(&spec);
        seed += 1;
        assert!(seed < 50, "stagger never moved the clock");
    }
    assert_eq!(env.wrench_for(&spec, &src, None).to_array()[0], 1.0);
    env.reset(&spec);
    assert_eq!(env.episode_step(), 0);
    assert_eq!(env.wrench_for(&spec, &src, None).to_array()[0], 1.0);
}

/// `reset_velocity_noise_m_s`: every reset gives the whole robot one horizontal velocity
/// within the bound on top of the settled snapshot's (a rigid motion: the momentum grows by
/// m dv, the joint rates do not change), different per env and per episode; 0 leaves the
/// snapshot as it is. Impulse and multibody joints alike (a multibody's velocities live in
/// its joint coordinates: the push goes to its root's free joint).
#[test]
fn reset_velocity_noise_is_a_bounded_rigid_push() {
    for model in [JointModel::Impulse, JointModel::Multibody] {
        rigid_push(model);
    }
}

fn rigid_push(model: JointModel) {
    let mut c0 = EnvConfig::load("go2", "reach").unwrap();
    c0.sim.joint_model = model;
    let mut c = c0.clone();
    c.task.reset_velocity_noise_m_s = 0.5;
    let spec = EnvSpec::new(c.clone()).unwrap();
    // The same settled snapshot without noise (the build is deterministic).
    let spec0 = EnvSpec::new(c0).unwrap();
    let momentum = |env: &Env| {
        let mut p = rapier3d::math::Vector::ZERO;
        for b in &spec.handles.bodies {
            let rb = &env.rw.world.bodies[*b];
            p += rb.mass() * rb.linvel();
        }
        p
    };
    let joint_rates = |env: &mut Env| {
        let mut q = vec![0.0; spec.num_joints()];
        let mut qd = vec![0.0; spec.num_joints()];
        env.rw.joint_state(&mut q, &mut qd);
        qd
    };
    let mut rest = Env::new(&spec0, 0, 7);
    let (v0, p0, qd0) = (
        rest.rw.torso().linvel(),
        momentum(&rest),
        joint_rates(&mut rest),
    );
    let m = spec.handles.total_mass;
    let mut seen = Vec::new();
    for index in 0..4 {
        let mut env = Env::new(&spec, index, 7);
        for episode in 0..2 {
            if episode > 0 {
                env.reset(&spec);
            }
            let dv = env.rw.torso().linvel() - v0;
            assert!(
                dv.x.abs() <= 0.5 && dv.y.abs() <= 0.5 && dv.z.abs() < 1e-6,
                "{dv:?}"
            );
            let dp = momentum(&env) - p0;
            assert!(
                (dp - m * dv).length() < 1e-3 * m,
                "momentum change {dp:?} vs m dv {:?}",
                m * dv
            );
            let qd = joint_rates(&mut env);
            for (a, b) in qd.iter().zip(&qd0) {
                assert!(
                    (a - b).abs() < 1e-3,
                    "joint rates changed: {qd:?} vs {qd0:?}"
                );
            }
            seen.push(dv);
        }
    }
    for (i, a) in seen.iter().enumerate() {
        for b in &seen[i + 1..] {
            assert!(
                (*a - *b).length() > 1e-4,
                "two starts with the same velocity {a:?}"
            );
        }
    }
    // The push is real motion: 0.1 s later the base has moved along it by at most v t
    // (friction slows it down) and by more than the robot at rest did.
    let q_def = spec.cfg.robot.q_def.clone();
    let run = |spec: &EnvSpec| {
        let mut env = Env::new(spec, 0, 7);
        let (v, x0) = (env.rw.torso().linvel(), env.rw.torso().translation());
        for _ in 0..5 {
            env.simulate(spec, &q_def, Wrench::ZERO);
        }
        (v, env.rw.torso().translation() - x0)
    };
    let (v, moved) = run(&spec);
    let (_, moved0) = run(&spec0);
    let t = 5.0 * spec.cfg.sim.policy_dt();
    let along = (moved - moved0).x;
    assert!(
        along * v.x > 0.0 && along.abs() <= v.x.abs() * t + 0.01,
        "{model:?}: moved {moved:?} (at rest {moved0:?}) in {t} s with v {v:?}"
    );
    // Out-of-range values are refused by name.
    let mut big = c;
    big.task.reset_velocity_noise_m_s = 9.0;
    let err = EnvSpec::new(big).err().expect("9 m/s accepted");
    assert!(
        err.to_string().contains("reset_velocity_noise_m_s"),
        "{err}"
    );
}

/// The episode's peak base height (`EpisodeReport::peak_base_height_m`, what `warl eval`
/// reports for HurdleJump) against physics. Standing under PD it is the start height. With
/// an extra upward torso force of 2 m g for 0.2 s the robot leaves the floor, and from the
/// end of the push its centre of mass flies ballistically: it rises v^2 / 2g more, v its
/// vertical speed then (the torso alone does not: the PD legs trade momentum with it). The
/// push alone lifts the centre of mass g t^2 / 2 + (g t)^2 / 2g = 0.392 m; the legs,
/// straightening from their PD sag as they unload, add a little.
#[test]
fn peak_base_height_is_the_stand_height_or_the_ballistic_apex() {
    let mut c = EnvConfig::load("go2", "reach").unwrap();
    c.task.episode_s = 1.0;
    let m = EnvSpec::new(c.clone()).unwrap().handles.total_mass;
    let g = 9.81f32;
    let push_steps = (0.2 / c.sim.policy_dt()).round() as usize;
    let com = |env: &Env| {
        let (mut m, mut z, mut vz) = (0.0, 0.0, 0.0);
        for b in &env.rw.handles.bodies {
            let rb = &env.rw.world.bodies[*b];
            m += rb.mass();
            z += rb.mass() * rb.center_of_mass().z;
            vz += rb.mass() * rb.linvel().z;
        }
        (z / m, vz / m)
    };
    struct Run {
        z0: f32,
        com0: f32,
        /// The report's peak, and the highest torso height read between steps.
        peak: f32,
        seen: f32,
        com_max: f32,
        /// Centre of mass height and vertical speed when the push ended.
        com_end: (f32, f32),
    }
    let run = |push: Option<f32>| {
        let mut env = warl_sim::VecEnv::new(c.clone(), 1, 1, 3, false).unwrap();
        let z0 = env.envs()[0].rw.torso().translation().z;
        let com0 = com(&env.envs()[0]).0;
        if let Some(f) = push {
            env.set_wrench_source(warl_sim::WrenchSource::Replay {
                scale: 1.0,
                saved: std::sync::Arc::new(vec![[0.0, 0.0, f, 0.0, 0.0, 0.0]; push_steps]),
                feedback: None,
            });
        }
        let a = vec![0.0; env.action_dim()];
        let (mut seen, mut com_max, mut com_end) =
            (f32::NEG_INFINITY, f32::NEG_INFINITY, (0.0, 0.0));
        for k in 1.. {
            let out = env.step(&a).unwrap();
            if let Some(r) = out.episodes.first() {
                return Run {
                    z0,
                    com0,
                    peak: r.peak_base_height_m,
                    seen,
                    com_max,
                    com_end,
                };
            }
            let e = &env.envs()[0];
            seen = seen.max(e.rw.torso().translation().z);
            com_max = com_max.max(com(e).0);
            if k == push_steps {
                com_end = com(e);
            }
        }
        unreachable!()
    };
    let r = run(None);
    eprintln!("standing: start {:.4} m, peak {:.4} m", r.z0, r.peak);
    assert!(
        (r.peak - r.z0).abs() < 0.03,
        "standing peak {} vs start {}",
        r.peak,
        r.z0
    );
    assert!(r.peak >= r.seen, "the peak is the highest of the steps");

    let r = run(Some(2.0 * m * g));
    let (z_end, vz) = r.com_end;
    let flight = vz * vz / (2.0 * g);
    eprintln!(
        "2 m g for 0.2 s: torso start {:.4} peak {:.4} m; centre of mass start {:.4}, at push end {z_end:.4} m moving {vz:.3} m/s, apex {:.4} (ballistic {:.4})",
        r.z0, r.peak, r.com0, r.com_max, z_end + flight
    );
    assert_eq!(r.peak, r.seen, "the peak is the highest of the steps");
    // Sampling at 50 Hz misses the apex by at most g (dt / 2)^2 / 2 = 0.5 mm.
    assert!(
        (r.com_max - (z_end + flight)).abs() < 0.01,
        "centre of mass apex {} m, ballistic {} m",
        r.com_max,
        z_end + flight
    );
    // The peak restarts with each episode: after the pushed one the robot stands again.
    let mut env = warl_sim::VecEnv::new(c.clone(), 1, 1, 3, false).unwrap();
    env.set_wrench_source(warl_sim::WrenchSource::Replay {
        scale: 1.0,
        saved: std::sync::Arc::new(vec![[0.0, 0.0, 2.0 * m * g, 0.0, 0.0, 0.0]; push_steps]),
        feedback: None,
    });
    let a = vec![0.0; env.action_dim()];
    let mut peaks = Vec::new();
    while peaks.len() < 2 {
        let out = env.step(&a).unwrap();
        if let Some(e) = out.episodes.first() {
            peaks.push(e.peak_base_height_m);
            env.set_wrench_source(warl_sim::WrenchSource::None);
        }
    }
    assert!(peaks[0] > r.z0 + 0.3, "pushed episode peak {}", peaks[0]);
    assert!(
        (peaks[1] - r.z0).abs() < 0.03,
        "the next episode stands: peak {} vs start {}",
        peaks[1],
        r.z0
    );
    let rise = r.com_max - r.com0;
    assert!(
        (0.392..0.392 + 0.1).contains(&rise),
        "centre of mass rose {rise} m: the push alone gives 0.392 m"
    );
}

/// The foothold counter (IslandTraverse's eval): feet resting on a box marked as a foothold
/// count, feet on an unmarked one do not. Here the flat floor itself is marked.
#[test]
fn feet_on_a_marked_foothold_are_counted() {
    use warl_sim::physics::RobotWorld;
    use warl_sim::terrain::Terrain;
    let c = cfg("go2", JointModel::Impulse);
    let q_def = c.robot.q_def.clone();
    let flat = Terrain::new(&warl_sim::config::TerrainConfig::Flat { half_extent: 5.0 }).unwrap();
    let marked = Terrain {
        footholds: vec![0],
        ..flat.clone()
    };
    for (terrain, want_feet) in [(&flat, false), (&marked, true)] {
        let mut rw = RobotWorld::build(&c.robot, &c.sim, terrain, &q_def).unwrap();
        for _ in 0..100 {
            rw.step();
        }
        let on = rw.feet_on_footholds();
        assert!(rw.foot_contacts() > 0, "the robot stands on the floor");
        if want_feet {
            assert_eq!(
                on,
                rw.foot_contacts(),
                "every foot on the floor is on the foothold"
            );
        } else {
            assert_eq!(on, 0);
        }
    }
}

/// The pictures' outlines (`RobotWorld::outlines`) are the collision shapes seen in the view
/// plane: the settled Go2's trunk box is 2 x 0.1881 m long and 2 x 0.057 m tall seen from
/// the side, 2 x 0.04675 m wide from the front, its feet 0.022 m spheres; one outline per
/// collider, painted far to near.
#[test]
fn outlines_are_the_collision_shapes_in_the_view_plane() {
    let c = EnvConfig::load("go2", "reach").unwrap();
    let spec = EnvSpec::new(c).unwrap();
    let env = Env::new(&spec, 0, 1);
    let extent = |pts: &[[f32; 2]], k: usize| {
        let lo = pts.iter().map(|p| p[k]).fold(f32::MAX, f32::min);
        let hi = pts.iter().map(|p| p[k]).fold(f32::MIN, f32::max);
        hi - lo
    };
    let side = env.rw.outlines([1.0, 0.0, 0.0], [0.0, 0.0, 1.0], 64);
    let h = &env.rw.handles;
    assert_eq!(side.len(), h.link_colliders.len() + h.foot_colliders.len());
    assert_eq!(side.iter().filter(|o| o.foot).count(), 4);
    assert!(side.windows(2).all(|w| w[0].depth <= w[1].depth));
    let trunk = side.iter().find(|o| o.torso).expect("a trunk outline");
    // The settled stand is level to a few degrees: the box's projection is its size.
    assert!(
        (extent(&trunk.points, 0) - 0.3762).abs() < 0.01,
        "{trunk:?}"
    );
    assert!((extent(&trunk.points, 1) - 0.114).abs() < 0.02, "{trunk:?}");
    for f in side.iter().filter(|o| o.foot) {
        assert!((extent(&f.points, 0) - 0.044).abs() < 1e-3, "{f:?}");
        assert!((extent(&f.points, 1) - 0.044).abs() < 1e-3, "{f:?}");
    }
    let front = env.rw.outlines([0.0, 1.0, 0.0], [0.0, 0.0, 1.0], 64);
    let trunk = front.iter().find(|o| o.torso).unwrap();
    assert!(
        (extent(&trunk.points, 0) - 0.0935).abs() < 0.01,
        "{trunk:?}"
    );
    // The feet stand on the floor (z 0): their lowest points within a few mm of it.
    for f in front.iter().filter(|o| o.foot) {
        let low = f.points.iter().map(|p| p[1]).fold(f32::MAX, f32::min);
        assert!(low.abs() < 0.01, "foot bottom at {low}");
    }
}

/// IslandTraverse's layout admits a Go2 stance on its two footholds (issue 16: the paper gives
/// "two 0.2 m square footholds" and no positions; ours sit on y = 0, x one third and two thirds
/// into the gap, 0.467 m apart). At q_def the feet miss the islands (the foot track is wider
/// than the 0.2 m square), so the check searches a stance: hips turned in by `a`, front thighs
/// forward and rear thighs back by `b`, rear feet on the first island and front feet on the
/// second. The best stance must put every foot centre at least 2 cm inside its square, and the
/// robot placed there must stand on the islands under PD for 2 s: all four feet on footholds,
/// no link touching the terrain, the base within 5 cm of where it started.
#[test]
fn go2_can_stand_on_the_two_footholds() {
    use warl_sim::config::TerrainConfig;
    use warl_sim::physics::{Actuation, RobotWorld};
    use warl_sim::terrain::Terrain;
    let c = EnvConfig::load("go2", "island-traverse").unwrap();
    let TerrainConfig::Islands {
        foothold_size,
        footholds,
        ..
    } = c.task.terrain.clone()
    else {
        panic!("island-traverse has an islands terrain");
    };
    assert_eq!(footholds.len(), 2);
    let flat = Terrain::new(&TerrainConfig::Flat { half_extent: 5.0 }).unwrap();
    let half = foothold_size / 2.0;
    // Feet in action order FL, FR, RL, RR; the base at the origin.
    let feet_at = |q: &[f32]| -> Vec<[f32; 2]> {
        let rw = RobotWorld::build(&c.robot, &c.sim, &flat, q).unwrap();
        (rw.handles.foot_colliders.iter())
            .map(|h| {
                // From the parent body: a collider's own pose syncs only at the next step.
                let col = &rw.world.colliders[*h];
                let local = col.position_wrt_parent().unwrap().translation;
                let p = rw.world.bodies[col.parent().unwrap()]
                    .position()
                    .transform_point(local);
                [p.x, p.y]
            })
            .collect()
    };
    // Smallest distance of a foot centre inside its square (negative: outside), with the
    // base shifted by `shift` in x so that the rear and front pairs centre on the islands.
    let margin = |feet: &[[f32; 2]]| -> (f32, f32) {
        let rear = (feet[2][0] + feet[3][0]) / 2.0;
        let front = (feet[0][0] + feet[1][0]) / 2.0;
        let shift = (footholds[0] + footholds[1]) / 2.0 - (rear + front) / 2.0;
        let m = (feet.iter().enumerate())
            .map(|(i, f)| {
                let island = if i < 2 { footholds[1] } else { footholds[0] };
                (half - (f[0] + shift - island).abs()).min(half - f[1].abs())
            })
            .fold(f32::MAX, f32::min);
        (m, shift)
    };
    let pose = |a: f32, b: f32| -> Vec<f32> {
        let mut q = c.robot.q_def.clone();
        for leg in 0..4 {
            let left = leg % 2 == 0;
            let front = leg < 2;
            q[3 * leg] += if left { -a } else { a };
            q[3 * leg + 1] += if front { -b } else { b };
        }
        q
    };
    let (m_def, _) = margin(&feet_at(&c.robot.q_def));
    // The widest track that fits (hips turned in least) is the steadiest under PD alone.
    let mut best = (f32::MIN, 0.0, 0.0, 0.0);
    'turn: for ai in 0..=10 {
        for bi in -6..=6 {
            let (a, b) = (0.05 * ai as f32, 0.05 * bi as f32);
            let (m, shift) = margin(&feet_at(&pose(a, b)));
            if m > best.0 {
                best = (m, a, b, shift);
            }
        }
        if best.0 >= 0.02 {
            break 'turn;
        }
    }
    let (m, a, b, shift) = best;
    eprintln!(
        "q_def: feet {m_def:.3} m inside the islands; best stance a = {a} rad, b = {b} rad: {m:.3} m"
    );
    assert!(
        m_def < 0.0,
        "at q_def the feet already stand on the islands ({m_def} m)"
    );
    assert!(
        m >= 0.02,
        "no stance puts every foot 2 cm inside a foothold: best {m} m"
    );

    // The robot placed over the islands at that stance stands there under PD.
    let islands = Terrain::new(&c.task.terrain).unwrap();
    let q_ref = pose(a, b);
    let mut rw = RobotWorld::build(&c.robot, &c.sim, &islands, &q_ref).unwrap();
    for h in rw.handles.bodies.clone() {
        let rb = &mut rw.world.bodies[h];
        let mut p = rb.translation();
        p.x += shift;
        rb.set_translation(p, true);
    }
    let z0 = rw.torso().translation().z;
    rw.hold_pd(
        &Actuation::from_robot(&c.robot),
        &q_ref,
        (2.0 / c.sim.dt) as usize,
    );
    let z = rw.torso().translation().z;
    eprintln!(
        "on the islands: base {z0:.3} -> {z:.3} m, feet on footholds {}",
        rw.feet_on_footholds()
    );
    assert_eq!(
        rw.feet_on_footholds(),
        4,
        "every foot on a foothold after 2 s"
    );
    assert_eq!(rw.link_contacts(), 0, "no link touches the terrain");
    assert!(
        (z - z0).abs() < 0.05,
        "the base sank or rose: {z0} -> {z} m"
    );
}

/// A robot file's `joint_model` overrides configs/sim.toml, and with multibody joints its
/// `armature` (reflected rotor inertia) is real inertia: the same PD step spins a loaded calf
/// up more slowly than without it (2.50 against 2.97 rad/s after 20 ms at 0.01). The MJCF's
/// `<joint armature>` reaches rapier the same way. Armature with impulse joints, a wrong
/// count, or a value that is no joint model are refused by name.
#[test]
fn a_robot_file_can_ask_for_multibody_joints_and_armature() {
    let dir = std::env::temp_dir().join(format!("warl-armature-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let robots = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/robots");
    let xml = std::fs::read_to_string(format!("{robots}/go2.xml")).unwrap();
    let hinge = r#"<joint type="hinge" axis="0 1 0"/>"#;
    assert!(xml.contains(hinge), "go2.xml's default joint changed");
    std::fs::write(dir.join("go2.xml"), &xml).unwrap();
    let heavy_xml = xml.replace(hinge, &hinge.replace("/>", " armature=\"0.01\"/>"));
    std::fs::write(dir.join("go2-heavy.xml"), heavy_xml).unwrap();
    let toml = std::fs::read_to_string(format!("{robots}/go2.toml")).unwrap();
    let write = |name: &str, mjcf: &str, extra: &str| {
        let t = toml.replace("mjcf = \"go2.xml\"", &format!("mjcf = \"{mjcf}\""));
        let path = dir.join(format!("{name}.toml"));
        std::fs::write(&path, format!("{t}\n{extra}\n")).unwrap();
        path.to_str().unwrap().to_string()
    };
    let multibody = "joint_model = \"multibody\"";
    let rotors = format!("{multibody}\narmature = [{}]", ["0.01"; 12].join(", "));
    let calf_rate = |robot: &str| {
        let c = EnvConfig::load(robot, "reach").unwrap();
        assert_eq!(c.sim.joint_model, JointModel::Multibody, "{robot}");
        let spec = EnvSpec::new(c).unwrap();
        let mut env = Env::new(&spec, 0, 1);
        let mut q_ref = spec.cfg.robot.q_def.clone();
        q_ref[2] += 0.5; // FL calf
        env.simulate(&spec, &q_ref, Wrench::ZERO);
        let n = spec.num_joints();
        let (mut q, mut qd) = (vec![0.0; n], vec![0.0; n]);
        env.rw.joint_state(&mut q, &mut qd);
        qd[2]
    };
    let light = calf_rate(&write("light", "go2.xml", multibody));
    let heavy = calf_rate(&write("heavy", "go2.xml", &rotors));
    let heavy_mjcf = calf_rate(&write("heavy-mjcf", "go2-heavy.xml", multibody));
    assert!(
        light > 0.0 && heavy > 0.0 && heavy < 0.9 * light,
        "calf rate with armature {heavy} rad/s, without {light}"
    );
    assert!(
        (heavy - heavy_mjcf).abs() < 1e-4,
        "the TOML's armature {heavy} and the MJCF's {heavy_mjcf} differ"
    );
    let refused = |extra: &str, field: &str| {
        let r = write("bad", "go2.xml", extra);
        let err = EnvConfig::load(&r, "reach")
            .and_then(EnvSpec::new)
            .err()
            .unwrap_or_else(|| panic!("accepted: {extra}"));
        assert!(err.to_string().contains(field), "{extra}: {err}");
    };
    refused("joint_model = \"rigid\"", "joint_model");
    refused(
        &format!("armature = [{}]", ["0.01"; 12].join(", ")),
        "armature",
    );
    refused(&format!("{multibody}\narmature = [0.01]"), "armature");
    refused(
        &format!("{multibody}\narmature = [{}]", ["-0.01"; 12].join(", ")),
        "armature",
    );
    std::fs::remove_dir_all(&dir).ok();
}
