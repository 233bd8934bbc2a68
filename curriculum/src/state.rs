//! The Switching Curriculum (paper Algorithm 1, Sec. III-C) as a state machine driven by
//! episode outcomes ([`SwitchingCurriculum::record_episode`]) and iteration boundaries
//! ([`SwitchingCurriculum::end_iteration`]).
//!
//! Algorithm 1, read literally:
//!
//! ```text
//! alpha = 1
//! while alpha > epsilon:                                   (outer loop, line 2)
//!     Joint+Wrench: apply alpha * pi_w, update pi_j and pi_w, store successful sequences
//!         until zeta >= gamma and |delta_zeta| <= delta     (line 4)
//!     freeze pi_w; alpha <- sigma * alpha                   (line 11)
//!     Joint-only adaptation: apply sigma * W_saved(t), update pi_j
//!         until zeta >= gamma and |delta_zeta| <= delta     (line 13)
//! return pi_j
//! ```
//!
//! The end test `alpha > epsilon` is the outer while condition, so it is evaluated after
//! each adaptation phase, never between the decay and the adaptation: the adaptation at the
//! last alpha (0.8^21 = 0.0092 with the paper's values) is still run, and the curriculum is
//! [`Phase::Done`] once it converges. The test is `alpha > epsilon` to continue (Algorithm
//! 1), i.e. done when `alpha <= epsilon`; the text's "until alpha < epsilon" differs only at
//! exact equality. In `Done` the actors apply no wrench and training continues joint-only.
//!
//! A phase also ends when it has run `max_phase_iterations` iterations (a safety valve, not
//! in the paper); that is reported as [`SwitchReason::Cap`].

use serde::{Deserialize, Serialize};

use crate::config::{CurriculumConfig, Mode};
use crate::error::{CurriculumError, Result};
use crate::ramp::{ramp_floor, ramp_gate};
use crate::saved_wrench::{check_finite, BlendParams, SavedWrench, Wrench, WrenchBuffer};
use crate::snapshot::validate_snapshot;
pub use crate::snapshot::{CurriculumSnapshot, STATE_FORMAT};
use crate::zeta::ZetaTracker;

/// Phase of Algorithm 1: one definition for the curriculum, the wire and the metrics.
pub use warl_proto::Phase;

/// Why a phase ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SwitchReason {
    /// `zeta >= gamma` and `|delta_zeta| <= delta` (and `min_phase_episodes` reached).
    Converged,
    /// `phase_iterations` reached `max_phase_iterations`.
    Cap,
}

/// A phase switch, returned by [`SwitchingCurriculum::end_iteration`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Transition {
    /// Phase that ended.
    pub from: Phase,
    /// Phase that begins.
    pub to: Phase,
    /// Why it ended.
    pub reason: SwitchReason,
    /// alpha during the phase that ended.
    pub alpha_before: f64,
    /// alpha from now on.
    pub alpha_after: f64,
    /// Cycle (outer-loop pass) from now on.
    pub cycle: u64,
    /// Global iteration count at the switch (the iteration that ended the phase included).
    pub iteration: u64,
    /// Length of the phase that ended, in iterations.
    pub phase_iterations: u64,
    /// Episodes that ended in the phase that ended.
    pub episodes_in_phase: u64,
    /// zeta at the end of the phase (0 if no episode ended in it).
    pub zeta: f64,
    /// delta_zeta of the last iteration of the phase.
    pub delta_zeta: Option<f64>,
    /// Saved-wrench version that the next phase uses (replays, for an adaptation phase).
    pub saved_wrench_version: u64,
}

/// Result of recording one episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RecordOutcome {
    /// Counted towards zeta; no sequence stored.
    Counted,
    /// Counted, and its wrench sequence stored in the buffer.
    Stored,
    /// Counted, stored, and the buffer reached N^succ: `W_saved` now has this version.
    SavedWrenchUpdated {
        /// New saved-wrench version.
        version: u64,
    },
    /// Ignored: the episode belongs to an earlier phase
    /// ([`SwitchingCurriculum::record_episode_in_phase`]).
    Stale,
}

/// Numbers for a `CurriculumState` telemetry message.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CurriculumSummary {
    /// Ablation mode, kebab-case (`warl`, `no-switch`, `no-wrench-reward`, `baseline`).
    pub mode: &'static str,
    /// Phase, snake_case (`joint_wrench`, `adaptation`, `done`).
    pub phase: &'static str,
    /// Outer-loop pass of Algorithm 1 (0-based); alpha = sigma^cycle in Joint+Wrench.
    pub cycle: u64,
    /// Number of phase switches so far (tags episodes with their phase).
    pub phase_serial: u64,
    /// Curriculum coefficient alpha.
    pub alpha: f64,
    /// zeta; 0 while `episodes_in_phase` is 0.
    pub zeta: f64,
    /// delta_zeta of the last iteration; `None` when undefined.
    pub delta_zeta: Option<f64>,
    /// Iterations ended since the start.
    pub iteration: u64,
    /// Iterations ended in the current phase.
    pub phase_iterations: u64,
    /// Episodes ended in the current phase.
    pub episodes_in_phase: u64,
    /// Version of `W_saved` (0: nothing saved).
    pub saved_wrench_version: u64,
    /// Steps in `W_saved`.
    pub saved_wrench_len: u64,
    /// Successful sequences waiting in the buffer.
    pub buffer_len: u64,
    /// Whether the phase cap has ever ended a phase.
    pub cap_fired: bool,
    /// How many phases the cap ended.
    pub cap_fires: u64,
}

/// Algorithm 1 as a state machine, plus the saved-wrench buffer of Sec. III-D.
///
/// Serialisable as a whole (state, buffer and `W_saved`); deserialising validates.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(try_from = "CurriculumSnapshot")]
pub struct SwitchingCurriculum {
    s: CurriculumSnapshot,
}

impl Serialize for SwitchingCurriculum {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        self.s.serialize(serializer)
    }
}

impl TryFrom<CurriculumSnapshot> for SwitchingCurriculum {
    type Error = CurriculumError;
    fn try_from(s: CurriculumSnapshot) -> Result<Self> {
        validate_snapshot(&s)?;
        Ok(Self { s })
    }
}

impl SwitchingCurriculum {
    /// Algorithm 1 line 1: alpha = 1, Joint+Wrench phase (Baseline: alpha = 0, Done).
    pub fn new(config: CurriculumConfig) -> Result<Self> {
        config.validate()?;
        let baseline = config.mode == Mode::Baseline;
        Ok(Self {
            s: CurriculumSnapshot {
                format: STATE_FORMAT,
                phase: if baseline {
                    Phase::Done
                } else {
                    Phase::JointWrench
                },
                alpha: if baseline { 0.0 } else { 1.0 },
                config,
                decays: 0,
                cycle: 0,
                iteration: 0,
                phase_iterations: 0,
                phase_serial: 0,
                zeta_tracker: ZetaTracker::default(),
                delta_zeta: None,
                cap_fires: 0,
                last_transition: None,
                buffer: WrenchBuffer::new(),
                replay_scale: None,
                ramp_hold_left: 0,
                ramp_step_factor: 1,
                ramp_revert: None,
                ramp_factor_cap: None,
            },
        })
    }

    /// Records one finished episode of the current phase.
    ///
    /// `wrench` is the body-frame wrench sequence actually applied in the episode (indexed
    /// by policy step). It is stored only for successful episodes in the Joint+Wrench phase
    /// of a mode that replays it (Algorithm 1 line 9, "Store wrench sequences from
    /// successful episodes"; not in the adaptation phase, not in w/o Switch or Baseline).
    /// A wrench with a NaN or infinite value is an error and nothing is recorded.
    pub fn record_episode(
        &mut self,
        success: bool,
        wrench: Option<&[Wrench]>,
    ) -> Result<RecordOutcome> {
        if let Some(w) = wrench {
            check_finite(w)?;
        }
        let cfg = &self.s.config;
        self.s.zeta_tracker.record(success, cfg.zeta);
        let store = success && self.s.phase == Phase::JointWrench && cfg.mode.uses_adaptation();
        match (store, wrench) {
            (true, Some(w)) => {
                let params = BlendParams {
                    n_succ: cfg.n_succ,
                    eta: cfg.eta,
                    kappa: cfg.kappa,
                };
                Ok(match self.s.buffer.push(w, params)? {
                    Some(version) => RecordOutcome::SavedWrenchUpdated { version },
                    None => RecordOutcome::Stored,
                })
            }
            _ => Ok(RecordOutcome::Counted),
        }
    }

    /// Like [`Self::record_episode`], but ignores the episode ([`RecordOutcome::Stale`]) if
    /// `phase_serial` is not the current [`Self::phase_serial`]: an episode that ran (partly)
    /// under the previous phase's wrench should neither count towards the new phase's zeta
    /// nor be stored. Actors tag each episode with the serial at its reset.
    pub fn record_episode_in_phase(
        &mut self,
        phase_serial: u64,
        success: bool,
        wrench: Option<&[Wrench]>,
    ) -> Result<RecordOutcome> {
        if phase_serial != self.s.phase_serial {
            return Ok(RecordOutcome::Stale);
        }
        self.record_episode(success, wrench)
    }

    /// Ends one learning iteration: computes delta_zeta and applies the switch rule of
    /// Algorithm 1 (lines 4 and 13: a phase ends when `zeta >= gamma` and
    /// `|delta_zeta| <= delta`, here also requiring `min_phase_episodes` and, for a
    /// Joint+Wrench phase, `min_saved_updates`), or the cap.
    pub fn end_iteration(&mut self) -> Option<Transition> {
        let s = &mut self.s;
        s.iteration = s.iteration.saturating_add(1);
        s.phase_iterations = s.phase_iterations.saturating_add(1);
        let iteration_success = s.zeta_tracker.iteration_success_rate();
        s.delta_zeta = s
            .zeta_tracker
            .end_iteration(s.config.zeta, s.config.delta_zeta_unit);
        if s.phase == Phase::Done {
            return None;
        }
        let zeta = s.zeta_tracker.zeta(s.config.zeta);
        let saved_updates_in_phase = s.buffer.saved().version.saturating_sub(
            s.last_transition
                .as_ref()
                .map_or(0, |t| t.saved_wrench_version),
        );
        let saved_ready = s.phase != Phase::JointWrench
            || !s.config.mode.uses_adaptation()
            || saved_updates_in_phase >= s.config.min_saved_updates;
        let floor = ramp_floor(s);
        // A grown last step is done only once its gate has passed.
        let ramp_done = s.phase != Phase::Adaptation
            || (s.replay_scale.is_none_or(|k| k <= floor) && s.ramp_revert.is_none());
        let converged = match (zeta, s.delta_zeta) {
            (Some(z), Some(dz)) => {
                z >= s.config.gamma
                    && dz.abs() <= s.config.delta
                    && s.zeta_tracker.episodes() >= s.config.min_phase_episodes
                    && saved_ready
                    && ramp_done
            }
            _ => false,
        };
        if s.phase == Phase::Adaptation && !ramp_done {
            ramp_gate(s, iteration_success);
        }
        let capped = s
            .config
            .max_phase_iterations
            .is_some_and(|m| s.phase_iterations >= m);
        if converged {
            Some(self.switch(SwitchReason::Converged))
        } else if capped {
            Some(self.switch(SwitchReason::Cap))
        } else {
            None
        }
    }

    fn switch(&mut self, reason: SwitchReason) -> Transition {
        let s = &mut self.s;
        let from = s.phase;
        let alpha_before = s.alpha;
        let to = match from {
            // Line 11: freeze pi_w, alpha <- sigma alpha, then adaptation (Warl modes), or
            // straight to the next Joint+Wrench phase (w/o Switch) unless the outer while
            // condition alpha > epsilon fails.
            Phase::JointWrench => {
                s.decays = s.decays.saturating_add(1);
                s.alpha = s.config.sigma.powi(s.decays.min(i32::MAX as u32) as i32);
                if s.config.mode.uses_adaptation() {
                    Phase::Adaptation
                } else if s.alpha > s.config.epsilon {
                    s.cycle += 1;
                    Phase::JointWrench
                } else {
                    Phase::Done
                }
            }
            // End of the outer loop body: check alpha > epsilon (line 2).
            Phase::Adaptation => {
                if s.alpha > s.config.epsilon {
                    s.cycle += 1;
                    Phase::JointWrench
                } else {
                    Phase::Done
                }
            }
            Phase::Done => Phase::Done,
        };
        let t = Transition {
            from,
            to,
            reason,
            alpha_before,
            alpha_after: s.alpha,
            cycle: s.cycle,
            iteration: s.iteration,
            phase_iterations: s.phase_iterations,
            episodes_in_phase: s.zeta_tracker.episodes(),
            zeta: s.zeta_tracker.zeta(s.config.zeta).unwrap_or(0.0),
            delta_zeta: s.delta_zeta,
            saved_wrench_version: s.buffer.saved().version,
        };
        if reason == SwitchReason::Cap {
            s.cap_fires += 1;
            tracing::warn!(
                phase = from.as_str(),
                phase_iterations = s.phase_iterations,
                zeta = t.zeta,
                delta_zeta = ?t.delta_zeta,
                "curriculum phase hit max_phase_iterations without converging; switching anyway"
            );
        }
        tracing::info!(
            from = from.as_str(),
            to = to.as_str(),
            reason = ?reason,
            alpha = s.alpha,
            cycle = s.cycle,
            iteration = s.iteration,
            phase_iterations = s.phase_iterations,
            zeta = t.zeta,
            "curriculum phase switch"
        );
        if to == Phase::Adaptation && s.buffer.saved().is_empty() {
            tracing::warn!(
                "entering adaptation with an empty saved wrench: the replay applies zero wrench"
            );
        }
        s.phase = to;
        s.replay_scale =
            (to == Phase::Adaptation && s.config.replay_ramp_iterations > 0).then_some(1.0);
        s.ramp_hold_left = 0;
        s.ramp_step_factor = 1;
        s.ramp_revert = None;
        s.ramp_factor_cap = None;
        s.phase_iterations = 0;
        s.phase_serial += 1;
        s.zeta_tracker = ZetaTracker::default();
        s.delta_zeta = None;
        s.last_transition = Some(t.clone());
        t
    }

    /// Scale of the replayed W_saved now: sigma (Algorithm 1 line 16), or between 1 and
    /// sigma while an adaptation phase ramps down (`replay_ramp_iterations`; down to 0 in
    /// the last one with `final_replay_to_zero`).
    pub fn replay_scale(&self) -> f64 {
        self.s.replay_scale.unwrap_or(self.s.config.sigma)
    }

    /// Share b of the frozen pi_w's closed-loop wrench in the replay now
    /// (`replay_feedback`, not in the paper): `(k - k_min) / (1 - k_min)` for the ramp's scale
    /// k and floor k_min while an adaptation ramps, 0 otherwise (and always without
    /// `replay_feedback`).
    pub fn replay_feedback(&self) -> f64 {
        let s = &self.s;
        match (s.config.replay_feedback, s.phase, s.replay_scale) {
            (true, Phase::Adaptation, Some(k)) => {
                let floor = crate::ramp::ramp_floor(s);
                ((k - floor) / (1.0 - floor)).clamp(0.0, 1.0)
            }
            _ => 0.0,
        }
    }

    /// alpha the frozen pi_w was last trained at (the Joint+Wrench phase this adaptation
    /// follows), the units of W_saved: the scale of pi_w's part of the replay.
    pub fn feedback_alpha(&self) -> f64 {
        let s = &self.s;
        match &s.last_transition {
            Some(t) if s.phase == Phase::Adaptation && t.to == Phase::Adaptation => t.alpha_before,
            _ => s.alpha,
        }
    }

    /// Whether pi_w is trained now (Joint+Wrench only; frozen in adaptation, line 11).
    pub fn wrench_policy_trainable(&self) -> bool {
        self.s.phase == Phase::JointWrench
    }

    /// Telemetry numbers (see [`CurriculumSummary`]).
    pub fn summary(&self) -> CurriculumSummary {
        let s = &self.s;
        CurriculumSummary {
            mode: s.config.mode.as_str(),
            phase: s.phase.as_str(),
            cycle: s.cycle,
            phase_serial: s.phase_serial,
            alpha: s.alpha,
            zeta: self.zeta().unwrap_or(0.0),
            delta_zeta: s.delta_zeta,
            iteration: s.iteration,
            phase_iterations: s.phase_iterations,
            episodes_in_phase: s.zeta_tracker.episodes(),
            saved_wrench_version: s.buffer.saved().version,
            saved_wrench_len: s.buffer.saved().len() as u64,
            buffer_len: s.buffer.len() as u64,
            cap_fired: s.cap_fires > 0,
            cap_fires: s.cap_fires,
        }
    }

    /// Alias of [`Self::summary`].
    pub fn to_state_fields(&self) -> CurriculumSummary {
        self.summary()
    }

    /// The configuration.
    pub fn config(&self) -> &CurriculumConfig {
        &self.s.config
    }
    /// Ablation mode.
    pub fn mode(&self) -> Mode {
        self.s.config.mode
    }
    /// Current phase.
    pub fn phase(&self) -> Phase {
        self.s.phase
    }
    /// Curriculum coefficient alpha (= sigma^decays; 0 for Baseline).
    pub fn alpha(&self) -> f64 {
        self.s.alpha
    }
    /// Number of `alpha <- sigma alpha` steps so far.
    pub fn decays(&self) -> u32 {
        self.s.decays
    }
    /// Outer-loop pass of Algorithm 1 (0-based).
    pub fn cycle(&self) -> u64 {
        self.s.cycle
    }
    /// Iterations ended since the start.
    pub fn iteration(&self) -> u64 {
        self.s.iteration
    }
    /// Takes the learner's count of completed iterations as this curriculum's: the learner's
    /// numbering is the run's. They differ after a crash: a learner killed between
    /// checkpoints resumes a few iterations back (their updates were lost, and so are they in
    /// the current phase's count; zeta keeps their episodes), and a curriculum that was down
    /// missed some iterations' ends. Never below the phase count (a snapshot invariant).
    /// Returns the previous count when it changed.
    pub fn align_iteration(&mut self, learner_iterations: u64) -> Option<u64> {
        let s = &mut self.s;
        let before = s.iteration;
        if learner_iterations < before {
            s.phase_iterations = s
                .phase_iterations
                .saturating_sub(before - learner_iterations);
        }
        s.iteration = learner_iterations
            .max(s.phase_serial)
            .max(s.phase_iterations);
        (before != s.iteration).then_some(before)
    }
    /// Iterations ended in the current phase.
    pub fn phase_iterations(&self) -> u64 {
        self.s.phase_iterations
    }
    /// Number of phase switches so far.
    pub fn phase_serial(&self) -> u64 {
        self.s.phase_serial
    }
    /// Episodes ended in the current phase.
    pub fn episodes_in_phase(&self) -> u64 {
        self.s.zeta_tracker.episodes()
    }
    /// zeta now (includes episodes of the running iteration); `None` before the first
    /// episode of the phase.
    pub fn zeta(&self) -> Option<f64> {
        self.s.zeta_tracker.zeta(self.s.config.zeta)
    }
    /// delta_zeta of the last ended iteration; `None` when undefined.
    pub fn delta_zeta(&self) -> Option<f64> {
        self.s.delta_zeta
    }
    /// Whether the phase cap has ever ended a phase.
    pub fn cap_fired(&self) -> bool {
        self.s.cap_fires > 0
    }
    /// How many phases the cap ended.
    pub fn cap_fires(&self) -> u64 {
        self.s.cap_fires
    }
    /// The most recent phase switch.
    pub fn last_transition(&self) -> Option<&Transition> {
        self.s.last_transition.as_ref()
    }
    /// `W_saved`.
    pub fn saved_wrench(&self) -> &SavedWrench {
        self.s.buffer.saved()
    }
    /// `W_saved(t)`, zero beyond its length (not scaled: the actors apply
    /// `replay_scale() * W_saved(t)`, `warl_actor::wrench_source`).
    pub fn saved_wrench_at(&self, t: usize) -> Wrench {
        self.s.buffer.saved().at(t)
    }
    /// The buffer of successful sequences.
    pub fn buffer(&self) -> &WrenchBuffer {
        &self.s.buffer
    }
    /// The serialisable snapshot.
    pub fn snapshot(&self) -> &CurriculumSnapshot {
        &self.s
    }
}
