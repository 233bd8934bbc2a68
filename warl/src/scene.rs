//! `warl scene`: everything a second simulator needs to rebuild a task as warl runs it, read
//! with warl's own parsers (one definition of the terrain, the start and the success rule):
//! the robot (its MJCF text, joints, gains and limits), the physics and action parameters, the
//! task's rules, the terrain as boxes, and the settled start state in rapier. The MuJoCo
//! sim2sim runner (`scripts/sim2sim.sh`) reads it.

use anyhow::Result;
use clap::Args;
use warl_sim::task::{obs_dims, obs_layout, COMMAND_DIM};
use warl_sim::{Env, EnvConfig, EnvSpec, VecEnv};

/// `warl-scene-v1` JSON.
pub const FORMAT: &str = "warl-scene-v1";

#[derive(Args)]
pub struct SceneArgs {
    #[arg(long, default_value = "hurdle-jump")]
    pub task: String,
    #[arg(long, default_value = "go2")]
    pub robot: String,
    /// Also run the open-loop joint-target scripts ([`OPEN_LOOP`]) for 1 s in rapier from the
    /// settled start, and include each script's q_ref and base heights per policy step (the
    /// physics cross-check against MuJoCo).
    #[arg(long)]
    pub open_loop: bool,
    /// Run those scripts with rapier's terrain contact at this natural frequency (Hz; nominal
    /// 60), to see which contact stiffness matches MuJoCo's (results/sim2sim/README.md).
    #[arg(long, requires = "open_loop")]
    pub contact_frequency: Option<f32>,
    /// ... and this damping ratio (nominal 10).
    #[arg(long, requires = "open_loop")]
    pub contact_damping: Option<f32>,
}

/// One phase of an open-loop script: until this time (s), these offsets from q_def.
pub type ScriptPhase = (f32, [f32; 3]);

/// An open-loop script of the physics cross-check.
pub struct Script {
    pub name: &'static str,
    /// `(until_s, offsets from q_def of each leg's hip, thigh, calf)`; eq. (2) clips each
    /// target to the joint's range, as it does the policy's.
    pub phases: &'static [ScriptPhase],
    /// Whether MuJoCo must agree within the tolerance (`ok`); a script that is not asserted
    /// is measured and reported only.
    pub asserted: bool,
    /// Flip the offsets' sign every policy step (a period-2 dither, at the policy's Nyquist
    /// rate): the legs' response to the target alternation a chattering policy feeds them.
    pub alternate: bool,
}

/// The open-loop scripts: the settled stand, a crouch then a full extension (both held to
/// the tolerance in CI), and `stop_slam`, two full extensions with the calves' targets at their
/// upper stops and a deep crouch between, the saturated targets the learned jumps start with
/// (results/sim2sim/README.md: their first targets sit at the joints' range ends); measured
/// and reported only; and `dither`, the stand's targets flipped by a small offset every policy
/// step, the alternation both engines' policies settle into at the stand (results/sim2sim/
/// README.md, "The stance chatter"): how far each engine's joints follow it, measured only.
pub const OPEN_LOOP: [Script; 4] = [
    Script {
        name: "stand",
        phases: &[(1.0, [0.0, 0.0, 0.0])],
        asserted: true,
        alternate: false,
    },
    Script {
        name: "crouch_jump",
        phases: &[
            (0.3, [0.0, 0.5, -0.6]),
            (0.45, [0.0, -0.5, 0.7]),
            (1.0, [0.0, 0.0, 0.0]),
        ],
        asserted: true,
        alternate: false,
    },
    Script {
        name: "stop_slam",
        phases: &[
            (0.2, [0.0, -0.8, 1.0]),
            (0.4, [0.0, 0.5, -0.6]),
            (0.6, [0.0, -0.8, 1.0]),
            (1.0, [0.0, 0.0, 0.0]),
        ],
        asserted: false,
        alternate: false,
    },
    Script {
        name: "dither",
        phases: &[(1.0, [0.1, 0.15, 0.25])],
        asserted: false,
        alternate: true,
    },
];

/// Runs each [`OPEN_LOOP`] script for 1 s from the settled start (no start noise, no wrench).
fn open_loop(cfg: &EnvConfig) -> Result<Vec<serde_json::Value>> {
    let mut out = Vec::new();
    for Script {
        name,
        phases,
        asserted,
        alternate,
    } in OPEN_LOOP
    {
        let mut env = VecEnv::new(cfg.clone(), 1, 1, 0, false)?;
        let spec_dt = cfg.sim.policy_dt();
        let steps = (1.0 / spec_dt).round() as usize;
        let nj = env.num_joints();
        let r = &cfg.robot;
        let lam = cfg.sim.lambda_joint;
        let (mut q_refs, mut heights, mut qs, mut omegas) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for k in 0..steps {
            let t = k as f32 * spec_dt;
            let off = phases
                .iter()
                .find(|(until, _)| t < *until)
                .map_or([0.0; 3], |p| p.1);
            let sign = if alternate && k % 2 == 1 { -1.0 } else { 1.0 };
            let off = off.map(|o| sign * o);
            // Eq. (2) inverted: the action whose q_ref is q_def + offset (within its range).
            let a: Vec<f32> = (0..nj).map(|j| off[j % 3] / (r.q_range[j] * lam)).collect();
            let mut q_ref = vec![0.0f32; nj];
            env.spec.joint_targets(&a, lam, &mut q_ref);
            let rw = &env.envs()[0].rw;
            heights.push(rw.torso().translation().z);
            let w = rw.torso_angvel_body();
            omegas.push([w.x, w.y, w.z]);
            qs.push(env.envs()[0].joint_positions().to_vec());
            q_refs.push(q_ref);
            env.step(&a)?;
        }
        out.push(
            serde_json::json!({"name": name, "asserted": asserted, "q_ref": q_refs, "base_height": heights, "q": qs, "omega": omegas}),
        );
    }
    Ok(out)
}

pub fn scene_json(robot: &str, task: &str) -> Result<serde_json::Value> {
    let cfg = EnvConfig::load(robot, task)?;
    let mut quiet = cfg.clone();
    quiet.task.reset_velocity_noise_m_s = 0.0;
    let spec = EnvSpec::new(quiet)?;
    // The settled joint angles: a fresh env starts from the settled snapshot.
    let q = Env::new(&spec, 0, 0).joint_positions().to_vec();
    let r = &cfg.robot;
    let nj = r.joints.len();
    let (prop, priv_) = obs_dims(cfg.task.kind, nj);
    let boxes: Vec<serde_json::Value> = spec
        .terrain
        .boxes
        .iter()
        .map(|b| serde_json::json!({"min": b.min, "max": b.max}))
        .collect();
    let t = &cfg.task;
    let s = &cfg.sim;
    let layout: Vec<serde_json::Value> = obs_layout(t.kind, nj)
        .into_iter()
        .map(|(name, size)| serde_json::json!({"name": name, "size": size}))
        .collect();
    let rot = spec.start_rot;
    Ok(serde_json::json!({
        "format": FORMAT,
        "robot": {
            "name": r.name, "torso": r.torso, "joints": r.joints, "feet": r.feet,
            "q_def": r.q_def, "q_range": r.q_range, "q_lo": spec.q_lo, "q_hi": spec.q_hi,
            "z_star": r.z_star, "kp": r.kp, "kd": r.kd,
            "torque_limits": r.torque_limits, "velocity_limits": r.velocity_limits,
            "mjcf_text": r.mjcf_text,
            // Reflected rotor inertia per joint (kg m^2), replacing the MJCF's; null: the MJCF's.
            "armature": r.armature,
        },
        "sim": {
            "dt": s.dt, "decimation": s.decimation, "policy_dt": s.policy_dt(),
            "lambda_joint": s.lambda_joint, "settle_s": s.settle_s, "fall_depth": s.fall_depth,
            "terrain_friction": s.terrain_friction, "solver_iterations": s.solver_iterations,
        },
        "task": {
            "name": t.name,
            "kind": match t.kind {
                warl_sim::TaskKind::Goal => "goal",
                warl_sim::TaskKind::Backflip => "backflip",
                warl_sim::TaskKind::BarrelRoll => "barrel-roll",
            },
            "goal_distance": t.goal_distance, "stay_probability": t.stay_probability,
            "episode_s": t.episode_s, "episode_steps": spec.episode_steps,
            "success_position_m": t.success_position_m,
            "success_orientation_deg": t.success_orientation_deg,
            "success_rotation_deg": t.success_rotation_deg,
            "success_height_m": t.success_height_m,
            "reset_velocity_noise_m_s": t.reset_velocity_noise_m_s,
        },
        "terrain_boxes": boxes,
        "obs": {"layout": layout, "prop_dim": prop, "priv_dim": priv_, "command_dim": COMMAND_DIM},
        "start_rapier": {
            "base_pos": [spec.start_p.x, spec.start_p.y, spec.start_p.z],
            "base_quat_wxyz": [rot.w, rot.x, rot.y, rot.z],
            "q": q,
        },
    }))
}

pub fn run(a: SceneArgs) -> Result<()> {
    let mut v = scene_json(&a.robot, &a.task)?;
    if a.open_loop {
        let mut cfg = EnvConfig::load(&a.robot, &a.task)?;
        cfg.task.reset_velocity_noise_m_s = 0.0;
        let r = &mut cfg.sim.randomization;
        r.contact_frequency = a.contact_frequency.map(|f| [f, f]);
        r.contact_damping = a.contact_damping.map(|z| [z, z]);
        r.validate("--contact-frequency/--contact-damping")?;
        v["open_loop"] = serde_json::Value::Array(open_loop(&cfg)?);
    }
    println!("{}", serde_json::to_string(&v)?);
    Ok(())
}
