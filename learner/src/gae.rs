//! Generalised Advantage Estimation over a time-major `[T, N]` buffer (index `t * N + n`),
//! in plain `Vec<f32>`: one backward sweep, no tensor ops per element.
//!
//! With `e_t = done_t OR timeout_t` (the episode ended at step t):
//!
//! ```text
//! r'_t    = r_t + gamma * V_boot_t      if timeout_t and not done_t   (rsl_rl's time-out bootstrap)
//! V_{T}   = last_values                 (value of the observation after the last step)
//! delta_t = r'_t + gamma * (1 - e_t) * V_{t+1} - V_t
//! A_t     = delta_t + gamma * lam * (1 - e_t) * A_{t+1}
//! R_t     = A_t + V_t                   (the value target)
//! ```
//!
//! A termination (`done`) means the true return after t is zero. A time-out is a truncation:
//! the episode could have gone on, so the value of its true final observation (`bootstrap_values`,
//! computed by the actor before the reset) is folded into the reward, and the chain of
//! advantages is still cut because `V_{t+1}` belongs to the next episode.

use crate::error::{check_len, LearnerError, Result};

/// Inputs to [`compute_gae`]; every per-step slice has `num_steps * num_envs` entries.
#[derive(Debug, Clone, Copy)]
pub struct GaeInputs<'a> {
    pub num_steps: usize,
    pub num_envs: usize,
    pub rewards: &'a [f32],
    /// V(s_t) from the behaviour critic.
    pub values: &'a [f32],
    /// Terminated at t (no bootstrap).
    pub dones: &'a [bool],
    /// Truncated by the time limit at t (bootstrap with `bootstrap_values`).
    pub timeouts: &'a [bool],
    /// V(final observation) for time-outs; ignored elsewhere.
    pub bootstrap_values: &'a [f32],
    /// V(s_T) per env, `[N]`.
    pub last_values: &'a [f32],
    pub gamma: f32,
    pub lam: f32,
}

/// GAE result, time-major like the inputs.
#[derive(Debug, Clone, PartialEq)]
pub struct GaeOutput {
    pub advantages: Vec<f32>,
    pub returns: Vec<f32>,
}

/// Compute advantages and returns; see the module docs for the equations.
pub fn compute_gae(inp: &GaeInputs<'_>) -> Result<GaeOutput> {
    let (t_len, n) = (inp.num_steps, inp.num_envs);
    if t_len == 0 || n == 0 {
        return Err(LearnerError::InvalidInput(format!(
            "GAE needs num_steps and num_envs > 0, got {t_len} x {n}"
        )));
    }
    let total = t_len * n;
    check_len("rewards", inp.rewards.len(), total)?;
    check_len("values", inp.values.len(), total)?;
    check_len("dones", inp.dones.len(), total)?;
    check_len("timeouts", inp.timeouts.len(), total)?;
    check_len("bootstrap_values", inp.bootstrap_values.len(), total)?;
    check_len("last_values", inp.last_values.len(), n)?;
    let (gamma, lam) = (inp.gamma, inp.lam);

    let mut advantages = vec![0.0f32; total];
    let mut returns = vec![0.0f32; total];
    for env in 0..n {
        let mut next_value = inp.last_values[env];
        let mut next_adv = 0.0f32;
        for t in (0..t_len).rev() {
            let i = t * n + env;
            let done = inp.dones[i];
            let timeout = inp.timeouts[i] && !done;
            let ended = done || timeout;
            let mut r = inp.rewards[i];
            if timeout {
                r += gamma * inp.bootstrap_values[i];
            }
            let not_end = if ended { 0.0 } else { 1.0 };
            let delta = r + gamma * not_end * next_value - inp.values[i];
            let adv = delta + gamma * lam * not_end * next_adv;
            advantages[i] = adv;
            returns[i] = adv + inp.values[i];
            next_value = inp.values[i];
            next_adv = adv;
        }
    }
    Ok(GaeOutput {
        advantages,
        returns,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// T = 3, N = 2. Env 0: step 1 terminates. Env 1: step 0 times out (bootstrap 10).
    #[test]
    fn hand_computed_three_steps() {
        let (g, l) = (0.9f32, 0.5f32);
        // time-major: [t0e0, t0e1, t1e0, t1e1, t2e0, t2e1]
        let rewards = [1.0, 1.0, 2.0, 0.0, 3.0, 1.0];
        let values = [0.5, 1.0, 1.0, 2.0, 2.0, 3.0];
        let dones = [false, false, true, false, false, false];
        let timeouts = [false, true, false, false, false, false];
        let boot = [0.0, 10.0, 0.0, 0.0, 0.0, 0.0];
        let last = [4.0, 5.0];
        let out = compute_gae(&GaeInputs {
            num_steps: 3,
            num_envs: 2,
            rewards: &rewards,
            values: &values,
            dones: &dones,
            timeouts: &timeouts,
            bootstrap_values: &boot,
            last_values: &last,
            gamma: g,
            lam: l,
        })
        .unwrap();
        // Env 0 by hand:
        // t2: delta = 3 + 0.9*4 - 2 = 4.6 ; A = 4.6
        // t1: done -> delta = 2 - 1 = 1 ; A = 1
        // t0: delta = 1 + 0.9*1 - 0.5 = 1.4 ; A = 1.4 + 0.45*1 = 1.85
        // Env 1:
        // t2: delta = 1 + 0.9*5 - 3 = 2.5 ; A = 2.5
        // t1: delta = 0 + 0.9*3 - 2 = 0.7 ; A = 0.7 + 0.45*2.5 = 1.825
        // t0: timeout -> r' = 1 + 0.9*10 = 10 ; delta = 10 - 1 = 9 ; A = 9
        let want_adv = [1.85, 9.0, 1.0, 1.825, 4.6, 2.5];
        for (i, (a, w)) in out.advantages.iter().zip(want_adv).enumerate() {
            assert!((a - w).abs() < 1e-5, "adv[{i}] = {a}, want {w}");
            assert!((out.returns[i] - (w + values[i])).abs() < 1e-5);
        }
    }

    #[test]
    fn wrong_lengths_are_errors() {
        let r = compute_gae(&GaeInputs {
            num_steps: 2,
            num_envs: 1,
            rewards: &[0.0],
            values: &[0.0, 0.0],
            dones: &[false, false],
            timeouts: &[false, false],
            bootstrap_values: &[0.0, 0.0],
            last_values: &[0.0],
            gamma: 0.99,
            lam: 0.95,
        });
        assert!(r.unwrap_err().to_string().contains("rewards"));
    }
}
