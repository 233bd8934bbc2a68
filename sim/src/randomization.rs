//! Domain randomisation: physics drawn anew for every episode, as legged_gym's `domain_rand`
//! does (friction, motor strength, pushes). Not in the paper, which names none: every field
//! is off by default, and a run or student records what it used. It is the usual tool against
//! a policy that depends on one simulator's contact (results/sim2sim/README.md).

// `!(x > 0.0)` is deliberate: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::SimError;

/// A closed interval `[lo, hi]` sampled uniformly (`lo == hi`: a fixed value).
pub type Interval = [f32; 2];

/// What is drawn per episode (`[randomization]` in a training config; `warl eval` flags).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Randomization {
    /// Friction coefficient of every collider in the robot's world, robot and terrain alike,
    /// so that a contact's coefficient is the drawn value under rapier's averaging rule.
    /// Nominal: the terrain's `terrain_friction` with the MJCF's foot friction (0.9 for Go2).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub friction: Option<Interval>,
    /// Factor on every joint's PD torque before its limits (legged_gym's motor strength).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub motor_strength: Option<Interval>,
    /// A push: every `interval_s` the whole robot gets a random horizontal velocity change.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub push: Option<Push>,
    /// Natural frequency (Hz) of rapier's soft contact with the terrain (its
    /// `static_contact_softness`; nominal 60 Hz). Lower is softer: the feet sink further and
    /// the contact gives way, as MuJoCo's default contacts (timeconst 0.02 s) do.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub contact_frequency: Option<Interval>,
    /// Damping ratio of that contact spring (nominal 10: heavily overdamped; MuJoCo's
    /// default `dampratio` is 1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub contact_damping: Option<Interval>,
}

/// legged_gym's `push_robots`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Push {
    pub interval_s: f32,
    /// Each horizontal component of the velocity change is uniform in +-this (m/s).
    pub max_velocity_m_s: f32,
}

/// One episode's draw.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodePhysics {
    /// `None`: the colliders keep their own coefficients.
    pub friction: Option<f32>,
    pub motor_strength: f32,
    /// `None`: rapier's nominal terrain contact (60 Hz, damping ratio 10) for that part.
    pub contact_frequency: Option<f32>,
    pub contact_damping: Option<f32>,
}

impl EpisodePhysics {
    pub const NOMINAL: Self = Self {
        friction: None,
        motor_strength: 1.0,
        contact_frequency: None,
        contact_damping: None,
    };
}

fn check(file: &str, field: &str, iv: &Interval, lo: f32, hi: f32) -> Result<(), SimError> {
    let ok = iv.iter().all(|v| v.is_finite() && (lo..=hi).contains(v)) && iv[0] <= iv[1];
    if ok {
        Ok(())
    } else {
        Err(SimError::Invalid {
            file: file.into(),
            field: field.into(),
            reason: format!("must be [lo, hi] with {lo} <= lo <= hi <= {hi}, got {iv:?}"),
        })
    }
}

impl Randomization {
    pub fn is_off(&self) -> bool {
        *self == Self::default()
    }

    /// `file` names where the table came from, for the error.
    pub fn validate(&self, file: &str) -> Result<(), SimError> {
        if let Some(f) = &self.friction {
            check(file, "randomization.friction", f, 0.0, 5.0)?;
        }
        if let Some(m) = &self.motor_strength {
            check(file, "randomization.motor_strength", m, 0.1, 2.0)?;
        }
        if let Some(f) = &self.contact_frequency {
            check(file, "randomization.contact_frequency", f, 1.0, 1000.0)?;
        }
        if let Some(z) = &self.contact_damping {
            check(file, "randomization.contact_damping", z, 0.05, 100.0)?;
        }
        if let Some(p) = &self.push {
            if !(p.interval_s > 0.0 && p.interval_s.is_finite()) {
                return Err(SimError::Invalid {
                    file: file.into(),
                    field: "randomization.push.interval_s".into(),
                    reason: format!("must be positive, got {}", p.interval_s),
                });
            }
            if !(p.max_velocity_m_s >= 0.0 && p.max_velocity_m_s <= 5.0) {
                return Err(SimError::Invalid {
                    file: file.into(),
                    field: "randomization.push.max_velocity_m_s".into(),
                    reason: format!("must be in [0, 5] m/s, got {}", p.max_velocity_m_s),
                });
            }
        }
        Ok(())
    }

    /// Draws one episode's physics. Draws nothing from `rng` for a field that is off, so a
    /// configuration without randomisation keeps its episodes' random streams (and the fields
    /// are drawn in declaration order, so a new field leaves the older ones' draws alone).
    pub fn sample(&self, rng: &mut impl Rng) -> EpisodePhysics {
        let mut draw = |iv: &Interval| {
            if iv[0] == iv[1] {
                iv[0]
            } else {
                rng.random_range(iv[0]..=iv[1])
            }
        };
        EpisodePhysics {
            friction: self.friction.as_ref().map(&mut draw),
            motor_strength: self.motor_strength.as_ref().map(&mut draw).unwrap_or(1.0),
            contact_frequency: self.contact_frequency.as_ref().map(&mut draw),
            contact_damping: self.contact_damping.as_ref().map(&mut draw),
        }
    }

    /// Policy steps between pushes (`None`: no pushes).
    pub fn push_every(&self, policy_dt: f32) -> Option<(u32, f32)> {
        self.push.filter(|p| p.max_velocity_m_s > 0.0).map(|p| {
            (
                ((p.interval_s / policy_dt).round() as u32).max(1),
                p.max_velocity_m_s,
            )
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn off_draws_nothing_and_is_nominal() {
        let mut a = ChaCha8Rng::seed_from_u64(7);
        let mut b = a.clone();
        assert_eq!(
            Randomization::default().sample(&mut a),
            EpisodePhysics::NOMINAL
        );
        assert_eq!(a.random::<u64>(), b.random::<u64>());
    }

    #[test]
    fn draws_stay_inside_their_intervals() {
        let r = Randomization {
            friction: Some([0.4, 1.2]),
            motor_strength: Some([0.9, 0.9]),
            push: None,
            contact_frequency: Some([10.0, 10.0]),
            contact_damping: None,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let fs: Vec<f32> = (0..500)
            .map(|_| r.sample(&mut rng).friction.unwrap())
            .collect();
        assert!(fs.iter().all(|f| (0.4..=1.2).contains(f)));
        // Spread over the interval, not one value.
        assert!(fs.iter().cloned().fold(f32::INFINITY, f32::min) < 0.5);
        assert!(fs.iter().cloned().fold(0.0, f32::max) > 1.1);
        let d = r.sample(&mut rng);
        assert_eq!(d.motor_strength, 0.9);
        assert_eq!((d.contact_frequency, d.contact_damping), (Some(10.0), None));
    }

    #[test]
    fn bad_tables_are_refused_by_field() {
        let parse = |s: &str| -> Result<Randomization, String> {
            let r: Randomization = toml::from_str(s).map_err(|e| e.to_string())?;
            r.validate("train").map_err(|e| e.to_string())?;
            Ok(r)
        };
        assert!(parse("friction = [0.5, 1.25]\nmotor_strength = [0.9, 1.1]").is_ok());
        let e = parse("friction = [1.2, 0.5]").unwrap_err();
        assert!(e.contains("randomization.friction"), "{e}");
        let e = parse("motor_strength = [0.0, 1.0]").unwrap_err();
        assert!(e.contains("randomization.motor_strength"), "{e}");
        let e = parse("push = { interval_s = 0.0, max_velocity_m_s = 0.5 }").unwrap_err();
        assert!(e.contains("push.interval_s"), "{e}");
        let e = parse("contact_frequency = [0.0, 60.0]").unwrap_err();
        assert!(e.contains("randomization.contact_frequency"), "{e}");
        let e = parse("contact_damping = [1.0, 500.0]").unwrap_err();
        assert!(e.contains("randomization.contact_damping"), "{e}");
        let e = parse("frictoin = [0.5, 1.0]").unwrap_err();
        assert!(e.contains("unknown field"), "{e}");
        assert_eq!(
            parse("push = { interval_s = 2.0, max_velocity_m_s = 0.5 }")
                .unwrap()
                .push_every(0.02),
            Some((100, 0.5))
        );
    }
}
