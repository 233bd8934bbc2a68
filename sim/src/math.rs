//! Small rotation helpers over rapier's glam types (the project's one place for them).

use rapier3d::math::{Rotation, Vector};

/// Projected gravity: the unit gravity direction seen in the body frame (Table I's g).
pub fn projected_gravity(q: Rotation) -> Vector {
    q.inverse() * Vector::new(0.0, 0.0, -1.0)
}

/// Heading (yaw) of a body orientation: angle of the body x axis in the world xy plane.
pub fn yaw(q: Rotation) -> f32 {
    let x = q * Vector::X;
    x.y.atan2(x.x)
}

/// Orientation error in axis-angle form (Table I's theta): the body-frame rotation vector
/// that takes the current orientation `q` to the target `q_target`; its norm is the angle.
pub fn orientation_error(q: Rotation, q_target: Rotation) -> Vector {
    let mut e = q.inverse() * q_target;
    if e.w < 0.0 {
        e = -e; // shortest arc
    }
    e.to_scaled_axis()
}

/// Angle of the rotation `rel` about its own x axis, assuming `rel` is (nearly) a pure
/// x rotation, as for a revolute joint whose frame x axis is the hinge axis.
pub fn hinge_angle(rel: Rotation) -> f32 {
    2.0 * rel.x.atan2(rel.w)
}

/// Wraps an angle to (-pi, pi].
pub fn wrap_pi(a: f32) -> f32 {
    let two_pi = std::f32::consts::TAU;
    let mut a = a % two_pi;
    if a > std::f32::consts::PI {
        a -= two_pi;
    } else if a <= -std::f32::consts::PI {
        a += two_pi;
    }
    a
}

/// Gaussian shaping kernel psi(x, lambda) = exp(-x^2 / lambda^2) (Table I).
#[inline]
pub fn psi(x: f32, lambda: f32) -> f32 {
    (-(x * x) / (lambda * lambda)).exp()
}

#[inline]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}
