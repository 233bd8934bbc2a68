//! Domain randomisation in real rapier worlds: each field changes the physics it names,
//! draws are per episode, and a config without it runs exactly as before.

use warl_sim::randomization::Push;
use warl_sim::{EnvConfig, Randomization, VecEnv};

/// Go2 holding q_def (zero joint actions) for `steps` policy steps from a start velocity of
/// up to `noise` m/s; returns each robot's base (x, y, z) at the end.
fn hold(r: Randomization, noise: f32, steps: usize, envs: usize) -> (VecEnv, Vec<[f32; 3]>) {
    let mut c = EnvConfig::load("go2", "reach").unwrap();
    c.task.reset_velocity_noise_m_s = noise;
    c.task.episode_s = 10.0;
    c.sim.randomization = r;
    c.sim.validate().unwrap();
    let mut env = VecEnv::new(c, envs, 1, 5, false).unwrap();
    let a = vec![0.0; envs * env.action_dim()];
    for _ in 0..steps {
        env.step(&a).unwrap();
    }
    let p = env
        .envs()
        .iter()
        .map(|e| e.rw.torso().translation().to_array())
        .collect();
    (env, p)
}

#[test]
fn off_changes_nothing() {
    let (env_a, a) = hold(Randomization::default(), 0.3, 30, 3);
    let (_, b) = hold(Randomization::default(), 0.3, 30, 3);
    assert_eq!(a, b);
    // A fixed draw at 1.0 motor strength is the nominal PD law exactly, and a fixed
    // interval draws nothing from the episode's random stream.
    let fixed = Randomization {
        motor_strength: Some([1.0, 1.0]),
        ..Default::default()
    };
    let (env_c, c) = hold(fixed, 0.3, 30, 3);
    assert_eq!(a, c);
    assert_eq!(env_a.observations(), env_c.observations());
}

#[test]
fn weak_motors_sag_the_stance() {
    let (_, nominal) = hold(Randomization::default(), 0.0, 50, 1);
    let weak = Randomization {
        motor_strength: Some([0.4, 0.4]),
        ..Default::default()
    };
    let (env, sagged) = hold(weak, 0.0, 50, 1);
    assert_eq!(env.envs()[0].episode_physics().motor_strength, 0.4);
    assert!(
        sagged[0][2] < nominal[0][2] - 0.01,
        "base {} with 0.4 x the PD torque, {} nominal",
        sagged[0][2],
        nominal[0][2]
    );
}

#[test]
fn soft_terrain_contacts_let_the_feet_sink() {
    let (_, nominal) = hold(Randomization::default(), 0.0, 50, 1);
    let soft = Randomization {
        contact_frequency: Some([5.0, 5.0]),
        contact_damping: Some([1.0, 1.0]),
        ..Default::default()
    };
    let (env, sunk) = hold(soft, 0.0, 50, 1);
    let p = env.envs()[0].episode_physics();
    assert_eq!(
        (p.contact_frequency, p.contact_damping),
        (Some(5.0), Some(1.0))
    );
    assert!(
        sunk[0][2] < nominal[0][2] - 0.005,
        "base {} on 5 Hz contacts, {} on rapier's nominal 60 Hz",
        sunk[0][2],
        nominal[0][2]
    );
}

#[test]
fn low_friction_lets_a_moving_robot_slide() {
    // The same start velocities (fixed intervals draw nothing), different friction.
    let slide = |mu: f32| {
        let r = Randomization {
            friction: Some([mu, mu]),
            ..Default::default()
        };
        let (env, p) = hold(r, 0.5, 25, 2);
        let s = env.spec.start_p;
        p.iter()
            .map(|a| ((a[0] - s.x).powi(2) + (a[1] - s.y).powi(2)).sqrt())
            .sum::<f32>()
    };
    let (icy, grippy) = (slide(0.02), slide(1.5));
    assert!(
        icy > grippy + 0.05,
        "travel on friction 0.02: {icy} m, on 1.5: {grippy} m"
    );
}

#[test]
fn draws_are_per_episode_and_pushes_move_the_robot() {
    let r = Randomization {
        friction: Some([0.3, 1.3]),
        motor_strength: Some([0.8, 1.2]),
        ..Default::default()
    };
    let mut c = EnvConfig::load("go2", "reach").unwrap();
    c.task.episode_s = 0.1; // 5 policy steps
    c.sim.randomization = r.clone();
    let mut env = VecEnv::new(c, 4, 1, 9, false).unwrap();
    let a = vec![0.0; 4 * env.action_dim()];
    let mut seen = Vec::new();
    for _ in 0..4 {
        for _ in 0..5 {
            env.step(&a).unwrap();
        }
        for e in env.envs() {
            let p = e.episode_physics();
            let mu = p.friction.unwrap();
            assert!((0.3..=1.3).contains(&mu) && (0.8..=1.2).contains(&p.motor_strength));
            seen.push(mu);
        }
    }
    seen.sort_by(f32::total_cmp);
    seen.dedup();
    assert!(
        seen.len() >= 12,
        "16 episodes drew {} frictions",
        seen.len()
    );

    let push = Randomization {
        push: Some(Push {
            interval_s: 0.2,
            max_velocity_m_s: 1.0,
        }),
        ..Default::default()
    };
    let (_, still) = hold(Randomization::default(), 0.0, 60, 2);
    let (_, pushed) = hold(push, 0.0, 60, 2);
    let moved: f32 = pushed
        .iter()
        .zip(&still)
        .map(|(a, b)| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt())
        .sum();
    assert!(moved > 0.05, "pushes moved the robots {moved} m in all");
}
