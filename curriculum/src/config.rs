//! Curriculum parameters (paper Sec. IV-D), the ablation [`Mode`] (Sec. V-B) and the
//! definition of the success rate zeta and its change delta_zeta ([`ZetaConfig`],
//! [`DeltaZetaUnit`]), which the paper leaves open.
//!
//! # zeta and delta_zeta
//!
//! Algorithm 1 ends a phase when `zeta >= gamma` and `|delta_zeta| <= delta`, with
//! `delta = 2e-6`. The paper does not define either quantity beyond "success rate" and "its
//! change". A per-iteration success rate cannot be meant: with 4096 robots, 48 policy steps
//! per iteration and 200-step episodes about 983 episodes end per iteration, so that rate
//! moves by ~0.015 from sampling noise alone and `|delta_zeta| <= 2e-6` would (almost)
//! never hold. This crate therefore defines:
//!
//! * **zeta** ([`ZetaConfig::PhaseMean`], default): the mean of the success indicator over
//!   all episodes that ended in the *current phase*; it restarts with the first episode of
//!   every phase (a phase switch changes the dynamics, so older episodes say nothing about
//!   the new one). Before the first episode of a phase zeta is undefined (reported as 0 in
//!   telemetry, with `episodes_in_phase = 0`) and no switch can happen.
//!   [`ZetaConfig::Ema`] replaces the mean by a per-episode exponential moving average
//!   `m <- beta m + (1 - beta) s`, bias-corrected (`zeta = m / (1 - beta^k)` after `k`
//!   episodes, as in Adam), also restarted at each phase switch.
//! * **delta_zeta**: the change of zeta over the last iteration, per episode of that
//!   iteration: `(zeta_after - zeta_before) / n_iter`, where `zeta_before` is zeta when the
//!   iteration began, `zeta_after` includes the `n_iter` episodes that ended during it
//!   ([`DeltaZetaUnit::PerEpisode`], default). [`DeltaZetaUnit::PerIteration`] drops the
//!   division (`zeta_after - zeta_before`). delta_zeta is undefined (no switch possible)
//!   for an iteration in which no episode ended and for the first iteration of a phase that
//!   has episodes (there is no `zeta_before`).
//!
//! Why per episode by default: only that reading makes the paper's numbers fit. A
//! Monte-Carlo check (983 episodes per iteration, success rising from 0.4 to 0.9 with a
//! time constant of 20 iterations, gamma 0.6, delta 2e-6; 20 seeds) gives phases of 59-67
//! iterations with the per-episode unit, i.e. ~42 phases x ~63 = ~2600 iterations for the whole
//! curriculum (paper: "about 2000"), but 340-640 iterations per phase with the
//! per-iteration unit (~20 000 iterations, beyond the paper's 5000-iteration runs). The
//! test `paper_scale_phase_length_matches_the_paper` repeats this check.
//!
//! ## Scaling delta with the batch
//!
//! For the phase mean after `k` episodes, one episode moves zeta by `(s - zeta) / k`. An
//! iteration with `E` episodes moves it by about `E (p - zeta) / k` (drift) plus sampling
//! noise of standard deviation `sqrt(p (1 - p) E) / k`. A threshold tuned for one `E`
//! therefore gives different phase lengths for another: with fewer robots (smaller `E`) a
//! larger delta is needed for comparable phase lengths in iterations. For the per-episode
//! unit the drift-limited phase length is `|p - zeta| / (delta E)` iterations, so delta must
//! scale as `1 / E`: [`delta_for_batch`] implements exactly that rule
//! (`delta_paper * E_paper / E`). For the per-iteration unit the drift term does not depend
//! on `E` and the noise term scales as `1 / sqrt(E)`, so the linear rule over-corrects
//! there; [`DeltaZetaUnit::scale_delta`] applies the matching rule per unit.

use serde::{Deserialize, Serialize};

use crate::error::{config_err, CurriculumError, Result};

/// Episodes that end per iteration in the paper's setup (Sec. IV-D): 4096 robots x 48
/// policy steps per iteration / 200 policy steps per 4 s episode at 50 Hz.
pub const PAPER_EPISODES_PER_ITERATION: f64 = 4096.0 * 48.0 / 200.0;

/// Training condition of the ablation study (paper Sec. V-B).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Mode {
    /// (1) WARL: Switching Curriculum with the wrench penalty (Algorithm 1 as written).
    #[default]
    Warl,
    /// (2) w/o Switch: "the adaptation phase is omitted". When a Joint+Wrench phase
    /// converges, alpha <- sigma alpha and a new Joint+Wrench phase begins; when alpha
    /// reaches epsilon the run continues joint-only ([`crate::Phase::Done`]). No wrench
    /// sequences are stored since nothing replays them.
    NoSwitch,
    /// (3) w/o Wrench Reward: the same state machine as [`Mode::Warl`]; the environment
    /// drops the wrench-amount penalty (see [`wrench_penalty_enabled`]).
    NoWrenchReward,
    /// (4) Baseline: PPO with joint actions only. alpha = 0 and the phase is
    /// [`crate::Phase::Done`] from the start; zeta is still tracked for telemetry.
    Baseline,
}

impl Mode {
    /// The kebab-case name used in config files and telemetry.
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Warl => "warl",
            Mode::NoSwitch => "no-switch",
            Mode::NoWrenchReward => "no-wrench-reward",
            Mode::Baseline => "baseline",
        }
    }

    /// Whether the wrench is part of the action space at all (false only for Baseline).
    pub fn uses_wrench(self) -> bool {
        !matches!(self, Mode::Baseline)
    }

    /// Whether the Joint-only adaptation phase of Algorithm 1 is run.
    pub fn uses_adaptation(self) -> bool {
        matches!(self, Mode::Warl | Mode::NoWrenchReward)
    }
}

/// Whether the environment adds the wrench-amount penalty to the reward. False for
/// w/o Wrench Reward (Sec. V-B (3)) and for Baseline (there is no wrench to penalise).
pub fn wrench_penalty_enabled(mode: Mode) -> bool {
    matches!(mode, Mode::Warl | Mode::NoSwitch)
}

/// How zeta (the success rate of Algorithm 1) is computed from episode outcomes. See the
/// module documentation for the exact definitions.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum ZetaConfig {
    /// Mean success over the episodes that ended in the current phase.
    #[default]
    PhaseMean,
    /// Bias-corrected per-episode EMA, restarted at each phase switch.
    Ema {
        /// Weight of the old value per episode, in (0, 1). The EMA spans roughly
        /// `1 / (1 - beta)` episodes.
        beta: f64,
    },
}

/// Unit of delta_zeta, i.e. of the threshold delta.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum DeltaZetaUnit {
    /// `zeta_after - zeta_before` over one iteration.
    PerIteration,
    /// `(zeta_after - zeta_before) / episodes_in_iteration` (default): the reading under
    /// which the paper's `delta = 2e-6` gives phases of ~60 iterations at its batch size.
    #[default]
    PerEpisode,
}

impl DeltaZetaUnit {
    /// Rescales a threshold tuned at `episodes_per_iter_paper` episodes per iteration to
    /// `episodes_per_iter`, for this unit: `1 / E` for [`DeltaZetaUnit::PerEpisode`]
    /// (exact for the drift-limited phase length), `1 / sqrt(E)` for
    /// [`DeltaZetaUnit::PerIteration`] (matches the sampling noise; the drift term does not
    /// depend on `E`). Approximations for planning, not guarantees.
    pub fn scale_delta(
        self,
        delta_paper: f64,
        episodes_per_iter_paper: f64,
        episodes_per_iter: f64,
    ) -> Result<f64> {
        let ratio = batch_ratio(delta_paper, episodes_per_iter_paper, episodes_per_iter)?;
        Ok(match self {
            DeltaZetaUnit::PerEpisode => delta_paper * ratio,
            DeltaZetaUnit::PerIteration => delta_paper * ratio.sqrt(),
        })
    }
}

/// The note's rule for comparable phase lengths with a different batch: delta grows in
/// proportion as fewer episodes end per iteration, `delta_paper * E_paper / E`. Pass
/// [`PAPER_EPISODES_PER_ITERATION`] (~983) as `episodes_per_iter_paper` for the paper's
/// `delta = 2e-6`. Exact for [`DeltaZetaUnit::PerEpisode`]; see
/// [`DeltaZetaUnit::scale_delta`] for the per-iteration unit.
pub fn delta_for_batch(
    delta_paper: f64,
    episodes_per_iter_paper: f64,
    episodes_per_iter: f64,
) -> Result<f64> {
    DeltaZetaUnit::PerEpisode.scale_delta(delta_paper, episodes_per_iter_paper, episodes_per_iter)
}

fn batch_ratio(delta_paper: f64, e_paper: f64, e: f64) -> Result<f64> {
    let positive = |name: &'static str, v: f64| {
        if v.is_finite() && v > 0.0 {
            Ok(())
        } else {
            Err(CurriculumError::InvalidArgument {
                name,
                reason: format!("must be finite and > 0, got {v}"),
            })
        }
    };
    if !(delta_paper.is_finite() && delta_paper >= 0.0) {
        return Err(CurriculumError::InvalidArgument {
            name: "delta_paper",
            reason: format!("must be finite and >= 0, got {delta_paper}"),
        });
    }
    positive("episodes_per_iter_paper", e_paper)?;
    positive("episodes_per_iter", e)?;
    Ok(e_paper / e)
}

/// Episodes that end per iteration for `num_robots` robots, `steps_per_iteration` policy
/// steps per iteration and episodes of `episode_steps` policy steps (all time-outs).
pub fn episodes_per_iteration(
    num_robots: u64,
    steps_per_iteration: u64,
    episode_steps: u64,
) -> f64 {
    if episode_steps == 0 {
        return 0.0;
    }
    num_robots as f64 * steps_per_iteration as f64 / episode_steps as f64
}

/// Parameters of the Switching Curriculum and of the saved wrench. Defaults are the
/// paper's (Sec. IV-D) plus this crate's safety valves.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CurriculumConfig {
    /// Ablation condition (Sec. V-B).
    pub mode: Mode,
    /// gamma: success rate a phase must reach before it may end (Algorithm 1, inner while
    /// conditions). In [0, 1].
    pub gamma: f64,
    /// delta: bound on |delta_zeta| for a phase to end (Algorithm 1, inner while
    /// conditions). Its unit is [`CurriculumConfig::delta_zeta_unit`]; see
    /// [`delta_for_batch`] for batches other than the paper's.
    pub delta: f64,
    /// sigma: decay of alpha per cycle (Algorithm 1, "alpha <- sigma alpha") and scale of
    /// the replayed saved wrench in the adaptation phase ("Step(q, sigma w_t)"). In (0, 1).
    pub sigma: f64,
    /// epsilon: the curriculum ends once alpha is no longer above it (Algorithm 1, outer
    /// while "alpha > epsilon"). In (0, 1).
    pub epsilon: f64,
    /// N^succ: successful sequences collected before each saved-wrench update (Sec. III-D).
    pub n_succ: usize,
    /// eta: weight of the previous saved wrench in the update (Eq. 12). In [0, 1].
    pub eta: f64,
    /// kappa: torque weight in the sequence norm (Eq. 10). >= 0.
    pub kappa: f64,
    /// Definition of zeta.
    pub zeta: ZetaConfig,
    /// Unit of delta_zeta and delta.
    pub delta_zeta_unit: DeltaZetaUnit,
    /// Safety valve, not in the paper: a phase that has run this many iterations ends even
    /// if it has not converged (logged with `tracing::warn!`, reported in the
    /// [`crate::Transition`] and the state). `None` disables it. >= 1.
    pub max_phase_iterations: Option<u64>,
    /// Not in the paper: a phase cannot converge before this many episodes ended in it
    /// (guards against `zeta >= gamma` from a handful of lucky episodes).
    pub min_phase_episodes: u64,
    /// Not in the paper: a Joint+Wrench phase (of a mode that replays W_saved) cannot
    /// converge before W_saved has been updated this many times in it. With 4096 robots
    /// (~983 episodes per iteration) the paper blends ~10 medians per iteration, so W_saved
    /// at any switch is made of the converged policy's wrenches; with 256 robots ~0.6 per
    /// iteration are, and a phase that converges within 40 iterations would hand the
    /// adaptation a W_saved mostly made of earlier, different policies. 20 updates replace
    /// 1 - eta^20 (88 % at eta 0.9) of what came before. 0 is the paper's rule.
    pub min_saved_updates: u64,
    /// Not in the paper: an adaptation phase starts replaying `1.0 * W_saved` instead of
    /// `sigma * W_saved` and lowers the scale by `(1 - sigma) / replay_ramp_iterations` at
    /// each iteration whose own success rate is >= gamma, down to sigma (to 0 in the last
    /// adaptation with `final_replay_to_zero`); the phase cannot converge before the scale
    /// is there. Why: the replay is brittle (a HurdleJump policy
    /// that succeeds with all of W_saved fails with 90 % of it), so the paper's step to
    /// sigma drops success to ~0 at the start of every adaptation, and at alpha ~0.04 the
    /// policy stopped trying to jump (the collision penalty wins) instead of recovering.
    /// 0 is the paper's rule (replay sigma * W_saved from the first step).
    pub replay_ramp_iterations: u64,
    /// Not in the paper: after each step of the replay ramp, the gate is not looked at for
    /// this many iterations. Why: an episode reports its outcome when it ends, so an
    /// iteration's success rate describes episodes that started under the scale of several
    /// iterations before. With no hold the HurdleJump ramp ran 4-6 steps past the scale
    /// where the policy failed (0.87 -> 0.84 with the cliff at 0.845) before success fell.
    /// Set it to at least the episode length in iterations (`max_episode_steps /
    /// steps_per_iteration`). 0: the gate is looked at every iteration.
    pub replay_ramp_hold_iterations: u64,
    /// Not in the paper: each step of the replay ramp whose gate passed doubles the next
    /// step, up to this many times the base step `(1 - sigma) / replay_ramp_iterations`; a
    /// gate that fails (success < gamma once the hold is over) resets it to the base step,
    /// and if the step it judged was a grown one, undoes that step and caps the factor for
    /// the rest of the phase at half of it (r4 at alpha 0.086: a 16 x step, 0.925 -> 0.845,
    /// dropped success from 0.8 to 0.3 and the phase sat at ~0.45 for 50 iterations).
    /// Why: with the hold, a fixed-step ramp makes every adaptation last at least
    /// `replay_ramp_iterations * (hold + 1)` iterations (240 at 40 and 5), and at HurdleJump's
    /// middle alphas success never dipped below gamma during the ramp (r4, alpha 0.64-0.33:
    /// every adaptation ended 3-6 iterations after the ramp reached sigma), so the ramp, not
    /// the policy, set the pace. Where the policy struggles the step stays at the base.
    /// 1: a fixed step. >= 1.
    pub replay_ramp_max_step_factor: u64,
    /// Not in the paper: the last adaptation phase (the one at alpha <= epsilon, after
    /// which the curriculum is done) ramps the replayed W_saved down to 0 instead of to
    /// sigma, with the same gate, hold and step growth, and cannot converge before the
    /// scale is 0. Why: Algorithm 1 returns pi_j after an adaptation that still replays
    /// sigma * W_saved, and the policy is then evaluated with no wrench at all; in r4 the
    /// joint policy at alpha 0.0115 succeeded in 0.75 of goal episodes with 0.8 W_saved,
    /// 0.37 with 0.5 and 0.01 with none (W_saved was still ~20 N of lift for 0.7 s, a
    /// vertical impulse of ~1 m/s on the 15 kg Go2). Needs `replay_ramp_iterations > 0`.
    /// false: the paper's rule.
    pub final_replay_to_zero: bool,
    /// Not in the paper: while an adaptation phase ramps, part of the replayed wrench is the
    /// frozen pi_w's closed-loop wrench, `w = k ((1 - b) W_saved(t) + b pi_w(s))`, with
    /// `b = (k - k_min) / (1 - k_min)` falling with the ramp's scale k from 1 (pi_w alone, the
    /// Joint+Wrench condition just converged) to 0 at the ramp's floor k_min (the paper's
    /// open-loop `sigma * W_saved` from there on). pi_w's part is taken at the alpha it was
    /// trained at, W_saved's units. Why: GapLeap's W_saved carried the robot over the gap
    /// only while pi_j repeated the saved trajectory exactly (deterministic 1.0, sampled
    /// 0.005; 0.115 at a twentieth of the training noise), so the ramp's first gate never
    /// opened and each adaptation ran into the cap; KLEIYN's HurdleJump the same. Needs
    /// `replay_ramp_iterations > 0`. false: the paper's replay.
    pub replay_feedback: bool,
}

impl Default for CurriculumConfig {
    fn default() -> Self {
        Self {
            mode: Mode::Warl,
            gamma: 0.6,
            delta: 2e-6,
            sigma: 0.8,
            epsilon: 0.01,
            n_succ: 100,
            eta: 0.9,
            kappa: 100.0,
            zeta: ZetaConfig::PhaseMean,
            delta_zeta_unit: DeltaZetaUnit::PerEpisode,
            max_phase_iterations: Some(400),
            min_phase_episodes: 200,
            min_saved_updates: 0,
            replay_ramp_iterations: 0,
            replay_ramp_hold_iterations: 0,
            replay_ramp_max_step_factor: 1,
            final_replay_to_zero: false,
            replay_feedback: false,
        }
    }
}

impl CurriculumConfig {
    /// Checks every field; the error names the first bad one.
    pub fn validate(&self) -> Result<()> {
        in_closed("gamma", self.gamma, 0.0, 1.0)?;
        if !(self.delta.is_finite() && self.delta >= 0.0) {
            return Err(config_err(
                "delta",
                format!("must be finite and >= 0, got {}", self.delta),
            ));
        }
        in_open("sigma", self.sigma, 0.0, 1.0)?;
        in_open("epsilon", self.epsilon, 0.0, 1.0)?;
        if self.n_succ < 1 {
            return Err(config_err("n_succ", "must be >= 1, got 0"));
        }
        in_closed("eta", self.eta, 0.0, 1.0)?;
        if !(self.kappa.is_finite() && self.kappa >= 0.0) {
            return Err(config_err(
                "kappa",
                format!("must be finite and >= 0, got {}", self.kappa),
            ));
        }
        if let ZetaConfig::Ema { beta } = self.zeta {
            in_open("zeta.beta", beta, 0.0, 1.0)?;
        }
        if self.replay_ramp_hold_iterations > 0 && self.replay_ramp_iterations == 0 {
            return Err(config_err(
                "replay_ramp_hold_iterations",
                format!(
                    "{} needs replay_ramp_iterations > 0 (there is no ramp to hold)",
                    self.replay_ramp_hold_iterations
                ),
            ));
        }
        if self.replay_ramp_max_step_factor == 0 {
            return Err(config_err(
                "replay_ramp_max_step_factor",
                "must be >= 1 (1: a fixed ramp step), got 0",
            ));
        }
        if self.replay_ramp_max_step_factor > 1 && self.replay_ramp_iterations == 0 {
            return Err(config_err(
                "replay_ramp_max_step_factor",
                format!(
                    "{} needs replay_ramp_iterations > 0 (there is no ramp to speed up)",
                    self.replay_ramp_max_step_factor
                ),
            ));
        }
        if self.final_replay_to_zero && self.replay_ramp_iterations == 0 {
            return Err(config_err(
                "final_replay_to_zero",
                "needs replay_ramp_iterations > 0 (the ramp is what lowers the scale to 0)",
            ));
        }
        if self.replay_feedback && self.replay_ramp_iterations == 0 {
            return Err(config_err(
                "replay_feedback",
                "needs replay_ramp_iterations > 0 (the ramp is what lowers pi_w's share to 0)",
            ));
        }
        if self.max_phase_iterations == Some(0) {
            return Err(config_err(
                "max_phase_iterations",
                "must be >= 1 or absent, got 0",
            ));
        }
        Ok(())
    }
}

fn in_closed(field: &'static str, v: f64, lo: f64, hi: f64) -> Result<()> {
    if v.is_finite() && (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err(config_err(
            field,
            format!("must be in [{lo}, {hi}], got {v}"),
        ))
    }
}

fn in_open(field: &'static str, v: f64, lo: f64, hi: f64) -> Result<()> {
    if v.is_finite() && v > lo && v < hi {
        Ok(())
    } else {
        Err(config_err(
            field,
            format!("must be in ({lo}, {hi}), got {v}"),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_papers_and_valid() {
        let c = CurriculumConfig::default();
        assert_eq!(
            (c.gamma, c.delta, c.sigma, c.epsilon),
            (0.6, 2e-6, 0.8, 0.01)
        );
        assert_eq!((c.n_succ, c.eta, c.kappa), (100, 0.9, 100.0));
        assert_eq!(
            (c.zeta, c.delta_zeta_unit),
            (ZetaConfig::PhaseMean, DeltaZetaUnit::PerEpisode)
        );
        assert_eq!((c.mode, c.max_phase_iterations), (Mode::Warl, Some(400)));
        c.validate().unwrap();
    }

    #[test]
    fn validate_names_the_field() {
        let cases: Vec<(&str, CurriculumConfig)> = vec![
            (
                "sigma",
                CurriculumConfig {
                    sigma: 1.0,
                    ..Default::default()
                },
            ),
            (
                "sigma",
                CurriculumConfig {
                    sigma: f64::NAN,
                    ..Default::default()
                },
            ),
            (
                "epsilon",
                CurriculumConfig {
                    epsilon: 0.0,
                    ..Default::default()
                },
            ),
            (
                "gamma",
                CurriculumConfig {
                    gamma: 1.5,
                    ..Default::default()
                },
            ),
            (
                "n_succ",
                CurriculumConfig {
                    n_succ: 0,
                    ..Default::default()
                },
            ),
            (
                "delta",
                CurriculumConfig {
                    delta: -1.0,
                    ..Default::default()
                },
            ),
            (
                "eta",
                CurriculumConfig {
                    eta: 2.0,
                    ..Default::default()
                },
            ),
            (
                "kappa",
                CurriculumConfig {
                    kappa: f64::INFINITY,
                    ..Default::default()
                },
            ),
            (
                "zeta.beta",
                CurriculumConfig {
                    zeta: ZetaConfig::Ema { beta: 1.0 },
                    ..Default::default()
                },
            ),
            (
                "max_phase_iterations",
                CurriculumConfig {
                    max_phase_iterations: Some(0),
                    ..Default::default()
                },
            ),
        ];
        for (field, cfg) in cases {
            match cfg.validate() {
                Err(CurriculumError::InvalidConfig { field: f, .. }) => assert_eq!(f, field),
                other => panic!("{field}: expected InvalidConfig, got {other:?}"),
            }
        }
    }

    #[test]
    fn serde_defaults_kebab_case_and_unknown_fields() {
        let c: CurriculumConfig = serde_json::from_str(
            r#"{"mode":"no-wrench-reward","sigma":0.5,"zeta":{"kind":"ema","beta":0.99}}"#,
        )
        .unwrap();
        assert_eq!(c.mode, Mode::NoWrenchReward);
        assert_eq!(c.sigma, 0.5);
        assert_eq!(c.gamma, 0.6);
        assert_eq!(c.zeta, ZetaConfig::Ema { beta: 0.99 });
        let c: CurriculumConfig =
            serde_json::from_str(r#"{"zeta":{"kind":"phase-mean"},"mode":"no-switch"}"#).unwrap();
        assert_eq!((c.zeta, c.mode), (ZetaConfig::PhaseMean, Mode::NoSwitch));
        assert!(serde_json::from_str::<CurriculumConfig>(r#"{"sigmaa":0.5}"#).is_err());
        assert!(serde_json::from_str::<CurriculumConfig>(r#"{"mode":"Warl"}"#).is_err());
        assert!(serde_json::from_str::<CurriculumConfig>(
            r#"{"zeta":{"kind":"ema","beta":0.9,"x":1}}"#
        )
        .is_err());
        for m in [
            Mode::Warl,
            Mode::NoSwitch,
            Mode::NoWrenchReward,
            Mode::Baseline,
        ] {
            assert_eq!(
                serde_json::to_string(&m).unwrap(),
                format!("\"{}\"", m.as_str())
            );
        }
    }

    #[test]
    fn penalty_per_mode() {
        assert!(wrench_penalty_enabled(Mode::Warl));
        assert!(wrench_penalty_enabled(Mode::NoSwitch));
        assert!(!wrench_penalty_enabled(Mode::NoWrenchReward));
        assert!(!wrench_penalty_enabled(Mode::Baseline));
    }

    #[test]
    fn delta_scaling() {
        let e_paper = PAPER_EPISODES_PER_ITERATION;
        assert!((e_paper - 983.04).abs() < 1e-9);
        let d = delta_for_batch(2e-6, e_paper, e_paper / 10.0).unwrap();
        assert!((d - 2e-5).abs() < 1e-15);
        let d = DeltaZetaUnit::PerIteration
            .scale_delta(2e-6, 400.0, 100.0)
            .unwrap();
        assert!((d - 4e-6).abs() < 1e-15);
        assert!(delta_for_batch(2e-6, e_paper, 0.0).is_err());
        assert!(delta_for_batch(f64::NAN, e_paper, 1.0).is_err());
        assert_eq!(episodes_per_iteration(4096, 48, 200), e_paper);
        assert_eq!(episodes_per_iteration(1, 1, 0), 0.0);
    }
}
