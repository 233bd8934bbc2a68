//! Rewards (Tables II and III), success criteria (Sec. IV-B) and observations (Sec. IV-C).
//!
//! Everything here is a pure function of a [`RobotState`], so the tests can check each term
//! against hand-computed values without a physics world.

use rapier3d::math::{Rotation, Vector};

use crate::config::{RewardConfig, TaskConfig, TaskKind};
use crate::math::{orientation_error, projected_gravity, psi};
use crate::terrain::Terrain;
use crate::wrench::Wrench;

/// 17 x 11 points on a 0.1 m grid around the base (legged_gym's layout): 187 heights.
pub const SCAN_X: usize = 17;
pub const SCAN_Y: usize = 11;
pub const SCAN_SPACING: f32 = 0.1;
pub const SCAN_POINTS: usize = SCAN_X * SCAN_Y;

/// Names of the reward terms, in the order [`reward_terms`] writes them, with [`TARGET_RATE`]
/// last for runs that weigh it (`rewards.target_rate`); [`GOAL_TERMS`] and
/// [`DYNAMIC_TERMS`] are the paper's, without it.
pub const GOAL_TERMS_WITH_RATE: [&str; 7] = [
    "target_position",
    "stand_pose",
    "stand_dof",
    "angular_velocity",
    "collision",
    "no_wrench",
    TARGET_RATE,
];
pub const DYNAMIC_TERMS_WITH_RATE: [&str; 8] = [
    "target_angle",
    "stand_height",
    "stand_dof",
    "angular_velocity",
    "no_tilt",
    "collision",
    "no_wrench",
    TARGET_RATE,
];
pub const GOAL_TERMS: &[&str] = GOAL_TERMS_WITH_RATE.split_at(6).0;
pub const DYNAMIC_TERMS: &[&str] = DYNAMIC_TERMS_WITH_RATE.split_at(7).0;

/// The regularisation term that is not in the paper ([`crate::RewardConfig::target_rate`]).
pub const TARGET_RATE: &str = "target_rate";

/// The reward terms of `kind`, with [`TARGET_RATE`] when `with_rate` (a non-zero weight).
pub fn term_names(kind: TaskKind, with_rate: bool) -> &'static [&'static str] {
    match (kind.is_dynamic(), with_rate) {
        (true, false) => DYNAMIC_TERMS,
        (true, true) => &DYNAMIC_TERMS_WITH_RATE,
        (false, false) => GOAL_TERMS,
        (false, true) => &GOAL_TERMS_WITH_RATE,
    }
}

/// The unweighted [`TARGET_RATE`] term: `|q_ref - q_ref_prev|^2` (rad^2).
pub fn target_rate(q_ref: &[f32], q_ref_prev: &[f32]) -> f32 {
    q_ref
        .iter()
        .zip(q_ref_prev)
        .map(|(a, b)| (a - b) * (a - b))
        .sum()
}

/// What rewards, success and observations are computed from, after a policy step.
#[derive(Debug, Clone)]
pub struct RobotState<'a> {
    /// Base position and orientation (world).
    pub p: Vector,
    pub rot: Rotation,
    /// Base linear and angular velocity in the body frame.
    pub v_body: Vector,
    pub w_body: Vector,
    pub q: &'a [f32],
    pub qd: &'a [f32],
    pub q_def: &'a [f32],
    /// Non-foot links touching the terrain.
    pub n_contact: u32,
    /// Body-frame wrench applied during the step (after alpha / sigma scaling).
    pub wrench: Wrench,
    /// Seconds since the episode started.
    pub t: f32,
}

/// The episode's target.
#[derive(Debug, Clone, Copy)]
pub struct Target {
    /// p* (goal tasks) or the start position (dynamic tasks).
    pub p: Vector,
    /// q*: upright at the start heading.
    pub rot: Rotation,
    /// Stay in place (10 % of episodes).
    pub stay: bool,
    /// Dynamic tasks: target rotation about the task axis (2 pi, or 0 when staying).
    pub angle: f32,
    /// z*: standing height above the terrain at the start.
    pub z_star: f32,
    /// What the robot is told to do, see [`COMMAND_DIM`].
    pub command: [f32; COMMAND_DIM],
}

/// Size of [`Target::command`]: the episode's command as a real robot is given it, neither
/// o_prop (it is not measured) nor o_priv (the operator knows it; the position error Δp is
/// what a real robot cannot know). Goal tasks: p* - p_start in the start heading frame, m
/// (0 when staying in place); dynamic tasks: [turns about the task axis (1, or 0 when
/// staying), 0, 0]. The teacher reads it off Δp; the student (`warl distill`) needs it
/// given, or the 10 % stay-in-place episodes look exactly like goal ones to it.
pub const COMMAND_DIM: usize = 3;

/// Dynamic-task axis in the body frame: Backflip rotates backwards about y (a positive
/// angle is nose-up), BarrelRoll about +x.
pub fn task_axis(kind: TaskKind) -> Vector {
    match kind {
        TaskKind::Backflip => Vector::new(0.0, -1.0, 0.0),
        TaskKind::BarrelRoll => Vector::X,
        TaskKind::Goal => Vector::ZERO,
    }
}

fn e_dof_norm(s: &RobotState) -> f32 {
    s.q.iter()
        .zip(s.q_def)
        .map(|(q, d)| (q - d) * (q - d))
        .sum::<f32>()
        .sqrt()
}

/// Weighted reward terms for one step; `theta` is the accumulated rotation about the task
/// axis (dynamic tasks), `w_cur` the curriculum weight of Table I.
#[allow(clippy::too_many_arguments)]
pub fn reward_terms(
    kind: TaskKind,
    s: &RobotState,
    target: &Target,
    theta: f32,
    w: &RewardConfig,
    w_cur: f32,
    wrench_penalty: bool,
    out: &mut [f32],
) {
    let theta_err = orientation_error(s.rot, target.rot).length();
    let wr = s.wrench;
    let no_wrench = if wrench_penalty {
        (wr.force.length_squared() + w.no_wrench_torque_weight * wr.torque.length_squared()) * w_cur
    } else {
        0.0
    };
    let collision = s.n_contact as f32 * w_cur;
    let pi = std::f32::consts::PI;
    match kind {
        TaskKind::Goal => {
            let g = &w.goal;
            let d = (s.p - target.p).length();
            out[0] = g.target_position * (psi(d, 0.5) - d * d / 25.0);
            out[1] = g.stand_pose * (theta_err / pi).powi(2) * psi(d, 0.1);
            out[2] = g.stand_dof * psi(e_dof_norm(s), 1.0) * psi(d, 0.1) * psi(theta_err, pi / 2.0);
            out[3] = g.angular_velocity * s.w_body.length_squared() * w_cur;
            out[4] = g.collision * collision;
            out[5] = g.no_wrench * no_wrench;
        }
        TaskKind::Backflip | TaskKind::BarrelRoll => {
            let g = &w.dynamic;
            let a = psi(target.angle - theta, pi / 8.0);
            let z = s.p.z - (target.p.z - target.z_star);
            let gv = projected_gravity(s.rot);
            let (w_sq, tilt) = if kind == TaskKind::Backflip {
                // omega_xz: angular velocity with its y component zeroed; no tilt |g_y|.
                (
                    s.w_body.x * s.w_body.x + s.w_body.z * s.w_body.z,
                    gv.y.abs(),
                )
            } else {
                (
                    s.w_body.y * s.w_body.y + s.w_body.z * s.w_body.z,
                    gv.x.abs(),
                )
            };
            out[0] = g.target_angle * a;
            out[1] = g.stand_height * a * psi(z - target.z_star, 0.1);
            out[2] = g.stand_dof * psi(e_dof_norm(s), 0.5) * a * psi(theta_err, pi / 8.0);
            out[3] = g.angular_velocity * w_sq * w_cur;
            out[4] = g.no_tilt * tilt;
            out[5] = g.collision * collision;
            out[6] = g.no_wrench * no_wrench;
        }
    }
}

/// Why an episode did not succeed: which of Sec. IV-B's criteria the state at the time-out
/// missed, or how the episode ended early. `warl eval` counts them per goal episode
/// (`goal_failure_reasons`), as `scripts/python/sim2sim.py` does in MuJoCo.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Failure {
    /// The base fell below the start height minus `sim.fall_depth`.
    Fell,
    /// The physics state went non-finite.
    NonFinite,
    /// Goal tasks: only the distance to p* was at or over `success_position_m`.
    Position,
    /// Goal tasks: only the attitude error was at or over `success_orientation_deg`.
    Orientation,
    PositionAndOrientation,
    /// Dynamic tasks: only the rotation about the task axis missed `success_rotation_deg`.
    Rotation,
    /// Dynamic tasks: only the stand height missed `success_height_m`.
    Height,
    RotationAndHeight,
}

impl Failure {
    /// Every reason a task of this kind can report, in order (the keys of the eval JSON).
    pub fn all(kind: TaskKind) -> &'static [Failure] {
        use Failure::*;
        match kind {
            TaskKind::Goal => &[
                Fell,
                NonFinite,
                Position,
                Orientation,
                PositionAndOrientation,
            ],
            _ => &[Fell, NonFinite, Rotation, Height, RotationAndHeight],
        }
    }

    /// The snake_case name the JSON reports use.
    pub fn name(self) -> &'static str {
        match self {
            Failure::Fell => "fell",
            Failure::NonFinite => "non_finite",
            Failure::Position => "position",
            Failure::Orientation => "orientation",
            Failure::PositionAndOrientation => "position_and_orientation",
            Failure::Rotation => "rotation",
            Failure::Height => "height",
            Failure::RotationAndHeight => "rotation_and_height",
        }
    }
}

/// The criteria of Sec. IV-B on the state at the end of an episode: None is a success.
pub fn failure(
    kind: TaskKind,
    task: &TaskConfig,
    s: &RobotState,
    target: &Target,
    theta: f32,
) -> Option<Failure> {
    use Failure::*;
    // Per kind: whether each of its two criteria missed, and the reasons that names.
    let (first, second, [only_first, only_second, both]) = match kind {
        TaskKind::Goal => {
            let d = (s.p - target.p).length();
            let e = orientation_error(s.rot, target.rot).length();
            (
                d >= task.success_position_m || !d.is_finite(),
                e >= task.success_orientation_deg.to_radians() || !e.is_finite(),
                [Position, Orientation, PositionAndOrientation],
            )
        }
        _ => {
            let z = s.p.z - (target.p.z - target.z_star);
            let a = (target.angle - theta).abs();
            let h = (z - target.z_star).abs();
            (
                a >= task.success_rotation_deg.to_radians() || !a.is_finite(),
                h >= task.success_height_m || !h.is_finite(),
                [Rotation, Height, RotationAndHeight],
            )
        }
    };
    match (first, second) {
        (false, false) => None,
        (true, false) => Some(only_first),
        (false, true) => Some(only_second),
        (true, true) => Some(both),
    }
}

/// Success at the end of an episode (Sec. IV-B): no [`failure`].
pub fn success(
    kind: TaskKind,
    task: &TaskConfig,
    s: &RobotState,
    target: &Target,
    theta: f32,
) -> bool {
    failure(kind, task, s, target, theta).is_none()
}

/// The attitude error at the end of a goal episode (rad, what `success_orientation_deg`
/// judges); None for dynamic tasks.
pub fn final_orientation_error(kind: TaskKind, s: &RobotState, target: &Target) -> Option<f32> {
    (kind == TaskKind::Goal).then(|| orientation_error(s.rot, target.rot).length())
}

/// The observation's segments in order, `(name, size)`: what [`observe`] writes, for anyone who
/// builds the vector outside warl (an exported policy's metadata). o_prop first, then o_priv.
pub fn obs_layout(kind: TaskKind, num_joints: usize) -> Vec<(&'static str, usize)> {
    let mut v = vec![
        ("base_angular_velocity_body", 3),
        ("projected_gravity", 3),
        ("joint_position_minus_q_def", num_joints),
        ("joint_velocity", num_joints),
        ("phase_variable", 1),
    ];
    if kind.is_dynamic() {
        v.extend([("rotation_to_go", 1), ("height_error", 1)]);
    } else {
        v.extend([
            ("goal_offset_body", 3),
            ("orientation_error", 3),
            ("height_scan", SCAN_POINTS),
        ]);
    }
    v.push((BASE_VELOCITY, 3));
    v
}

/// [`obs_layout`]'s name of the base linear velocity (o_priv's last segment; the student's
/// estimator target, `warl distill`).
pub const BASE_VELOCITY: &str = "base_linear_velocity_body";

/// Offset and size of segment `name` in [`obs_layout`], if the task's observation has it.
pub fn obs_segment(kind: TaskKind, num_joints: usize, name: &str) -> Option<(usize, usize)> {
    let mut at = 0;
    for (n, size) in obs_layout(kind, num_joints) {
        if n == name {
            return Some((at, size));
        }
        at += size;
    }
    None
}

/// Sizes of o_prop and o_priv (the sums of [`obs_layout`]'s two parts).
pub fn obs_dims(kind: TaskKind, num_joints: usize) -> (usize, usize) {
    let prop = 3 + 3 + 2 * num_joints + 1;
    let priv_ = if kind.is_dynamic() {
        1 + 1 + 3
    } else {
        3 + 3 + SCAN_POINTS + 3
    };
    (prop, priv_)
}

/// phi = t^3 / (1 + t^3) with t in seconds (a phase variable that rises over ~2 s).
pub fn phase_variable(t: f32) -> f32 {
    let t3 = t * t * t;
    t3 / (1.0 + t3)
}

/// Writes [o_prop, o_priv] (Sec. IV-C) into `out`.
pub fn observe(
    kind: TaskKind,
    s: &RobotState,
    target: &Target,
    theta: f32,
    terrain: &Terrain,
    out: &mut [f32],
) {
    let g = projected_gravity(s.rot);
    let mut i = 0;
    let mut put = |x: f32| {
        out[i] = x;
        i += 1;
    };
    for x in [s.w_body.x, s.w_body.y, s.w_body.z, g.x, g.y, g.z] {
        put(x);
    }
    for (q, d) in s.q.iter().zip(s.q_def) {
        put(q - d);
    }
    for qd in s.qd {
        put(*qd);
    }
    put(phase_variable(s.t));
    if kind.is_dynamic() {
        // theta observed as the rotation still to go, (theta* - theta): the policy must know
        // whether this episode flips or stays.
        put(target.angle - theta);
        put(s.p.z - (target.p.z - target.z_star) - target.z_star);
    } else {
        let dp = s.rot.inverse() * (target.p - s.p);
        let e = orientation_error(s.rot, target.rot);
        for x in [dp.x, dp.y, dp.z, e.x, e.y, e.z] {
            put(x);
        }
        let yaw = crate::math::yaw(s.rot);
        let (sy, cy) = yaw.sin_cos();
        for ix in 0..SCAN_X {
            let px = (ix as f32 - (SCAN_X / 2) as f32) * SCAN_SPACING;
            for iy in 0..SCAN_Y {
                let py = (iy as f32 - (SCAN_Y / 2) as f32) * SCAN_SPACING;
                let wx = s.p.x + cy * px - sy * py;
                let wy = s.p.y + sy * px + cy * py;
                put(terrain.height(wx, wy) - s.p.z);
            }
        }
    }
    let v = s.v_body;
    put(v.x);
    put(v.y);
    put(v.z);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn obs_layout_adds_up_to_obs_dims() {
        for kind in [TaskKind::Goal, TaskKind::Backflip, TaskKind::BarrelRoll] {
            let (prop, priv_) = obs_dims(kind, 12);
            let sizes: Vec<usize> = obs_layout(kind, 12).iter().map(|s| s.1).collect();
            assert_eq!(sizes.iter().sum::<usize>(), prop + priv_, "{kind:?}");
            assert_eq!(
                sizes[..5].iter().sum::<usize>(),
                prop,
                "{kind:?}: o_prop first"
            );
        }
    }
}
