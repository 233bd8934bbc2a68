//! The student of the teacher-student step (paper Sec. III-E and V-D, after Miki et al. 2022):
//! pi_s(a | o_prop), a joint policy that sees only what a real robot measures (body rates,
//! projected gravity, joint errors and rates, phi) over the last `history` policy steps, plus
//! the command it is given (`command_dim` entries). It is trained onto the WARL teacher
//! (`warl_learner::distillation`); this is the network that acts.
//!
//! The input rows are the teacher's normalised observation cut to its o_prop part (the
//! first `prop_dim` entries, `warl_sim::task::obs_dims`), oldest step first, then the
//! command: the student keeps the teacher's normaliser for those dims, so no statistics have
//! to be re-learnt.
//!
//! Optionally the student carries an estimator (Ji et al. 2022, "Concurrent training of a
//! control policy and a state estimator"): a second MLP that infers `estimate_dim` entries
//! of o_priv a real robot does not measure (the base linear velocity) from the same history,
//! fed to the policy after the command. It is trained by regression on the teacher's
//! observation while the policy is distilled.

use std::collections::{BTreeMap, HashMap};

use candle_core::{Device, Tensor};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::error::{check_len, PolicyError, Result};
use crate::mlp::{with_slice, Mlp};
use crate::st;

/// The student's format version, in its weights' metadata and in `warl distill`'s student.json.
pub const FORMAT: &str = "warl-student-v1";
/// Sanity bounds for configs and student files (a crafted file must not allocate terabytes).
pub const MAX_HISTORY: usize = 1000;
const MAX_WIDTH: usize = 65536;

/// Sizes of the student's input and output.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct StudentDims {
    pub prop_dim: usize,
    pub history: usize,
    pub num_joints: usize,
    /// Entries of the episode's command after the history (`warl_sim::task::COMMAND_DIM`,
    /// or 0: a student that is not told its command; students saved before it existed).
    #[serde(default)]
    pub command_dim: usize,
    /// Entries the estimator infers from the history and appends to the policy's input
    /// (the base linear velocity in the body frame, normalised as the teacher saw it), or 0:
    /// no estimator (students saved before it existed).
    #[serde(default)]
    pub estimate_dim: usize,
    /// Entries of the measured base linear velocity after the command (body frame, m/s, raw:
    /// what a robot's state estimator reports; `[distill] measured_velocity`), or 0: the
    /// paper's student, which has none (students saved before it existed).
    #[serde(default)]
    pub velocity_dim: usize,
}

impl StudentDims {
    /// One input row: the o_prop history, then the command, then the measured velocity.
    pub fn input_dim(&self) -> usize {
        self.history_dim() + self.command_dim + self.velocity_dim
    }

    /// The o_prop history part of a row (the estimator's input).
    pub fn history_dim(&self) -> usize {
        self.prop_dim * self.history
    }

    /// The policy network's input: a row, then the estimate.
    pub fn policy_input_dim(&self) -> usize {
        self.input_dim() + self.estimate_dim
    }
}

/// pi_s: an ELU MLP from `history` stacked o_prop rows and the command (and, with an
/// estimator, its estimate) to the joint action mean.
#[derive(Debug)]
pub struct Student {
    dims: StudentDims,
    hidden: Vec<usize>,
    estimator_hidden: Vec<usize>,
    mlp: Mlp,
    estimator: Option<Mlp>,
    device: Device,
}

impl Student {
    /// A fresh student; `estimator_hidden` sizes the estimator's layers when
    /// `dims.estimate_dim > 0` (ignored otherwise).
    pub fn new(
        dims: StudentDims,
        hidden: &[usize],
        estimator_hidden: &[usize],
        seed: u64,
    ) -> Result<Self> {
        let ok = |v: usize| (1..=MAX_WIDTH).contains(&v);
        let has_est = dims.estimate_dim > 0;
        let sane = ok(dims.prop_dim)
            && ok(dims.num_joints)
            && dims.command_dim <= MAX_WIDTH
            && dims.estimate_dim <= MAX_WIDTH
            && dims.velocity_dim <= MAX_WIDTH
            && (1..=MAX_HISTORY).contains(&dims.history)
            && hidden.iter().all(|w| ok(*w))
            && (!has_est
                || (!estimator_hidden.is_empty() && estimator_hidden.iter().all(|w| ok(*w))));
        if !sane {
            return Err(PolicyError::InvalidInput(format!(
                "student dims {dims:?} / hidden {hidden:?} / estimator_hidden {estimator_hidden:?}: each must be in 1..={MAX_WIDTH} (history 1..={MAX_HISTORY}, command_dim, estimate_dim and velocity_dim 0..={MAX_WIDTH}; an estimator needs at least one layer)"
            )));
        }
        let device = Device::Cpu;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        // The policy first: without an estimator the weights are those of earlier students.
        let mlp = Mlp::new(
            dims.policy_input_dim(),
            hidden,
            dims.num_joints,
            &mut rng,
            &device,
        )?;
        let (estimator, estimator_hidden) = if has_est {
            let e = Mlp::new(
                dims.history_dim(),
                estimator_hidden,
                dims.estimate_dim,
                &mut rng,
                &device,
            )?;
            (Some(e), estimator_hidden.to_vec())
        } else {
            (None, Vec::new())
        };
        Ok(Self {
            dims,
            hidden: hidden.to_vec(),
            estimator_hidden,
            mlp,
            estimator,
            device,
        })
    }

    pub fn dims(&self) -> StudentDims {
        self.dims
    }

    /// pi_s's policy network (policy input -> joint action means; the distillation's
    /// backward pass runs through it).
    pub fn mlp(&self) -> &Mlp {
        &self.mlp
    }

    /// The estimator (o_prop history -> estimate), if the student has one.
    pub fn estimator(&self) -> Option<&Mlp> {
        self.estimator.as_ref()
    }

    /// pi_s's policy layers (policy input -> joint action means), for export: ELU after each
    /// but the last.
    pub fn layers(&self) -> Result<Vec<crate::mlp::DenseLayer>> {
        self.mlp.dense_layers()
    }

    /// The estimator's layers (o_prop history -> estimate; empty without one), for export.
    pub fn estimator_layers(&self) -> Result<Vec<crate::mlp::DenseLayer>> {
        self.estimator
            .as_ref()
            .map_or_else(|| Ok(Vec::new()), Mlp::dense_layers)
    }

    /// `n` input rows as a tensor, their length and finiteness checked.
    pub fn input(&self, x: &[f32], n: usize) -> Result<Tensor> {
        crate::model::batch_input("student input", x, n, self.dims.input_dim(), &self.device)
    }

    /// The history part of `n` input rows (the estimator's input) as a tensor.
    pub fn history_input(&self, x: &[f32], n: usize) -> Result<Tensor> {
        let (w, hd) = (self.dims.input_dim(), self.dims.history_dim());
        check_len("student input", x.len(), n * w)?;
        let h: Vec<f32> = x.chunks(w).flat_map(|r| &r[..hd]).copied().collect();
        crate::model::batch_input("student history", &h, n, hd, &self.device)
    }

    /// The estimator's output for `n` input rows (`n x estimate_dim`; empty without one).
    pub fn estimate(&self, x: &[f32], n: usize) -> Result<Vec<f32>> {
        match &self.estimator {
            None => Ok(Vec::new()),
            Some(e) => with_slice(&e.forward(&self.history_input(x, n)?)?, |s| s.to_vec()),
        }
    }

    /// The policy's input for `n` rows: each row, then its estimate (`n x estimate_dim`).
    pub fn policy_input(&self, x: &[f32], estimate: &[f32], n: usize) -> Result<Tensor> {
        let (w, ed) = (self.dims.input_dim(), self.dims.estimate_dim);
        check_len("student input", x.len(), n * w)?;
        check_len("student estimate", estimate.len(), n * ed)?;
        if ed == 0 {
            return self.input(x, n);
        }
        let mut v = Vec::with_capacity(n * (w + ed));
        for (r, e) in x.chunks(w).zip(estimate.chunks(ed)) {
            v.extend_from_slice(r);
            v.extend_from_slice(e);
        }
        crate::model::batch_input(
            "student policy input",
            &v,
            n,
            self.dims.policy_input_dim(),
            &self.device,
        )
    }

    /// Joint action means for `n` input rows.
    pub fn act(&self, x: &[f32], n: usize) -> Result<Vec<f32>> {
        let inp = if self.estimator.is_some() {
            let est = self.estimate(x, n)?;
            self.policy_input(x, &est, n)?
        } else {
            self.input(x, n)?
        };
        let y = self.mlp.forward(&inp)?;
        with_slice(&y, |s| s.to_vec())
    }

    /// Weights (safetensors), with the dims and hidden sizes as metadata.
    pub fn to_safetensors_bytes(&self) -> Result<Vec<u8>> {
        let mut arrays = st::arrays_of(self.mlp.named_vars(), "pi_s.")?;
        if let Some(e) = &self.estimator {
            arrays.extend(st::arrays_of(e.named_vars(), EST_PREFIX)?);
        }
        let mut meta = HashMap::new();
        meta.insert("format".into(), FORMAT.into());
        meta.insert("dims".into(), serde_json::to_string(&self.dims)?);
        meta.insert("hidden".into(), serde_json::to_string(&self.hidden)?);
        if self.estimator.is_some() {
            meta.insert(
                "estimator_hidden".into(),
                serde_json::to_string(&self.estimator_hidden)?,
            );
        }
        st::encode(&arrays, meta)
    }

    /// A student from [`Self::to_safetensors_bytes`]; names, shapes and finiteness are
    /// checked.
    pub fn from_safetensors_bytes(bytes: &[u8]) -> Result<Self> {
        let (arrays, meta) = st::decode(bytes)?;
        st::check_format(&meta, "metadata", FORMAT)?;
        let dims: StudentDims = serde_json::from_str(st::meta_field(&meta, "dims")?)?;
        let hidden: Vec<usize> = serde_json::from_str(st::meta_field(&meta, "hidden")?)?;
        if hidden.is_empty() || hidden.contains(&0) {
            return Err(PolicyError::Checkpoint(format!(
                "metadata `hidden` {hidden:?}: needs layers of width > 0"
            )));
        }
        let estimator_hidden: Vec<usize> = match meta.get("estimator_hidden") {
            Some(v) => serde_json::from_str(v)?,
            None => Vec::new(),
        };
        let s = Self::new(dims, &hidden, &estimator_hidden, 0)?;
        let want: BTreeMap<String, Vec<usize>> = s
            .named_vars()
            .into_iter()
            .map(|(n, v)| (n, v.dims().to_vec()))
            .collect();
        st::check_layout("student weights", &want, &arrays)?;
        if let Some((name, _)) = arrays
            .iter()
            .find(|(_, a)| a.data.iter().any(|v| !v.is_finite()))
        {
            return Err(PolicyError::Checkpoint(format!(
                "tensor `{name}` holds non-finite values"
            )));
        }
        for (name, var) in s.named_vars() {
            let a = &arrays[&name];
            var.set(&Tensor::from_slice(&a.data, a.shape.as_slice(), &s.device)?)?;
        }
        Ok(s)
    }

    /// Every parameter under its file name (`pi_s.*`, then `pi_s_est.*`).
    fn named_vars(&self) -> Vec<(String, candle_core::Var)> {
        let mut v: Vec<_> = self
            .mlp
            .named_vars()
            .into_iter()
            .map(|(n, var)| (format!("pi_s.{n}"), var))
            .collect();
        if let Some(e) = &self.estimator {
            v.extend(
                e.named_vars()
                    .into_iter()
                    .map(|(n, var)| (format!("{EST_PREFIX}{n}"), var)),
            );
        }
        v
    }
}

/// Name prefix of the estimator's tensors in the weights file.
const EST_PREFIX: &str = "pi_s_est.";

/// The student's input rows of `n` robots: the last `history` o_prop rows, oldest first,
/// then the episode's command (`command_dim` entries), then the measured base velocity
/// (`velocity_dim`).
#[derive(Debug, Clone)]
pub struct PropHistory {
    n: usize,
    dims: StudentDims,
    rows: Vec<f32>,
}

impl PropHistory {
    pub fn new(n: usize, dims: StudentDims) -> Self {
        Self {
            n,
            dims,
            rows: vec![0.0; n * dims.input_dim()],
        }
    }

    /// Appends robot `i`'s newest o_prop (dropping its oldest); after a reset (`fresh`) every
    /// slot holds this one, as if the robot had stood in it for the whole history.
    pub fn push(&mut self, i: usize, prop: &[f32], fresh: bool) {
        let (d, h, w) = (self.dims.prop_dim, self.dims.history, self.dims.input_dim());
        debug_assert!(i < self.n && prop.len() == d);
        let row = &mut self.rows[i * w..i * w + d * h];
        if fresh {
            for k in 0..h {
                row[k * d..(k + 1) * d].copy_from_slice(prop);
            }
        } else {
            row.copy_within(d.., 0);
            row[(h - 1) * d..].copy_from_slice(prop);
        }
    }

    /// Appends every robot's o_prop, the first `prop_dim` entries of its row of `rows`
    /// (`stride` per robot, e.g. a whole normalised observation); a robot whose episode
    /// ended (`ended(i)`, or every robot at the start) restarts its history.
    pub fn push_rows(&mut self, rows: &[f32], stride: usize, ended: impl Fn(usize) -> bool) {
        let d = self.dims.prop_dim;
        debug_assert!(stride >= d && rows.len() == self.n * stride);
        for i in 0..self.n {
            let row = &rows[i * stride..i * stride + d];
            self.push(i, row, ended(i));
        }
    }

    /// Sets every robot's command from `commands` (`n x source_dim`, e.g.
    /// `VecEnv::commands`); a student without a command ignores them, one whose command has
    /// another size than the source's is refused.
    pub fn set_commands(&mut self, commands: &[f32], source_dim: usize) -> Result<()> {
        let at = self.dims.history_dim();
        self.set_slot("command", at, self.dims.command_dim, commands, source_dim)
    }

    /// Sets every robot's measured base velocity from `velocities` (`n x source_dim`, body
    /// frame, m/s); ignored by a student without that input, refused at another size.
    pub fn set_velocities(&mut self, velocities: &[f32], source_dim: usize) -> Result<()> {
        let at = self.dims.history_dim() + self.dims.command_dim;
        self.set_slot(
            "velocity",
            at,
            self.dims.velocity_dim,
            velocities,
            source_dim,
        )
    }

    /// Every row's entries `at..at + c` from `src` (`n x source_dim`).
    fn set_slot(
        &mut self,
        what: &str,
        at: usize,
        c: usize,
        src: &[f32],
        source_dim: usize,
    ) -> Result<()> {
        if c == 0 {
            return Ok(());
        }
        if source_dim != c {
            return Err(PolicyError::InvalidInput(format!(
                "student {what}: {c} entries, the environment gives {source_dim}"
            )));
        }
        check_len(&format!("student {what}s"), src.len(), self.n * c)?;
        let w = self.dims.input_dim();
        for (i, v) in src.chunks(c).enumerate() {
            self.rows[i * w + at..i * w + at + c].copy_from_slice(v);
        }
        Ok(())
    }

    /// `n` rows of `prop_dim * history + command_dim + velocity_dim`.
    pub fn rows(&self) -> &[f32] {
        &self.rows
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dims() -> StudentDims {
        StudentDims {
            prop_dim: 3,
            history: 2,
            num_joints: 2,
            command_dim: 0,
            estimate_dim: 0,
            velocity_dim: 0,
        }
    }

    fn hist_dims(prop_dim: usize, history: usize, command_dim: usize) -> StudentDims {
        StudentDims {
            prop_dim,
            history,
            num_joints: 1,
            command_dim,
            estimate_dim: 0,
            velocity_dim: 0,
        }
    }

    #[test]
    fn history_shifts_oldest_first_and_a_reset_fills_every_slot() {
        let mut h = PropHistory::new(2, hist_dims(2, 3, 0));
        h.push(1, &[1.0, 2.0], true);
        assert_eq!(&h.rows()[6..], &[1.0, 2.0, 1.0, 2.0, 1.0, 2.0]);
        h.push(1, &[3.0, 4.0], false);
        assert_eq!(&h.rows()[6..], &[1.0, 2.0, 1.0, 2.0, 3.0, 4.0]);
        h.push(1, &[5.0, 6.0], false);
        h.push(1, &[7.0, 8.0], false);
        assert_eq!(&h.rows()[6..], &[3.0, 4.0, 5.0, 6.0, 7.0, 8.0]);
        assert_eq!(&h.rows()[..6], &[0.0; 6], "robot 0 untouched");
        let before = h.rows().to_vec();
        h.set_commands(&[9.0; 6], 3).unwrap();
        assert_eq!(h.rows(), before, "no command: commands ignored");
    }

    #[test]
    fn students_saved_before_the_command_existed_have_none() {
        let d: StudentDims =
            serde_json::from_str(r#"{"prop_dim":31,"history":5,"num_joints":12}"#).unwrap();
        assert_eq!(d.command_dim, 0);
        assert_eq!(d.estimate_dim, 0);
        assert_eq!(d.input_dim(), 155);
        assert_eq!(d.policy_input_dim(), 155);
    }

    #[test]
    fn an_estimator_reads_the_history_and_feeds_the_policy() {
        let d = StudentDims {
            prop_dim: 3,
            history: 2,
            num_joints: 2,
            command_dim: 1,
            estimate_dim: 3,
            velocity_dim: 0,
        };
        assert_eq!((d.input_dim(), d.policy_input_dim()), (7, 10));
        let s = Student::new(d, &[8], &[6, 4], 5).unwrap();
        let est = s.estimator().expect("an estimator");
        assert_eq!(
            est.layers[0].weight.dims(),
            &[6, 6],
            "reads the history only"
        );
        assert_eq!(s.mlp().layers[0].weight.dims(), &[8, 10]);
        let x: Vec<f32> = (0..2 * 7).map(|i| (i as f32 * 0.37).sin()).collect();
        // The estimate depends on the history, not on the command.
        let mut other_cmd = x.clone();
        other_cmd[6] += 1.0;
        other_cmd[13] -= 1.0;
        let e = s.estimate(&x, 2).unwrap();
        assert_eq!(e.len(), 6);
        assert_eq!(e, s.estimate(&other_cmd, 2).unwrap());
        // act = policy([row, estimate]).
        let by_hand = s
            .mlp()
            .forward(&s.policy_input(&x, &e, 2).unwrap())
            .unwrap();
        assert_eq!(
            s.act(&x, 2).unwrap(),
            by_hand.flatten_all().unwrap().to_vec1::<f32>().unwrap()
        );
        let back = Student::from_safetensors_bytes(&s.to_safetensors_bytes().unwrap()).unwrap();
        assert_eq!(back.dims(), d);
        assert_eq!(back.act(&x, 2).unwrap(), s.act(&x, 2).unwrap());
        assert_eq!(back.estimate(&x, 2).unwrap(), e);
        // A file whose estimator tensors are missing is refused by name.
        let plain = Student::new(
            StudentDims {
                estimate_dim: 0,
                ..d
            },
            &[8],
            &[],
            5,
        )
        .unwrap();
        let (arrays, mut meta) = st::decode(&plain.to_safetensors_bytes().unwrap()).unwrap();
        meta.insert("dims".into(), serde_json::to_string(&d).unwrap());
        meta.insert("estimator_hidden".into(), "[6, 4]".into());
        let e = Student::from_safetensors_bytes(&st::encode(&arrays, meta).unwrap())
            .unwrap_err()
            .to_string();
        assert!(e.contains("pi_s"), "{e}");
        assert!(
            Student::new(d, &[8], &[], 0).is_err(),
            "an estimator needs layers"
        );
    }

    #[test]
    fn the_command_follows_the_history_and_survives_its_shifts() {
        let mut h = PropHistory::new(2, hist_dims(2, 2, 3));
        assert_eq!(h.rows().len(), 2 * 7);
        h.set_commands(&[1.0, 0.0, 0.5, 0.0, 0.0, 0.0], 3).unwrap();
        h.push(0, &[7.0, 8.0], true);
        h.push(0, &[5.0, 6.0], false);
        h.push(1, &[3.0, 4.0], true);
        assert_eq!(&h.rows()[..7], &[7.0, 8.0, 5.0, 6.0, 1.0, 0.0, 0.5]);
        assert_eq!(&h.rows()[7..], &[3.0, 4.0, 3.0, 4.0, 0.0, 0.0, 0.0]);
        let e = h.set_commands(&[0.0; 4], 2).unwrap_err().to_string();
        assert!(e.contains("3 entries") && e.contains("gives 2"), "{e}");
        assert!(h.set_commands(&[0.0; 5], 3).is_err(), "wrong length");
    }

    #[test]
    fn the_measured_velocity_follows_the_command() {
        let d = StudentDims {
            velocity_dim: 3,
            ..hist_dims(2, 1, 3)
        };
        assert_eq!(d.input_dim(), 2 + 3 + 3);
        let mut h = PropHistory::new(2, d);
        h.push(0, &[7.0, 8.0], true);
        h.set_velocities(&[0.5, -0.1, 0.0, 1.0, 2.0, 3.0], 3)
            .unwrap();
        h.set_commands(&[1.0, 0.0, 0.5, 0.0, 0.0, 0.0], 3).unwrap();
        h.push(0, &[5.0, 6.0], false);
        assert_eq!(&h.rows()[..8], &[5.0, 6.0, 1.0, 0.0, 0.5, 0.5, -0.1, 0.0]);
        assert_eq!(&h.rows()[8..], &[0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 2.0, 3.0]);
        let e = h.set_velocities(&[0.0; 4], 2).unwrap_err().to_string();
        assert!(e.contains("velocity") && e.contains("gives 2"), "{e}");
        // A student without the input ignores it (the paper's student).
        let mut plain = PropHistory::new(2, hist_dims(2, 1, 3));
        plain.set_velocities(&[9.0; 6], 3).unwrap();
        assert!(plain.rows().iter().all(|v| *v != 9.0));
        // A student with it has a wider first layer.
        let s = Student::new(d, &[4], &[], 0).unwrap();
        assert_eq!(s.act(h.rows(), 2).unwrap().len(), 2);
    }

    #[test]
    fn safetensors_round_trip_and_bad_inputs() {
        let s = Student::new(dims(), &[8], &[], 4).unwrap();
        let x = vec![0.3f32; 2 * dims().input_dim()];
        let bytes = s.to_safetensors_bytes().unwrap();
        let back = Student::from_safetensors_bytes(&bytes).unwrap();
        assert_eq!(back.dims(), dims());
        assert_eq!(back.act(&x, 2).unwrap(), s.act(&x, 2).unwrap());
        let mut bad_x = x.clone();
        bad_x[3] = f32::NAN;
        let e = s.act(&bad_x, 2).unwrap_err().to_string();
        assert!(e.contains("non-finite") && e.contains("column 3"), "{e}");
        assert!(s.act(&x[1..], 2).is_err(), "wrong length");
        let ac = crate::ActorCritic::new(4, 2, 0, 4, &Default::default(), 0).unwrap();
        let e = Student::from_safetensors_bytes(&ac.to_safetensors_bytes().unwrap())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("format"),
            "an actor-critic file is not a student: {e}"
        );
    }

    #[test]
    fn absurd_dims_are_refused_before_allocating() {
        let huge = StudentDims {
            prop_dim: 31,
            history: usize::MAX,
            num_joints: 12,
            command_dim: 0,
            estimate_dim: 0,
            velocity_dim: 0,
        };
        assert!(
            Student::new(huge, &[8], &[], 0).is_err(),
            "no overflow, no allocation"
        );
    }
}
