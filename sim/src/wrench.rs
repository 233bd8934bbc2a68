//! The wrench action (paper Sec. II-B eq. 3 and Sec. III-B eqs. 5-8).
//!
//! The policy's wrench is expressed in the torso frame (so "forward" means the robot's own
//! forward); it is rotated to the world by the torso orientation R before rapier applies it
//! at the torso's centre of mass for one policy step.

use rapier3d::math::{Rotation, Vector};

use crate::math::sigmoid;

/// Number of wrench-policy outputs: force 3, torque 3, scale 1 (eq. 5).
pub const WRENCH_ACTION_DIM: usize = 7;

/// A body-frame wrench (force N, torque N m).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Wrench {
    pub force: Vector,
    pub torque: Vector,
}

impl Wrench {
    pub const ZERO: Wrench = Wrench {
        force: Vector::ZERO,
        torque: Vector::ZERO,
    };
    pub fn to_array(self) -> [f32; 6] {
        [
            self.force.x,
            self.force.y,
            self.force.z,
            self.torque.x,
            self.torque.y,
            self.torque.z,
        ]
    }
    pub fn from_array(a: [f32; 6]) -> Self {
        Self {
            force: Vector::new(a[0], a[1], a[2]),
            torque: Vector::new(a[3], a[4], a[5]),
        }
    }
    pub fn scaled(self, s: f32) -> Self {
        Self {
            force: self.force * s,
            torque: self.torque * s,
        }
    }
    /// `a * self + b * other`.
    pub fn blend(self, a: f32, other: Wrench, b: f32) -> Self {
        Self {
            force: self.force * a + other.force * b,
            torque: self.torque * a + other.torque * b,
        }
    }
    /// The same wrench in the world frame, for a torso with orientation `r`.
    pub fn to_world(self, r: Rotation) -> Self {
        Self {
            force: r * self.force,
            torque: r * self.torque,
        }
    }
}

/// Eqs. (5)-(8): `a` = (a_force 3, a_torque 3, a_scale 1);
/// f = f_max clip(lambda_w a_f, -1, 1) sigmoid(a_s) alpha, likewise tau.
pub fn policy_wrench(
    a: &[f32],
    lambda_wrench: f32,
    f_max: f32,
    tau_max: f32,
    alpha: f32,
) -> Wrench {
    debug_assert_eq!(a.len(), WRENCH_ACTION_DIM);
    let lambda_scale = sigmoid(a[6]);
    let c = |x: f32| (lambda_wrench * x).clamp(-1.0, 1.0);
    let k = lambda_scale * alpha;
    Wrench {
        force: Vector::new(c(a[0]), c(a[1]), c(a[2])) * (f_max * k),
        torque: Vector::new(c(a[3]), c(a[4]), c(a[5])) * (tau_max * k),
    }
}

/// Eq. (3) of the exploration experiment: w = w_max clip(lambda_w a, -1, 1), no scale, no alpha.
pub fn exploration_wrench(a: &[f32; 6], lambda_wrench: f32, f_max: f32, tau_max: f32) -> Wrench {
    let c = |x: f32| (lambda_wrench * x).clamp(-1.0, 1.0);
    Wrench {
        force: Vector::new(c(a[0]), c(a[1]), c(a[2])) * f_max,
        torque: Vector::new(c(a[3]), c(a[4]), c(a[5])) * tau_max,
    }
}

/// Where the applied wrench comes from in the current curriculum phase (Algorithm 1).
#[derive(Debug, Clone, Default)]
pub enum WrenchSource {
    /// No wrench at all: the joint-only policy (baseline, evaluation, curriculum done).
    #[default]
    None,
    /// Joint+Wrench phase: alpha * pi_w(s), eqs. (5)-(8).
    Policy { alpha: f32 },
    /// Joint-only adaptation: scale * W_saved(t), indexed by policy step in the episode,
    /// zero beyond the sequence's end; with `feedback`, part of it is the frozen pi_w's.
    Replay {
        scale: f32,
        saved: std::sync::Arc<Vec<[f32; 6]>>,
        feedback: Option<ReplayFeedback>,
    },
}

/// Not in the paper (`replay_feedback` in the curriculum config): the share `b` of the
/// replayed wrench that comes from the frozen wrench policy, closed loop, instead of the
/// open-loop W_saved: `w = scale ((1 - b) W_saved(t) + b pi_w(s))`, with pi_w's wrench by
/// eqs. (5)-(8) at the `alpha` it was trained at (W_saved's units). Why: W_saved replayed
/// open loop carries the robot only while pi_j repeats the saved trajectory (GapLeap: goal
/// success 1.0 deterministic, 0.005 sampled); the closed-loop share corrects the deviations.
/// See docs/deviations.md, "Replay feedback".
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReplayFeedback {
    /// b in [0, 1].
    pub share: f32,
    /// alpha of eqs. (7)-(8) for pi_w's part.
    pub alpha: f32,
}
