//! Reward terms against hand-computed values, success criteria, observations, terrain.

// Expected values are written as `weight * term`, as in Tables II-III.
#![allow(clippy::neg_multiply, clippy::needless_range_loop)]

use rapier3d::math::{Rotation, Vector};
use rapier3d::prelude::*;
use warl_sim::config::{RewardConfig, TaskConfig, TaskKind, TerrainConfig};
use warl_sim::task::{self, RobotState, Target};
use warl_sim::terrain::Terrain;
use warl_sim::{EnvConfig, Wrench};

fn psi(x: f32, l: f32) -> f32 {
    (-(x * x) / (l * l)).exp()
}

fn state<'a>(p: Vector, rot: Rotation, q: &'a [f32], q_def: &'a [f32]) -> RobotState<'a> {
    RobotState {
        p,
        rot,
        v_body: Vector::new(0.1, 0.0, 0.0),
        w_body: Vector::new(0.0, 1.0, 2.0),
        q,
        qd: q,
        q_def,
        n_contact: 2,
        wrench: Wrench {
            force: Vector::new(100.0, 0.0, 0.0),
            torque: Vector::new(0.0, 3.0, 0.0),
        },
        t: 1.0,
    }
}

#[test]
fn goal_reward_terms_match_table_ii() {
    let w = RewardConfig::embedded().unwrap();
    let q = [0.3, 0.0];
    let qd = [0.0, 0.4];
    let rot = Rotation::from_rotation_z(0.5);
    let s = state(Vector::new(1.0, 0.0, 0.3), rot, &q, &qd);
    let target = Target {
        p: Vector::new(2.0, 0.0, 0.3),
        rot: Rotation::IDENTITY,
        stay: false,
        angle: 0.0,
        z_star: 0.3,
        command: [0.0; task::COMMAND_DIM],
    };
    let w_cur = w.w_cur(1000);
    assert!((w_cur - 0.01f32.powf(0.9999f32.powi(1000))).abs() < 1e-6);
    let mut out = [0.0; 6];
    task::reward_terms(TaskKind::Goal, &s, &target, 0.0, &w, w_cur, true, &mut out);
    let d = 1.0f32;
    let th = 0.5f32; // yaw error
    let e_dof = 0.5f32; // |(0.3, -0.4)|
    let pi = std::f32::consts::PI;
    let expect = [
        1.0 * (psi(d, 0.5) - d * d / 25.0),
        -1.0 * (th / pi).powi(2) * psi(d, 0.1),
        1.0 * psi(e_dof, 1.0) * psi(d, 0.1) * psi(th, pi / 2.0),
        -0.03 * 5.0 * w_cur,
        -5.0 * 2.0 * w_cur,
        -1e-5 * (100.0f32 * 100.0 + 100.0 * 9.0) * w_cur,
    ];
    for (i, (a, b)) in out.iter().zip(expect).enumerate() {
        assert!(
            (a - b).abs() < 1e-5 * (1.0 + b.abs()),
            "term {} = {a}, expected {b}",
            task::GOAL_TERMS[i]
        );
    }
    // The no-wrench-reward ablation zeroes only that term.
    let mut out2 = [0.0; 6];
    task::reward_terms(
        TaskKind::Goal,
        &s,
        &target,
        0.0,
        &w,
        w_cur,
        false,
        &mut out2,
    );
    assert_eq!(out2[5], 0.0);
    assert_eq!(out2[..5], out[..5]);
}

#[test]
fn dynamic_reward_terms_match_table_iii() {
    let w = RewardConfig::embedded().unwrap();
    let q = [0.0];
    let qd = [0.0];
    let pi = std::f32::consts::PI;
    // Upright, 0.05 m above z*, having turned 1.5 pi of the 2 pi backflip.
    let s = state(Vector::new(0.0, 0.0, 0.35), Rotation::IDENTITY, &q, &qd);
    let target = Target {
        p: Vector::new(0.0, 0.0, 0.3),
        rot: Rotation::IDENTITY,
        stay: false,
        angle: 2.0 * pi,
        z_star: 0.3,
        command: [0.0; task::COMMAND_DIM],
    };
    let theta = 1.5 * pi;
    let mut out = [0.0; 7];
    task::reward_terms(
        TaskKind::Backflip,
        &s,
        &target,
        theta,
        &w,
        1.0,
        true,
        &mut out,
    );
    let a = psi(0.5 * pi, pi / 8.0);
    let expect = [
        a,
        a * psi(0.05, 0.1),
        psi(0.0, 0.5) * a * psi(0.0, pi / 8.0),
        -0.03 * (0.0 + 4.0), // omega_xz: (0, _, 2)
        -0.3 * 0.0,          // |g_y| upright
        -5.0 * 2.0,
        -1e-5 * (10000.0 + 900.0),
    ];
    for (i, (x, y)) in out.iter().zip(expect).enumerate() {
        assert!(
            (x - y).abs() < 1e-5 * (1.0 + y.abs()),
            "term {} = {x}, expected {y}",
            task::DYNAMIC_TERMS[i]
        );
    }
    let mut roll = [0.0; 7];
    let tilted = state(
        Vector::new(0.0, 0.0, 0.35),
        Rotation::from_rotation_x(0.3),
        &q,
        &qd,
    );
    task::reward_terms(
        TaskKind::BarrelRoll,
        &tilted,
        &target,
        theta,
        &w,
        1.0,
        true,
        &mut roll,
    );
    assert!(
        (roll[3] - -0.03 * (1.0 + 4.0)).abs() < 1e-5,
        "omega_yz zeroes x"
    );
    // Pure roll leaves g_x = 0: the barrel roll's no-tilt term is zero.
    assert!(roll[4].abs() < 1e-6);
}

#[test]
fn success_criteria() {
    let t = TaskConfig::embedded("hurdle-jump").unwrap();
    let q = [0.0];
    let target = Target {
        p: Vector::new(2.0, 0.0, 0.3),
        rot: Rotation::IDENTITY,
        stay: false,
        angle: 0.0,
        z_star: 0.3,
        command: [0.0; task::COMMAND_DIM],
    };
    let ok = |p: Vector, r: Rotation| {
        task::success(TaskKind::Goal, &t, &state(p, r, &q, &q), &target, 0.0)
    };
    assert!(ok(
        Vector::new(1.85, 0.0, 0.3),
        Rotation::from_rotation_z(0.7)
    ));
    assert!(
        !ok(Vector::new(1.79, 0.0, 0.3), Rotation::IDENTITY),
        "0.21 m away"
    );
    assert!(
        !ok(
            Vector::new(2.0, 0.0, 0.3),
            Rotation::from_rotation_z(46f32.to_radians())
        ),
        "46 deg"
    );
    let d = TaskConfig::embedded("backflip").unwrap();
    let tgt = Target {
        p: Vector::new(0.0, 0.0, 0.3),
        rot: Rotation::IDENTITY,
        stay: false,
        angle: std::f32::consts::TAU,
        z_star: 0.3,
        command: [0.0; task::COMMAND_DIM],
    };
    let okd = |z: f32, theta: f32| {
        task::success(
            TaskKind::Backflip,
            &d,
            &state(Vector::new(0.0, 0.0, z), Rotation::IDENTITY, &q, &q),
            &tgt,
            theta,
        )
    };
    assert!(okd(0.35, std::f32::consts::TAU - 0.3));
    assert!(!okd(0.35, std::f32::consts::TAU - 0.4), "23 deg short");
    assert!(!okd(0.41, std::f32::consts::TAU), "0.11 m high");
    assert!(!okd(0.3, 0.0), "no flip");

    // The failure reason names the criterion that was missed.
    use warl_sim::Failure;
    let why = |p: Vector, r: Rotation| {
        task::failure(TaskKind::Goal, &t, &state(p, r, &q, &q), &target, 0.0)
    };
    let turned = Rotation::from_rotation_z(46f32.to_radians());
    assert_eq!(why(Vector::new(1.85, 0.0, 0.3), Rotation::IDENTITY), None);
    assert_eq!(
        why(Vector::new(1.79, 0.0, 0.3), Rotation::IDENTITY),
        Some(Failure::Position)
    );
    assert_eq!(
        why(Vector::new(2.0, 0.0, 0.3), turned),
        Some(Failure::Orientation)
    );
    assert_eq!(
        why(Vector::new(1.0, 0.0, 0.3), turned),
        Some(Failure::PositionAndOrientation)
    );
    assert_eq!(
        why(Vector::new(f32::NAN, 0.0, 0.3), Rotation::IDENTITY),
        Some(Failure::Position)
    );
    let whyd = |z: f32, theta: f32| {
        task::failure(
            TaskKind::Backflip,
            &d,
            &state(Vector::new(0.0, 0.0, z), Rotation::IDENTITY, &q, &q),
            &tgt,
            theta,
        )
    };
    assert_eq!(whyd(0.35, 0.0), Some(Failure::Rotation));
    assert_eq!(whyd(0.41, std::f32::consts::TAU), Some(Failure::Height));
    assert_eq!(whyd(0.5, 0.0), Some(Failure::RotationAndHeight));
    for kind in [TaskKind::Goal, TaskKind::Backflip] {
        let names: Vec<_> = Failure::all(kind).iter().map(|f| f.name()).collect();
        assert_eq!(names.len(), 5, "{names:?}");
    }
}

#[test]
fn observation_sizes_follow_sec_iv_c() {
    assert_eq!(task::obs_dims(TaskKind::Goal, 12), (31, 196));
    assert_eq!(task::obs_dims(TaskKind::Backflip, 12), (31, 5));
    assert_eq!(task::obs_dims(TaskKind::Goal, 13), (33, 196));
    let c = EnvConfig::load("go2", "hurdle-jump").unwrap();
    let env = warl_sim::VecEnv::new(c, 2, 1, 0, false).unwrap();
    assert_eq!(env.obs_dim(), 227);
    let o = &env.observations()[..227];
    // Projected gravity of an upright robot is (0, 0, -1).
    assert!((o[5] + 1.0).abs() < 0.02, "g_z = {}", o[5]);
    // Delta p to the goal 2 m ahead (or 0 when staying); scan under the base is -z.
    assert!(o[31] > 1.9 || o[31].abs() < 0.05, "dp_x = {}", o[31]);
    let centre = 31 + 6 + (17 / 2) * 11 + 11 / 2;
    assert!((o[centre] + env.envs()[0].rw.torso().translation().z).abs() < 1e-4);
    // The hurdle at x = 1 is not within the 0.8 m scan of a robot at x = 0 ...
    assert!(o[37..37 + 187].iter().all(|h| *h < 0.0));
}

/// The command a real robot is given (the student's input): the goal offset in the start
/// heading frame, 0 when staying; the number of turns for a dynamic task.
#[test]
fn commands_say_where_to_go_and_are_zero_when_staying() {
    let c = EnvConfig::load("go2", "ledge-jump").unwrap();
    let env = warl_sim::VecEnv::new(c, 64, 1, 3, false).unwrap();
    let cmd = env.commands();
    assert_eq!(cmd.len(), 64 * task::COMMAND_DIM);
    let (mut goals, mut stays) = (0, 0);
    for (e, c) in env.envs().iter().zip(cmd.chunks(task::COMMAND_DIM)) {
        if e.target().stay {
            stays += 1;
            assert!(c.iter().all(|v| v.abs() < 1e-5), "stay: {c:?}");
        } else {
            goals += 1;
            // LedgeJump: the goal is 2 m ahead, on the 0.5 m ledge (in the start heading
            // frame, which the settled robot holds to within a milliradian).
            assert!((c[0] - 2.0).abs() < 1e-3 && c[1].abs() < 1e-2, "{c:?}");
            assert!((c[2] - 0.5).abs() < 1e-3, "ledge height: {c:?}");
        }
    }
    assert!(goals > 0 && stays > 0, "goals {goals}, stays {stays}");
    // A reset draws a new episode, and its command with it.
    let mut env = env;
    let spec = env.spec.clone();
    for e in env.envs_mut() {
        e.reset(&spec);
    }
    let again = env.commands();
    assert_ne!(again, cmd, "64 new draws with the same stays");
    for (e, c) in env.envs().iter().zip(again.chunks(task::COMMAND_DIM)) {
        assert_eq!(e.target().stay, c[0].abs() < 1e-5, "{c:?}");
    }
    let c = EnvConfig::load("go2", "backflip").unwrap();
    let env = warl_sim::VecEnv::new(c, 32, 1, 3, false).unwrap();
    for (e, c) in env
        .envs()
        .iter()
        .zip(env.commands().chunks(task::COMMAND_DIM))
    {
        let turns = if e.target().stay { 0.0 } else { 1.0 };
        assert_eq!(c, [turns, 0.0, 0.0]);
    }
}

#[test]
fn phase_variable_uses_seconds() {
    assert_eq!(task::phase_variable(0.0), 0.0);
    assert!((task::phase_variable(1.0) - 0.5).abs() < 1e-6);
    assert!(task::phase_variable(2.0) > 0.88);
}

/// Exact height queries agree with rapier ray casts against the same boxes.
#[test]
fn terrain_heights_match_ray_casts() {
    let tasks = [
        "hurdle-jump",
        "ledge-jump",
        "gap-leap",
        "island-traverse",
        "backflip",
    ];
    for name in tasks {
        let t = TaskConfig::embedded(name).unwrap();
        let terrain = Terrain::new(&t.terrain).unwrap();
        let mut world = PhysicsWorld::new();
        terrain.insert(&mut world.colliders, InteractionGroups::all(), 1.0);
        world.step(); // fills the broad phase the query pipeline reads
        let mut checked = 0;
        for ix in 0..97 {
            for iy in 0..13 {
                // Offsets avoid rays exactly on box edges.
                let x = -3.7 + ix as f32 * 0.0937;
                let y = -2.9 + iy as f32 * 0.453;
                let h = terrain.height(x, y);
                let ray = Ray::new(Vector::new(x, y, 5.0), Vector::new(0.0, 0.0, -1.0));
                let hit = world.cast_ray(&ray, 20.0, true, QueryFilter::default());
                let rh = hit
                    .map(|(_, toi)| 5.0 - toi)
                    .unwrap_or(warl_sim::terrain::VOID_HEIGHT);
                assert!(
                    (rh - h).abs() < 1e-4,
                    "{name} at ({x}, {y}): ray {rh}, query {h}"
                );
                checked += 1;
            }
        }
        assert!(checked > 1000);
    }
    // The features are where the paper puts them.
    let hurdle = Terrain::new(&TaskConfig::embedded("hurdle-jump").unwrap().terrain).unwrap();
    assert_eq!(hurdle.height(1.0, 0.0), 0.5);
    assert_eq!(hurdle.height(0.5, 0.0), 0.0);
    let ledge = Terrain::new(&TaskConfig::embedded("ledge-jump").unwrap().terrain).unwrap();
    assert_eq!(ledge.height(2.0, 0.0), 0.5);
    let gap = Terrain::new(&TaskConfig::embedded("gap-leap").unwrap().terrain).unwrap();
    assert_eq!(gap.height(1.0, 0.0), -1.0);
    assert_eq!(gap.height(2.0, 0.0), 0.0);
    let isl = Terrain::new(&TaskConfig::embedded("island-traverse").unwrap().terrain).unwrap();
    assert_eq!(isl.height(0.9667, 0.0), 0.0);
    assert_eq!(isl.height(1.2, 0.0), -1.0);
    assert_eq!(
        isl.height(0.9667, 0.15),
        -1.0,
        "footholds are 0.2 m squares"
    );
}

#[test]
fn bad_configs_name_the_field() {
    let bad = TaskConfig::from_toml("name='x'\nkind='goal'\nstay_probability=1.5\nepisode_s=4\nterrain={type='flat', half_extent=5}").unwrap_err();
    assert!(bad.to_string().contains("stay_probability"), "{bad}");
    let unknown = TaskConfig::from_toml("name='x'\nkind='goal'\nstay_probability=0.1\nepisode_s=4\nbogus=1\nterrain={type='flat', half_extent=5}").unwrap_err();
    assert!(unknown.to_string().contains("bogus"), "{unknown}");
    let t = TerrainConfig::Gap {
        start: 0.5,
        width: -1.0,
        depth: 1.0,
    };
    assert!(Terrain::new(&t)
        .unwrap_err()
        .to_string()
        .contains("terrain.width"));
    let mut r = warl_sim::RobotConfig::embedded("go2").unwrap();
    r.kp.pop();
    assert!(r.validate().unwrap_err().to_string().contains("kp"));
    let mut r = warl_sim::RobotConfig::embedded("go2").unwrap();
    r.joints[0] = "no_such_joint".into();
    let c = EnvConfig {
        robot: r,
        ..EnvConfig::load("go2", "reach").unwrap()
    };
    let e = warl_sim::EnvSpec::new(c).err().unwrap().to_string();
    assert!(e.contains("no_such_joint"), "{e}");
    let e = EnvConfig::load("go3", "reach").unwrap_err().to_string();
    assert!(e.contains("go3") && e.contains("go2"), "{e}");
}

/// `rewards.target_rate` (not in the paper): off, a run's terms are Table II's six; on, a
/// seventh term weighs the joint targets' change per policy step, first against q_def.
#[test]
fn target_rate_weighs_the_change_of_the_joint_targets() {
    let off = EnvConfig::load("go2", "hurdle-jump").unwrap();
    assert_eq!(off.rewards.target_rate, 0.0, "the paper's rule by default");
    assert_eq!(
        warl_sim::VecEnv::new(off, 1, 1, 0, false)
            .unwrap()
            .term_names(),
        task::GOAL_TERMS
    );
    let mut c = EnvConfig::load("go2", "hurdle-jump").unwrap();
    c.rewards.target_rate = -0.05;
    let dt = c.sim.policy_dt();
    let q_def = c.robot.q_def.clone();
    let mut env = warl_sim::VecEnv::new(c, 1, 1, 0, false).unwrap();
    let names = env.term_names();
    assert_eq!(names.len(), 7);
    assert_eq!(names[6], task::TARGET_RATE);
    let nj = env.action_dim();
    let (mut q1, mut q2) = (vec![0.0; nj], vec![0.0; nj]);
    let a1: Vec<f32> = (0..nj)
        .map(|j| if j % 2 == 0 { 0.5 } else { -0.3 })
        .collect();
    let a2: Vec<f32> = (0..nj)
        .map(|j| if j % 3 == 0 { -0.7 } else { 0.2 })
        .collect();
    env.spec
        .joint_targets(&a1, env.spec.cfg.sim.lambda_joint, &mut q1);
    env.spec
        .joint_targets(&a2, env.spec.cfg.sim.lambda_joint, &mut q2);
    let step = |env: &mut warl_sim::VecEnv, a: &[f32]| env.step(a).unwrap().terms[6];
    let want1 = -0.05 * dt * task::target_rate(&q1, &q_def);
    let want2 = -0.05 * dt * task::target_rate(&q2, &q1);
    let (got1, got2) = (step(&mut env, &a1), step(&mut env, &a2));
    assert!(want1 < 0.0 && want2 < 0.0, "{want1} {want2}");
    assert!(
        (got1 - want1).abs() < 1e-6 * want1.abs().max(1.0),
        "{got1} vs {want1}"
    );
    assert!(
        (got2 - want2).abs() < 1e-6 * want2.abs().max(1.0),
        "{got2} vs {want2}"
    );
    // Holding the targets costs nothing.
    assert_eq!(step(&mut env, &a2), 0.0);
}

/// Each episode's report says how the joints moved: holding q_def changes no target and
/// barely moves a joint; alternating two targets costs their difference every step.
#[test]
fn episode_reports_measure_the_targets_change_and_the_joint_speed() {
    let mut c = EnvConfig::load("go2", "hurdle-jump").unwrap();
    c.task.episode_s = 0.2; // 10 policy steps
    c.task.reset_velocity_noise_m_s = 0.0;
    let mut env = warl_sim::VecEnv::new(c, 1, 1, 0, false).unwrap();
    let nj = env.action_dim();
    let run = |env: &mut warl_sim::VecEnv, a: &dyn Fn(usize) -> Vec<f32>| {
        for k in 0..20 {
            let out = env.step(&a(k)).unwrap();
            if let Some(r) = out.episodes.first() {
                return r.clone();
            }
        }
        panic!("no episode ended in 20 steps");
    };
    let held = run(&mut env, &|_| vec![0.0; nj]);
    assert_eq!(held.target_change_rad2, 0.0);
    assert!(held.peak_joint_speed_rad_s < 1.0, "{held:?}");
    let (a, b) = (vec![0.4; nj], vec![-0.4; nj]);
    let (mut qa, mut qb) = (vec![0.0; nj], vec![0.0; nj]);
    env.spec
        .joint_targets(&a, env.spec.cfg.sim.lambda_joint, &mut qa);
    env.spec
        .joint_targets(&b, env.spec.cfg.sim.lambda_joint, &mut qb);
    let moved = run(&mut env, &|k| {
        if k % 2 == 0 {
            a.clone()
        } else {
            b.clone()
        }
    });
    let q_def = &env.spec.cfg.robot.q_def;
    let want = task::target_rate(&qa, q_def) + 9.0 * task::target_rate(&qa, &qb);
    assert_eq!(moved.length, 10);
    assert!(
        (moved.target_change_rad2 - want).abs() < 1e-4 * want,
        "{moved:?} vs {want}"
    );
    assert!(
        moved.peak_joint_speed_rad_s > held.peak_joint_speed_rad_s + 1.0,
        "{moved:?}"
    );
}
