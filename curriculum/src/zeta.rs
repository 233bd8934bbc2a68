//! zeta (success rate of the current phase) and delta_zeta (its change over an iteration),
//! as defined in [`crate::config`]'s module documentation.

use serde::{Deserialize, Serialize};

use crate::config::{DeltaZetaUnit, ZetaConfig};
use crate::error::{state_err, Result};

/// Running statistics of the current phase; restarted at every phase switch.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ZetaTracker {
    /// Episodes that ended in the current phase.
    pub(crate) episodes: u64,
    /// Successful episodes among them.
    pub(crate) successes: u64,
    /// EMA numerator `m` (only for [`ZetaConfig::Ema`]).
    pub(crate) ema_m: f64,
    /// EMA bias-correction weight `1 - beta^k` (only for [`ZetaConfig::Ema`]).
    pub(crate) ema_w: f64,
    /// Episodes that ended in the current iteration.
    pub(crate) iter_episodes: u64,
    /// Successful episodes among them (absent in files written before it existed).
    #[serde(default)]
    pub(crate) iter_successes: u64,
    /// zeta when the current iteration began (`None`: no episode in the phase yet).
    pub(crate) zeta_at_iter_start: Option<f64>,
}

impl ZetaTracker {
    /// Counts one finished episode.
    pub(crate) fn record(&mut self, success: bool, cfg: ZetaConfig) {
        self.episodes = self.episodes.saturating_add(1);
        self.iter_episodes = self.iter_episodes.saturating_add(1);
        let s = if success { 1.0 } else { 0.0 };
        if success {
            self.successes = self.successes.saturating_add(1);
            self.iter_successes = self.iter_successes.saturating_add(1);
        }
        if let ZetaConfig::Ema { beta } = cfg {
            self.ema_m = beta * self.ema_m + (1.0 - beta) * s;
            self.ema_w = beta * self.ema_w + (1.0 - beta);
        }
    }

    /// zeta now; `None` before the first episode of the phase.
    pub(crate) fn zeta(&self, cfg: ZetaConfig) -> Option<f64> {
        if self.episodes == 0 {
            return None;
        }
        match cfg {
            ZetaConfig::PhaseMean => Some(self.successes as f64 / self.episodes as f64),
            // At most 1: rounding (or a loaded ema_m a hair above a tiny ema_w, which the
            // state check allows) must not give a success rate above 1.
            ZetaConfig::Ema { .. } if self.ema_w > 0.0 => Some((self.ema_m / self.ema_w).min(1.0)),
            ZetaConfig::Ema { .. } => None,
        }
    }

    /// Closes the iteration and returns delta_zeta: `None` when no episode ended in it or
    /// when it is the first iteration of the phase with episodes (no `zeta_before`).
    pub(crate) fn end_iteration(&mut self, cfg: ZetaConfig, unit: DeltaZetaUnit) -> Option<f64> {
        let after = self.zeta(cfg);
        let n = self.iter_episodes;
        let delta = match (self.zeta_at_iter_start, after) {
            (Some(before), Some(after)) if n > 0 => Some(match unit {
                DeltaZetaUnit::PerIteration => after - before,
                DeltaZetaUnit::PerEpisode => (after - before) / n as f64,
            }),
            _ => None,
        };
        self.zeta_at_iter_start = after;
        self.iter_episodes = 0;
        self.iter_successes = 0;
        delta
    }

    /// Episodes that ended in the current phase.
    pub fn episodes(&self) -> u64 {
        self.episodes
    }

    /// Successful episodes in the current phase.
    pub fn successes(&self) -> u64 {
        self.successes
    }

    /// Episodes that ended in the current iteration.
    pub fn iteration_episodes(&self) -> u64 {
        self.iter_episodes
    }

    /// Success rate of the current iteration's episodes alone; `None` without episodes.
    pub fn iteration_success_rate(&self) -> Option<f64> {
        (self.iter_episodes > 0).then(|| self.iter_successes as f64 / self.iter_episodes as f64)
    }

    pub(crate) fn validate(&self) -> Result<()> {
        if self.successes > self.episodes {
            return Err(state_err(
                "zeta_tracker.successes",
                format!("{} exceeds episodes {}", self.successes, self.episodes),
            ));
        }
        if self.iter_successes > self.iter_episodes {
            return Err(state_err(
                "zeta_tracker.iter_successes",
                format!(
                    "{} exceeds iter_episodes {}",
                    self.iter_successes, self.iter_episodes
                ),
            ));
        }
        if self.iter_episodes > self.episodes {
            return Err(state_err(
                "zeta_tracker.iter_episodes",
                format!("{} exceeds episodes {}", self.iter_episodes, self.episodes),
            ));
        }
        if !(self.ema_w.is_finite() && (0.0..=1.0).contains(&self.ema_w)) {
            return Err(state_err(
                "zeta_tracker.ema_w",
                format!("must be in [0, 1], got {}", self.ema_w),
            ));
        }
        if !(self.ema_m.is_finite() && self.ema_m >= 0.0 && self.ema_m <= self.ema_w + 1e-9) {
            return Err(state_err(
                "zeta_tracker.ema_m",
                format!("must be in [0, ema_w], got {}", self.ema_m),
            ));
        }
        if let Some(z) = self.zeta_at_iter_start {
            if !(z.is_finite() && (0.0..=1.0 + 1e-9).contains(&z)) {
                return Err(state_err(
                    "zeta_tracker.zeta_at_iter_start",
                    format!("must be in [0, 1], got {z}"),
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn phase_mean_and_delta() {
        let cfg = ZetaConfig::PhaseMean;
        let mut z = ZetaTracker::default();
        assert_eq!(z.zeta(cfg), None);
        assert_eq!(z.end_iteration(cfg, DeltaZetaUnit::PerIteration), None); // no episodes
        z.record(true, cfg);
        z.record(false, cfg);
        assert_eq!(z.zeta(cfg), Some(0.5));
        assert_eq!(z.end_iteration(cfg, DeltaZetaUnit::PerIteration), None); // no zeta_before
        z.record(true, cfg);
        z.record(true, cfg);
        // 3/4 - 1/2
        assert_eq!(
            z.end_iteration(cfg, DeltaZetaUnit::PerIteration),
            Some(0.25)
        );
        assert_eq!(z.end_iteration(cfg, DeltaZetaUnit::PerIteration), None); // empty iteration
        z.record(false, cfg);
        z.record(false, cfg);
        z.record(false, cfg);
        z.record(false, cfg);
        // (3/8 - 3/4) / 4 episodes
        let d = z.end_iteration(cfg, DeltaZetaUnit::PerEpisode).unwrap();
        assert!((d - (-0.375 / 4.0)).abs() < 1e-12);
    }

    #[test]
    fn ema_bias_corrected_by_hand() {
        let cfg = ZetaConfig::Ema { beta: 0.5 };
        let mut z = ZetaTracker::default();
        z.record(true, cfg);
        // m = 0.5, w = 0.5 -> 1
        assert_eq!(z.zeta(cfg), Some(1.0));
        z.end_iteration(cfg, DeltaZetaUnit::PerIteration);
        z.record(false, cfg);
        // m = 0.25, w = 0.75 -> 1/3
        let d = z.end_iteration(cfg, DeltaZetaUnit::PerIteration).unwrap();
        assert!((z.zeta(cfg).unwrap() - 1.0 / 3.0).abs() < 1e-12);
        assert!((d - (1.0 / 3.0 - 1.0)).abs() < 1e-12);
        z.record(true, cfg);
        // m = 0.625, w = 0.875 -> 5/7
        assert!((z.zeta(cfg).unwrap() - 5.0 / 7.0).abs() < 1e-12);
        z.validate().unwrap();
    }

    #[test]
    fn zeta_is_at_most_one_for_a_state_the_check_lets_through() {
        // ema_m may exceed ema_w by 1e-9 (rounding); with a tiny ema_w the ratio was 2.
        let cfg = ZetaConfig::Ema { beta: 0.9 };
        let z = ZetaTracker {
            episodes: 1,
            successes: 1,
            ema_m: 2e-9,
            ema_w: 1e-9,
            ..Default::default()
        };
        z.validate().unwrap();
        assert_eq!(z.zeta(cfg), Some(1.0));
    }
}
