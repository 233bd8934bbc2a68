//! Dead reckoning for a goal-task student: where p* is now, from what the robot measures.
//!
//! The paper's student pi_s(a | o_prop) is told nothing of its position; warl's is told the
//! episode's command (the goal offset at the start, `warl_sim::task::COMMAND_DIM`). Without a
//! position signal a student cannot tell a jump that landed short from one that landed
//! long, and in MuJoCo the students' stance drifts off p* after a good landing
//! (results/sim2sim/README.md, "where the students land"). A real robot has odometry: its
//! state estimator's base velocity integrated with the IMU's attitude. With
//! `[distill] odometry = "measured"` the student's command slot holds instead, at every
//! step, the offset to p* that odometry gives, in the body frame: the o_priv entry Delta p
//! (task.rs `observe`) as the robot would estimate it. A deviation from the paper
//! (`odometry = "off"`, the default, is its rule).
//!
//! The integrator, per robot and policy step of `dt` s, from the newest observation:
//! roll phi and pitch theta from the projected gravity g = R^T (0, 0, -1)
//! (g = (sin theta, -sin phi cos theta, -cos phi cos theta) for R = Rz(psi) Ry(theta) Rx(phi)),
//! yaw psi integrated from the body rates (psi' = (sin phi w_y + cos phi w_z) / cos theta),
//! then p += dt (u_prev + u) / 2 with u = R v_body. Both by the trapezoid: a ballistic
//! flight's velocity falls 0.2 m/s per step, and the newest velocity alone would put a 0.5 s
//! jump 5 cm low; a yaw rate taken at the step's end alone turns a 2 m offset by a centimetre
//! a step while the body swings. Both start at 0 in the start's heading frame, the command's frame, so the offset is
//! R^T (command - p). `scripts/python/sim2sim.py` runs the same integrator.

use serde::{Deserialize, Serialize};

/// Where the student's position signal comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OdometrySource {
    /// None: the command stays the start's goal offset (the paper has no position at all).
    #[default]
    Off,
    /// The simulator's body-frame base velocity, as a state estimator would report it.
    Measured,
    /// As `Measured`, and the attitude error to q* (upright at the start heading) after the
    /// offset: o_priv's `orientation_error` as the same integrator estimates it (roll and
    /// pitch from the projected gravity, yaw integrated). Without it a student cannot see
    /// its heading, and one that turns on the spot (a stay episode, or after a landing) is
    /// never corrected (results/sim2sim/README.md, session 37).
    Pose,
}

impl OdometrySource {
    pub fn is_off(&self) -> bool {
        *self == Self::Off
    }

    /// Entries the command slot holds beyond the goal offset: 3 (the attitude error) for
    /// `Pose`, 0 otherwise.
    pub fn attitude_dim(&self) -> usize {
        if *self == Self::Pose {
            3
        } else {
            0
        }
    }
}

/// Entries of o_prop the integrator reads: body rates first, then projected gravity
/// (task.rs `observe`).
pub const OMEGA_AT: usize = 0;
pub const GRAVITY_AT: usize = 3;

/// Pitch beyond which the yaw rate is not integrated further (the ZYX angles' singularity).
const MIN_COS_PITCH: f32 = 0.1;

#[derive(Debug, Clone, Copy, Default)]
struct Track {
    yaw: f32,
    p: [f32; 3],
    /// The last step's velocity in the heading frame, R v_body, and yaw rate.
    u: [f32; 3],
    yaw_rate: f32,
    command: [f32; 3],
}

/// Odometry of `n` robots; see the module docs.
#[derive(Debug, Clone)]
pub struct Odometry {
    dt: f32,
    tracks: Vec<Track>,
}

impl Odometry {
    /// `n` robots stepped every `dt` seconds (the policy step, dt x decimation).
    pub fn new(n: usize, dt: f32) -> Self {
        Self {
            dt,
            tracks: vec![Track::default(); n],
        }
    }

    /// Robot `i` starts an episode with `command` (the start's goal offset, heading frame),
    /// from its first projected gravity and body-frame base velocity.
    pub fn reset(
        &mut self,
        i: usize,
        command: [f32; 3],
        omega: [f32; 3],
        g: [f32; 3],
        v_body: [f32; 3],
    ) {
        let (roll, pitch) = tilt(g);
        self.tracks[i] = Track {
            command,
            u: rotate(0.0, pitch, roll, v_body),
            yaw_rate: yaw_rate(roll, pitch, omega),
            ..Track::default()
        };
    }

    /// Robot `i` moved one step: its newest body rates, projected gravity and body-frame
    /// base velocity.
    pub fn update(&mut self, i: usize, omega: [f32; 3], g: [f32; 3], v_body: [f32; 3]) {
        let (roll, pitch) = tilt(g);
        let t = &mut self.tracks[i];
        let rate = yaw_rate(roll, pitch, omega);
        t.yaw += self.dt * 0.5 * (t.yaw_rate + rate);
        t.yaw_rate = rate;
        let u = rotate(t.yaw, pitch, roll, v_body);
        for ((p, prev), now) in t.p.iter_mut().zip(t.u).zip(u) {
            *p += self.dt * 0.5 * (prev + now);
        }
        t.u = u;
    }

    /// Robot `i`'s offset to p* in its body frame, R^T (command - p), given its newest
    /// projected gravity.
    pub fn offset(&self, i: usize, g: [f32; 3]) -> [f32; 3] {
        let (roll, pitch) = tilt(g);
        let t = &self.tracks[i];
        let d = [
            t.command[0] - t.p[0],
            t.command[1] - t.p[1],
            t.command[2] - t.p[2],
        ];
        rotate_inverse(t.yaw, pitch, roll, d)
    }

    /// Robot `i`'s attitude error to q* = upright at the start heading, the rotation vector
    /// of R^T with R = Rz(yaw) Ry(pitch) Rx(roll) (the shortest arc), as task.rs
    /// `orientation_error(rot, q*)` gives it in o_priv; from its newest projected gravity.
    pub fn attitude_error(&self, i: usize, g: [f32; 3]) -> [f32; 3] {
        let (roll, pitch) = tilt(g);
        rotation_vector_of_inverse(self.tracks[i].yaw, pitch, roll)
    }

    /// Robot `i`'s position estimate in the start's heading frame (m).
    pub fn position(&self, i: usize) -> [f32; 3] {
        self.tracks[i].p
    }

    /// One policy step of every robot from their raw observations (`stride` per robot,
    /// o_prop first, the body-frame base velocity at `v_at`): a robot that `restart`s begins
    /// anew with its row of `commands` (`n x 3`), the others integrate; returns each robot's
    /// offset, then with `attitude` its attitude error (`n x 3` or `n x 6`), what the
    /// student's command slot holds.
    pub fn step_rows(
        &mut self,
        obs: &[f32],
        stride: usize,
        v_at: usize,
        commands: &[f32],
        attitude: bool,
        restart: impl Fn(usize) -> bool,
    ) -> Vec<f32> {
        let n = self.tracks.len();
        debug_assert!(obs.len() == n * stride && commands.len() == n * 3);
        let mut out = Vec::with_capacity(n * if attitude { 6 } else { 3 });
        for i in 0..n {
            let row = &obs[i * stride..(i + 1) * stride];
            let three = |at: usize| [row[at], row[at + 1], row[at + 2]];
            let g = three(GRAVITY_AT);
            if restart(i) {
                let c = &commands[i * 3..i * 3 + 3];
                self.reset(i, [c[0], c[1], c[2]], three(OMEGA_AT), g, three(v_at));
            } else {
                self.update(i, three(OMEGA_AT), g, three(v_at));
            }
            out.extend_from_slice(&self.offset(i, g));
            if attitude {
                out.extend_from_slice(&self.attitude_error(i, g));
            }
        }
        out
    }
}

/// psi' of ZYX angles from the body rates (not integrated further past |pitch| ~84 deg).
fn yaw_rate(roll: f32, pitch: f32, omega: [f32; 3]) -> f32 {
    let (sr, cr) = roll.sin_cos();
    (sr * omega[1] + cr * omega[2]) / pitch.cos().max(MIN_COS_PITCH)
}

/// Roll and pitch from the projected gravity (normalised first: a measured g is not unit).
fn tilt(g: [f32; 3]) -> (f32, f32) {
    let n = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt().max(1e-6);
    let pitch = (g[0] / n).clamp(-1.0, 1.0).asin();
    let roll = (-g[1]).atan2(-g[2]);
    (roll, pitch)
}

/// Rz(yaw) Ry(pitch) Rx(roll) v.
fn rotate(yaw: f32, pitch: f32, roll: f32, v: [f32; 3]) -> [f32; 3] {
    let (sr, cr) = roll.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    let (sy, cy) = yaw.sin_cos();
    // Rx
    let a = [v[0], cr * v[1] - sr * v[2], sr * v[1] + cr * v[2]];
    // Ry
    let b = [cp * a[0] + sp * a[2], a[1], -sp * a[0] + cp * a[2]];
    // Rz
    [cy * b[0] - sy * b[1], sy * b[0] + cy * b[1], b[2]]
}

/// (Rz(yaw) Ry(pitch) Rx(roll))^T v.
fn rotate_inverse(yaw: f32, pitch: f32, roll: f32, v: [f32; 3]) -> [f32; 3] {
    let (sr, cr) = roll.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    let (sy, cy) = yaw.sin_cos();
    let a = [cy * v[0] + sy * v[1], -sy * v[0] + cy * v[1], v[2]];
    let b = [cp * a[0] - sp * a[2], a[1], sp * a[0] + cp * a[2]];
    [b[0], cr * b[1] + sr * b[2], -sr * b[1] + cr * b[2]]
}

/// The rotation vector (axis times angle, the shortest arc) of (Rz(yaw) Ry(pitch) Rx(roll))^T.
fn rotation_vector_of_inverse(yaw: f32, pitch: f32, roll: f32) -> [f32; 3] {
    let (sr, cr) = (0.5 * roll).sin_cos();
    let (sp, cp) = (0.5 * pitch).sin_cos();
    let (sy, cy) = (0.5 * yaw).sin_cos();
    // q = qz qy qx, then its conjugate.
    let mut w = cy * cp * cr + sy * sp * sr;
    let mut v = [
        -(cy * cp * sr - sy * sp * cr),
        -(cy * sp * cr + sy * cp * sr),
        -(sy * cp * cr - cy * sp * sr),
    ];
    if w < 0.0 {
        w = -w;
        v = [-v[0], -v[1], -v[2]];
    }
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    if n < 1e-12 {
        return [0.0; 3];
    }
    let k = 2.0 * n.atan2(w) / n;
    [v[0] * k, v[1] * k, v[2] * k]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: [f32; 3], b: [f32; 3], tol: f32) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tol)
    }

    /// The projected gravity of Rz(yaw) Ry(pitch) Rx(roll): R^T (0, 0, -1).
    fn gravity(yaw: f32, pitch: f32, roll: f32) -> [f32; 3] {
        rotate_inverse(yaw, pitch, roll, [0.0, 0.0, -1.0])
    }

    #[test]
    fn tilt_inverts_the_projected_gravity_and_rotations_invert() {
        for &(y, p, r) in &[
            (0.3f32, 0.4f32, -0.7f32),
            (-2.0, -1.2, 2.5),
            (1.0, 0.0, 0.0),
        ] {
            let (roll, pitch) = tilt(gravity(y, p, r));
            assert!((roll - r).abs() < 1e-5 && (pitch - p).abs() < 1e-5);
            let v = [0.3, -1.1, 2.0];
            assert!(close(rotate_inverse(y, p, r, rotate(y, p, r, v)), v, 1e-5));
        }
        // Yaw alone turns x towards y.
        let v = rotate(std::f32::consts::FRAC_PI_2, 0.0, 0.0, [1.0, 0.0, 0.0]);
        assert!(close(v, [0.0, 1.0, 0.0], 1e-6), "{v:?}");
    }

    /// Rodrigues: v rotated by the rotation vector r.
    fn rodrigues(r: [f32; 3], v: [f32; 3]) -> [f32; 3] {
        let a = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
        if a < 1e-12 {
            return v;
        }
        let k = [r[0] / a, r[1] / a, r[2] / a];
        let kv = [
            k[1] * v[2] - k[2] * v[1],
            k[2] * v[0] - k[0] * v[2],
            k[0] * v[1] - k[1] * v[0],
        ];
        let kd = k[0] * v[0] + k[1] * v[1] + k[2] * v[2];
        let (s, c) = a.sin_cos();
        [0, 1, 2].map(|j| v[j] * c + kv[j] * s + k[j] * kd * (1.0 - c))
    }

    #[test]
    fn the_attitude_error_is_the_inverse_rotation_as_a_vector() {
        // A turn alone: the error turns back.
        let o = {
            let mut o = Odometry::new(1, 0.02);
            let level = gravity(0.0, 0.0, 0.0);
            o.reset(0, [0.0; 3], [0.0, 0.0, 1.0], level, [0.0; 3]);
            o.update(0, [0.0, 0.0, 1.0], level, [0.0; 3]);
            o
        };
        let e = o.attitude_error(0, gravity(0.0, 0.0, 0.0));
        assert!(close(e, [0.0, 0.0, -0.02], 1e-6), "{e:?}");
        // Any attitude: the vector rotates like R^T, and is the shortest arc.
        for &(y, p, r) in &[
            (0.3f32, 0.4f32, -0.7f32),
            (-2.0, -1.2, 2.5),
            (3.1, 0.2, 0.1),
        ] {
            let e = rotation_vector_of_inverse(y, p, r);
            let angle = (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt();
            assert!(angle <= std::f32::consts::PI + 1e-5, "{e:?}");
            for v in [[1.0, 0.0, 0.0], [0.2, -0.5, 0.9]] {
                let want = rotate_inverse(y, p, r, v);
                assert!(close(rodrigues(e, v), want, 1e-5), "{y} {p} {r}: {e:?}");
            }
        }
    }

    #[test]
    fn a_straight_walk_and_a_quarter_circle_end_where_they_should() {
        let dt = 0.02;
        let mut o = Odometry::new(2, dt);
        let level = gravity(0.0, 0.0, 0.0);
        let w = std::f32::consts::FRAC_PI_2;
        o.reset(0, [2.0, 0.0, 0.0], [0.0; 3], level, [1.0, 0.0, 0.0]);
        o.reset(1, [0.0, 0.0, 0.0], [0.0, 0.0, w], level, [1.0, 0.0, 0.0]);
        assert!(close(o.offset(0, level), [2.0, 0.0, 0.0], 1e-6));
        // Robot 0: 1 m/s ahead for 1 s, level: 1 m to go.
        // Robot 1: 1 m/s ahead while turning left at pi/2 rad/s for 1 s: a quarter circle of
        // radius 2/pi, ending at (2/pi, 2/pi) facing +y.
        for _ in 0..50 {
            o.update(0, [0.0; 3], level, [1.0, 0.0, 0.0]);
            o.update(1, [0.0, 0.0, w], level, [1.0, 0.0, 0.0]);
        }
        assert!(close(o.offset(0, level), [1.0, 0.0, 0.0], 1e-4));
        let r = 2.0 / std::f32::consts::PI;
        let p = o.position(1);
        assert!(close(p, [r, r, 0.0], 0.02), "{p:?}");
        // Facing +y at (r, r), the start (command 0) lies at (-r, -r) in the world: r behind
        // the robot and r to its left.
        let off = o.offset(1, level);
        assert!(close(off, [-r, r, 0.0], 0.03), "{off:?}");
    }

    #[test]
    fn a_ballistic_flight_lands_where_it_took_off() {
        // Up at 2.5 m/s, falling at g, for about 2 v / g s: the trapezoid is exact under
        // constant acceleration (the newest velocity alone would end 5 cm low).
        let (dt, g0, v0) = (0.02f32, 9.81f32, 2.5f32);
        let level = gravity(0.0, 0.0, 0.0);
        let mut o = Odometry::new(1, dt);
        o.reset(0, [0.0; 3], [0.0; 3], level, [0.0, 0.0, v0]);
        let steps = (2.0 * v0 / g0 / dt).round() as usize;
        let mut peak = 0.0f32;
        for k in 1..=steps {
            o.update(0, [0.0; 3], level, [0.0, 0.0, v0 - g0 * dt * k as f32]);
            peak = peak.max(o.position(0)[2]);
        }
        let (t, z) = (dt * steps as f32, o.position(0)[2]);
        let exact = v0 * t - 0.5 * g0 * t * t;
        assert!(
            (z - exact).abs() < 1e-4,
            "at {t} s: {z} m, exactly {exact} m"
        );
        assert!((peak - v0 * v0 / (2.0 * g0)).abs() < 0.01, "peak {peak} m");
    }

    #[test]
    fn a_pitched_body_velocity_is_turned_into_the_heading_frame() {
        let mut o = Odometry::new(1, 0.1);
        // Nose up 90 deg less a little: body x points (almost) up.
        let pitch = -1.4f32;
        let g = gravity(0.0, pitch, 0.0);
        o.reset(0, [0.0; 3], [0.0; 3], g, [1.0, 0.0, 0.0]);
        o.update(0, [0.0; 3], g, [1.0, 0.0, 0.0]);
        let p = o.position(0);
        assert!(
            close(p, [0.1 * pitch.cos(), 0.0, -0.1 * pitch.sin()], 1e-6),
            "{p:?}"
        );
        // step_rows: a restart takes the command, the others integrate.
        let mut o = Odometry::new(2, 0.5);
        let stride = 9;
        let mut obs = vec![0.0f32; 2 * stride];
        for r in 0..2 {
            obs[r * stride + GRAVITY_AT + 2] = -1.0;
            obs[r * stride + 6] = 2.0; // v_x at v_at = 6
        }
        let cmd = [1.0, 0.0, 0.0, 3.0, 0.0, 0.0];
        let off = o.step_rows(&obs, stride, 6, &cmd, false, |_| true);
        assert_eq!(off, cmd.to_vec());
        let off = o.step_rows(&obs, stride, 6, &[9.0; 6], false, |i| i == 1);
        assert!(
            close([off[0], off[1], off[2]], [0.0, 0.0, 0.0], 1e-6),
            "{off:?}"
        );
        assert_eq!(&off[3..], &[9.0; 3]);
    }
}
