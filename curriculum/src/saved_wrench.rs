//! Saving wrench sequences (paper Sec. III-D): the buffer of successful sequences, the
//! sequence norm (Eq. 10), the padded sum (Eq. 11), median selection and the EMA blend into
//! `W_saved` (Eq. 12).
//!
//! Equation numbers follow the paper's numbering: Eq. 9 `W^i = {(f_t, tau_t)}`, Eq. 10 the
//! norm, Eq. 11 the sum of two sequences, Eq. 12 the saved-wrench update.
//!
//! A wrench is `[f32; 6]` = `(f_x, f_y, f_z, tau_x, tau_y, tau_z)` in the torso (body)
//! frame, as actually applied in the episode, i.e. already multiplied by alpha (Eqs. 7, 8).
//! Index `t` is the policy step within the episode (step 0 = first action after reset).
//!
//! **Unequal lengths.** Eq. 11 sums two sequences step by step over `t = 0..T` without
//! saying what `T` is when `T_A != T_B`. Here the shorter sequence is padded with zeros up
//! to the longer length (an episode that has ended applies no wrench), so the blend has the
//! length of the longer operand, and `W_saved(t)` is zero for `t` beyond its length.
//!
//! **Median.** When the buffer holds `N^succ` sequences, they are ordered by norm (ties by
//! arrival order) and the *lower median* is taken: index `(n - 1) / 2` of the sorted list,
//! which is the median for odd `n` and the smaller of the two middle sequences for even `n`
//! (a real sequence must be chosen, so the two middle ones cannot be averaged; the lower one
//! is the one with less wrench assistance). **First update.** With no previous `W_saved`
//! (version 0), `W_saved^1 = W^{i*}` as is; blending with an all-zero sequence would only
//! shrink the first replay by `1 - eta`.

use serde::{Deserialize, Serialize};

use crate::error::{state_err, CurriculumError, Result};

/// One 6D body-frame wrench `(f_x, f_y, f_z, tau_x, tau_y, tau_z)`.
pub type Wrench = [f32; 6];

/// The zero wrench.
pub const ZERO_WRENCH: Wrench = [0.0; 6];

/// `|W^i| = sum_t sqrt(||f_t||^2 + kappa ||tau_t||^2)` (Eq. 10). kappa balances torque
/// against force magnitudes (paper: 100, i.e. 1 Nm counts like 10 N).
pub fn sequence_norm(seq: &[Wrench], kappa: f64) -> f64 {
    seq.iter()
        .map(|w| {
            let f2: f64 = w[..3].iter().map(|&x| f64::from(x).powi(2)).sum();
            let t2: f64 = w[3..].iter().map(|&x| f64::from(x).powi(2)).sum();
            (f2 + kappa * t2).sqrt()
        })
        .sum()
}

/// `a_scale W^A + b_scale W^B` step by step (Eq. 11 with weights, as used by Eq. 12), the
/// shorter operand padded with zeros to the longer length.
pub fn weighted_sum_padded(a: &[Wrench], a_scale: f64, b: &[Wrench], b_scale: f64) -> Vec<Wrench> {
    let len = a.len().max(b.len());
    (0..len)
        .map(|t| {
            let wa = a.get(t).copied().unwrap_or(ZERO_WRENCH);
            let wb = b.get(t).copied().unwrap_or(ZERO_WRENCH);
            std::array::from_fn(|c| {
                (a_scale * f64::from(wa[c]) + b_scale * f64::from(wb[c])) as f32
            })
        })
        .collect()
}

/// Index of the lower median of `norms` (ordered by value, ties by index), `None` if empty.
pub fn lower_median_index(norms: &[f64]) -> Option<usize> {
    if norms.is_empty() {
        return None;
    }
    let mut order: Vec<usize> = (0..norms.len()).collect();
    order.sort_by(|&i, &j| norms[i].total_cmp(&norms[j]).then(i.cmp(&j)));
    Some(order[(norms.len() - 1) / 2])
}

/// Returns an error naming the first non-finite component of `seq`.
pub fn check_finite(seq: &[Wrench]) -> Result<()> {
    for (step, w) in seq.iter().enumerate() {
        if let Some(component) = w.iter().position(|x| !x.is_finite()) {
            return Err(CurriculumError::NonFiniteWrench { step, component });
        }
    }
    Ok(())
}

/// `W_saved^j`: the sequence replayed (times sigma) in the Joint-only adaptation phase.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SavedWrench {
    /// `j`: number of updates so far (0 = nothing saved yet, `steps` empty). Actors can
    /// compare it with the version they hold to know when to fetch a new copy.
    pub version: u64,
    /// `W_saved(t)` for `t = 0..len`.
    pub steps: Vec<Wrench>,
}

impl SavedWrench {
    /// `W_saved(t)`, zero beyond the saved length (the source episodes had ended there).
    pub fn at(&self, t: usize) -> Wrench {
        self.steps.get(t).copied().unwrap_or(ZERO_WRENCH)
    }

    /// Number of saved steps.
    pub fn len(&self) -> usize {
        self.steps.len()
    }

    /// True when nothing has been saved (or only empty sequences were).
    pub fn is_empty(&self) -> bool {
        self.steps.is_empty()
    }
}

/// Parameters of the saved-wrench update, taken from [`crate::CurriculumConfig`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BlendParams {
    /// N^succ: sequences per update.
    pub n_succ: usize,
    /// eta: weight of the previous `W_saved` (Eq. 12).
    pub eta: f64,
    /// kappa: torque weight of the norm (Eq. 10).
    pub kappa: f64,
}

/// Buffer of successful wrench sequences plus the current `W_saved`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WrenchBuffer {
    sequences: Vec<Vec<Wrench>>,
    saved: SavedWrench,
}

impl WrenchBuffer {
    /// Empty buffer, nothing saved.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds one successful episode's applied wrench sequence. When the buffer then holds
    /// `n_succ` sequences, the lower median by norm is blended into `W_saved` (Eq. 12), the
    /// buffer is cleared and the version bumped; the new version is returned. A sequence
    /// with a non-finite value is rejected and nothing changes.
    pub fn push(&mut self, seq: &[Wrench], params: BlendParams) -> Result<Option<u64>> {
        check_finite(seq)?;
        self.sequences.push(seq.to_vec());
        if self.sequences.len() < params.n_succ.max(1) {
            return Ok(None);
        }
        let norms: Vec<f64> = self
            .sequences
            .iter()
            .map(|s| sequence_norm(s, params.kappa))
            .collect();
        // lower_median_index is Some: the buffer holds at least one sequence here.
        let i_star = lower_median_index(&norms).unwrap_or(0);
        let chosen = std::mem::take(&mut self.sequences)
            .into_iter()
            .nth(i_star)
            .unwrap_or_default();
        self.saved.steps = if self.saved.version == 0 {
            chosen
        } else {
            weighted_sum_padded(&self.saved.steps, params.eta, &chosen, 1.0 - params.eta)
        };
        self.saved.version += 1;
        Ok(Some(self.saved.version))
    }

    /// Sequences waiting for the next update.
    pub fn len(&self) -> usize {
        self.sequences.len()
    }

    /// True when no sequence is waiting.
    pub fn is_empty(&self) -> bool {
        self.sequences.is_empty()
    }

    /// The waiting sequences, in arrival order.
    pub fn pending(&self) -> &[Vec<Wrench>] {
        &self.sequences
    }

    /// The current `W_saved`.
    pub fn saved(&self) -> &SavedWrench {
        &self.saved
    }

    /// Checks a deserialised buffer: finite values, fewer than `n_succ` waiting sequences
    /// (the buffer is cleared when it reaches `n_succ`), empty `W_saved` at version 0.
    pub fn validate(&self, n_succ: usize) -> Result<()> {
        if self.sequences.len() >= n_succ.max(1) {
            return Err(state_err(
                "buffer.sequences",
                format!(
                    "holds {} sequences but is cleared at n_succ = {n_succ}",
                    self.sequences.len()
                ),
            ));
        }
        for (i, s) in self.sequences.iter().enumerate() {
            check_finite(s)
                .map_err(|e| state_err(format!("buffer.sequences[{i}]"), e.to_string()))?;
        }
        check_finite(&self.saved.steps)
            .map_err(|e| state_err("buffer.saved.steps", e.to_string()))?;
        if self.saved.version == 0 && !self.saved.steps.is_empty() {
            return Err(state_err(
                "buffer.saved.version",
                "is 0 (nothing saved) but steps are not empty",
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn w(f: [f32; 3], t: [f32; 3]) -> Wrench {
        [f[0], f[1], f[2], t[0], t[1], t[2]]
    }

    /// A sequence of `len` steps, each with force (x, 0, 0): norm = len * |x|.
    fn force_seq(x: f32, len: usize) -> Vec<Wrench> {
        vec![w([x, 0.0, 0.0], [0.0; 3]); len]
    }

    const P: BlendParams = BlendParams {
        n_succ: 3,
        eta: 0.9,
        kappa: 100.0,
    };

    #[test]
    fn norm_weights_torque_by_kappa() {
        // ||f|| = 5 (3-4-5), ||tau|| = 1 -> sqrt(25 + 100) per step.
        let seq = vec![w([3.0, 4.0, 0.0], [0.0, 0.0, 1.0]); 2];
        assert!((sequence_norm(&seq, 100.0) - 2.0 * 125f64.sqrt()).abs() < 1e-9);
        assert!((sequence_norm(&seq, 0.0) - 10.0).abs() < 1e-9);
        // A pure 1 Nm torque counts like 10 N of force at kappa = 100.
        let tau = vec![w([0.0; 3], [1.0, 0.0, 0.0])];
        assert!((sequence_norm(&tau, 100.0) - 10.0).abs() < 1e-9);
        assert_eq!(sequence_norm(&[], 100.0), 0.0);
    }

    #[test]
    fn median_odd_even_and_ties() {
        assert_eq!(lower_median_index(&[3.0, 1.0, 2.0]), Some(2));
        assert_eq!(lower_median_index(&[4.0, 1.0, 3.0, 2.0]), Some(3)); // sorted 1,2,3,4 -> 2
        assert_eq!(lower_median_index(&[5.0, 5.0, 5.0]), Some(1));
        assert_eq!(lower_median_index(&[7.0]), Some(0));
        assert_eq!(lower_median_index(&[]), None);
    }

    #[test]
    fn median_selection_uses_kappa() {
        // A: force 12 N (norm 12), B: torque 1 Nm (norm 10 at kappa 100, 1 at kappa 0),
        // C: force 5 N (norm 5). Median at kappa=100 is B; at kappa=0 it is C.
        let a = force_seq(12.0, 1);
        let b = vec![w([0.0; 3], [1.0, 0.0, 0.0])];
        let c = force_seq(5.0, 1);
        let mut buf = WrenchBuffer::new();
        assert_eq!(buf.push(&a, P).unwrap(), None);
        assert_eq!(buf.push(&b, P).unwrap(), None);
        assert_eq!(buf.push(&c, P).unwrap(), Some(1));
        assert_eq!(buf.saved().steps, b);
        assert!(buf.is_empty());

        let p0 = BlendParams { kappa: 0.0, ..P };
        let mut buf = WrenchBuffer::new();
        for s in [&a, &b, &c] {
            buf.push(s, p0).unwrap();
        }
        assert_eq!(buf.saved().steps, c);
    }

    #[test]
    fn ema_blend_by_hand_and_padding() {
        let mut buf = WrenchBuffer::new();
        // First update: norms 10, 20, 30 (lengths 1, 2, 3 of force 10) -> median length 2
        // force 10, taken as is.
        for len in [3, 1, 2] {
            buf.push(&force_seq(10.0, len), P).unwrap();
        }
        assert_eq!(buf.saved().version, 1);
        assert_eq!(buf.saved().steps, force_seq(10.0, 2));
        // Second update: median is force 20 over 4 steps (norm 80 between 40 and 120).
        for (x, len) in [(40.0, 1), (20.0, 4), (30.0, 4)] {
            buf.push(&force_seq(x, len), P).unwrap();
        }
        assert_eq!(buf.saved().version, 2);
        // 0.9 * [10, 10, 0, 0] + 0.1 * [20, 20, 20, 20] = [11, 11, 2, 2]
        let got: Vec<f32> = buf.saved().steps.iter().map(|s| s[0]).collect();
        let want = [11.0, 11.0, 2.0, 2.0];
        assert_eq!(got.len(), 4);
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() < 1e-5, "{got:?}");
        }
        assert!(buf.saved().steps.iter().all(|s| s[1..] == [0.0; 5]));
        // W_saved(t) beyond its length is zero.
        assert_eq!(buf.saved().at(3)[0], 2.0);
        assert_eq!(buf.saved().at(4), ZERO_WRENCH);
        assert_eq!(buf.saved().at(usize::MAX), ZERO_WRENCH);
    }

    #[test]
    fn padded_sum_shorter_first_operand() {
        let s = weighted_sum_padded(&force_seq(1.0, 1), 0.5, &force_seq(2.0, 3), 0.5);
        let xs: Vec<f32> = s.iter().map(|s| s[0]).collect();
        assert_eq!(xs, vec![1.5, 1.0, 1.0]);
    }

    #[test]
    fn rejects_non_finite_and_validates() {
        let mut buf = WrenchBuffer::new();
        let mut bad = force_seq(1.0, 3);
        bad[2][4] = f32::NAN;
        match buf.push(&bad, P) {
            Err(CurriculumError::NonFiniteWrench {
                step: 2,
                component: 4,
            }) => {}
            other => panic!("{other:?}"),
        }
        assert!(buf.is_empty());
        buf.validate(3).unwrap();
        buf.push(&force_seq(1.0, 1), P).unwrap();
        assert!(buf.validate(1).is_err());
        buf.saved.steps = force_seq(1.0, 1);
        assert!(buf.validate(3).is_err()); // version 0 with steps
    }
}
