//! The student of the teacher-student step (paper Sec. III-E and V-D, after Miki et al. 2022):
//! pi_s(a | o_prop), a joint policy that sees only what a real robot measures (body rates,
//! projected gravity, joint errors and rates, phi) over the last `history` policy steps, plus
//! the command it is given (`command_dim` entries), and is trained by supervised regression
//! (DAgger) onto the mean joint action of the WARL teacher pi_j(a | o_prop, o_priv).
//!
//! The input rows are the teacher's normalised observation cut to its o_prop part (the
//! first `prop_dim` entries, `warl_sim::task::obs_dims`), oldest step first, then the
//! command: the student keeps the teacher's normaliser for those dims, so no statistics have
//! to be re-learnt.

use std::collections::{BTreeMap, HashMap};

use candle_core::{Device, Tensor};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::adam::Adam;
use crate::error::{check_len, LearnerError, Result};
use crate::mlp::{with_slice, Mlp};
use crate::st;

const FORMAT: &str = "warl-student-v1";
/// Sanity bounds for configs and student files (a crafted file must not allocate terabytes).
const MAX_HISTORY: usize = 1000;
const MAX_ENVS: usize = 65536;
const MAX_WIDTH: usize = 65536;

/// `[distill]` in the training config: the teacher-student step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DistillConfig {
    /// o_prop steps the student sees, newest last (1: the paper's pi_s(a | o_prop) as
    /// written; a history lets it infer what o_priv held, e.g. the base velocity).
    pub history: usize,
    pub hidden: Vec<usize>,
    pub learning_rate: f32,
    /// DAgger iterations, each `steps_per_iteration` policy steps of every robot.
    pub iterations: u64,
    pub steps_per_iteration: usize,
    pub envs: usize,
    /// Passes over the dataset per iteration, in minibatches of `minibatch` rows.
    pub epochs: usize,
    pub minibatch: usize,
    /// The dataset keeps the rows of the last this many iterations (DAgger aggregates; a
    /// window bounds the memory).
    pub dataset_iterations: usize,
    /// DAgger's beta: the probability that a robot executes the teacher's action instead of
    /// the student's falls linearly from 1 to 0 over this many iterations (0: the student
    /// acts from the start).
    pub beta_iterations: u64,
    /// The student is told the episode's command (`warl_sim::task::COMMAND_DIM`: the goal
    /// offset, 0 when staying in place), as a real robot is. Without it the stay-in-place
    /// episodes and the goal ones start from the same o_prop history with opposite labels.
    pub command: bool,
}

impl Default for DistillConfig {
    fn default() -> Self {
        Self {
            history: 25,
            hidden: vec![512, 256, 128],
            learning_rate: 5e-4,
            iterations: 300,
            steps_per_iteration: 48,
            envs: 256,
            epochs: 1,
            minibatch: 4096,
            dataset_iterations: 16,
            beta_iterations: 60,
            command: true,
        }
    }
}

impl DistillConfig {
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, why: &str| {
            Err(LearnerError::InvalidInput(format!(
                "distill.{field}: {why}"
            )))
        };
        if !(1..=MAX_HISTORY).contains(&self.history) {
            return bad("history", &format!("must be in 1..={MAX_HISTORY}"));
        }
        if self.envs > MAX_ENVS {
            return bad("envs", &format!("must be at most {MAX_ENVS}"));
        }
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            return bad("hidden", "needs at least one layer, each of width > 0");
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return bad("learning_rate", "must be finite and > 0");
        }
        for (f, v) in [
            ("iterations", self.iterations as usize),
            ("steps_per_iteration", self.steps_per_iteration),
            ("envs", self.envs),
            ("epochs", self.epochs),
            ("minibatch", self.minibatch),
            ("dataset_iterations", self.dataset_iterations),
        ] {
            if v == 0 {
                return bad(f, "must be at least 1");
            }
        }
        Ok(())
    }

    /// DAgger's beta at `iteration` (eq. of Ross et al. 2011 with a linear schedule).
    pub fn beta(&self, iteration: u64) -> f32 {
        if iteration >= self.beta_iterations {
            0.0
        } else {
            1.0 - iteration as f32 / self.beta_iterations as f32
        }
    }
}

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
}

impl StudentDims {
    pub fn input_dim(&self) -> usize {
        self.prop_dim * self.history + self.command_dim
    }
}

/// pi_s: an ELU MLP from `history` stacked o_prop rows and the command to the joint action mean.
#[derive(Debug)]
pub struct Student {
    dims: StudentDims,
    hidden: Vec<usize>,
    mlp: Mlp,
    adam: Adam,
    device: Device,
    saturation: Option<f32>,
}

impl Student {
    pub fn new(dims: StudentDims, hidden: &[usize], learning_rate: f32, seed: u64) -> Result<Self> {
        let ok = |v: usize| (1..=MAX_WIDTH).contains(&v);
        let sane = ok(dims.prop_dim)
            && ok(dims.num_joints)
            && dims.command_dim <= MAX_WIDTH
            && (1..=MAX_HISTORY).contains(&dims.history)
            && hidden.iter().all(|w| ok(*w));
        if !sane {
            return Err(LearnerError::InvalidInput(format!(
                "student dims {dims:?} / hidden {hidden:?}: each must be in 1..={MAX_WIDTH} (history 1..={MAX_HISTORY}, command_dim 0..={MAX_WIDTH})"
            )));
        }
        let device = Device::Cpu;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mlp = Mlp::new(dims.input_dim(), hidden, dims.num_joints, &mut rng, &device)?;
        Ok(Self {
            dims,
            hidden: hidden.to_vec(),
            mlp,
            adam: Adam::new(learning_rate),
            device,
            saturation: None,
        })
    }

    /// The action magnitude beyond which the environment saturates (eq. (2): |lambda a| = 1,
    /// so `1 / lambda`). With it the regression error is `y - clamp(t)`, and 0 where student
    /// and teacher are both beyond the bound on the same side: they command the same joint
    /// target. Clipping the labels alone made the fitted means fall short of the bound
    /// exactly where the teacher pushes hardest (the jump), and the student stopped jumping.
    pub fn set_saturation(&mut self, bound: Option<f32>) {
        self.saturation = bound;
    }

    pub fn dims(&self) -> StudentDims {
        self.dims
    }

    /// pi_s's layers (input row -> joint action means), for export: ELU after each but the last.
    pub fn layers(&self) -> Result<Vec<crate::mlp::DenseLayer>> {
        self.mlp.dense_layers()
    }

    fn input(&self, x: &[f32], n: usize) -> Result<Tensor> {
        crate::model::batch_input("student input", x, n, self.dims.input_dim(), &self.device)
    }

    /// Joint action means for `n` input rows.
    pub fn act(&self, x: &[f32], n: usize) -> Result<Vec<f32>> {
        let y = self.mlp.forward(&self.input(x, n)?)?;
        with_slice(&y, |s| s.to_vec())
    }

    /// Mean squared error to `target` (`n x num_joints`), without a step.
    pub fn loss(&self, x: &[f32], target: &[f32], n: usize) -> Result<f32> {
        check_len("student target", target.len(), n * self.dims.num_joints)?;
        let y = self.act(x, n)?;
        Ok(mse(&y, target, self.saturation))
    }

    /// One Adam step on the mean squared error to `target`; returns the loss before it.
    pub fn train_step(&mut self, x: &[f32], target: &[f32], n: usize) -> Result<f32> {
        check_len("student target", target.len(), n * self.dims.num_joints)?;
        if let Some(i) = target.iter().position(|v| !v.is_finite()) {
            return Err(LearnerError::InvalidInput(format!(
                "student target: non-finite value at {i}"
            )));
        }
        let (y, tape) = self.mlp.forward_train(&self.input(x, n)?)?;
        let y = with_slice(&y, |s| s.to_vec())?;
        let loss = mse(&y, target, self.saturation);
        // d/dy mean((y - t)^2) = 2 (y - t) / (n * num_joints).
        let k = 2.0 / y.len() as f32;
        let d: Vec<f32> = y
            .iter()
            .zip(target)
            .map(|(a, b)| k * err(*a, *b, self.saturation))
            .collect();
        let d = Tensor::from_vec(d, (n, self.dims.num_joints), &self.device)?;
        let mut grads = Vec::with_capacity(2 * self.mlp.layers.len());
        for g in self.mlp.backward(&tape, &d)? {
            grads.push(with_slice(&g.weight, |s| s.to_vec())?);
            grads.push(g.bias);
        }
        self.adam.step(&self.mlp.named_vars(), &grads)?;
        Ok(loss)
    }

    /// Weights (safetensors), with the dims and hidden sizes as metadata.
    pub fn to_safetensors_bytes(&self) -> Result<Vec<u8>> {
        let arrays = st::arrays_of(self.mlp.named_vars(), "pi_s.")?;
        let mut meta = HashMap::new();
        meta.insert("format".into(), FORMAT.into());
        meta.insert("dims".into(), serde_json::to_string(&self.dims)?);
        meta.insert("hidden".into(), serde_json::to_string(&self.hidden)?);
        st::encode(&arrays, meta)
    }

    /// A student from [`Self::to_safetensors_bytes`]; names, shapes and finiteness are
    /// checked. The optimiser starts afresh (a loaded student is for acting).
    pub fn from_safetensors_bytes(bytes: &[u8]) -> Result<Self> {
        let (arrays, meta) = st::decode(bytes)?;
        st::check_format(&meta, "metadata", FORMAT)?;
        let dims: StudentDims = serde_json::from_str(st::meta_field(&meta, "dims")?)?;
        let hidden: Vec<usize> = serde_json::from_str(st::meta_field(&meta, "hidden")?)?;
        if hidden.is_empty() || hidden.contains(&0) {
            return Err(LearnerError::Checkpoint(format!(
                "metadata `hidden` {hidden:?}: needs layers of width > 0"
            )));
        }
        let s = Self::new(dims, &hidden, 1e-3, 0)?;
        let want: BTreeMap<String, Vec<usize>> = s
            .mlp
            .named_vars()
            .into_iter()
            .map(|(n, v)| (format!("pi_s.{n}"), v.dims().to_vec()))
            .collect();
        st::check_layout("student weights", &want, &arrays)?;
        if let Some((name, _)) = arrays
            .iter()
            .find(|(_, a)| a.data.iter().any(|v| !v.is_finite()))
        {
            return Err(LearnerError::Checkpoint(format!(
                "tensor `{name}` holds non-finite values"
            )));
        }
        for (name, var) in s.mlp.named_vars() {
            let a = &arrays[&format!("pi_s.{name}")];
            var.set(&Tensor::from_slice(&a.data, a.shape.as_slice(), &s.device)?)?;
        }
        Ok(s)
    }
}

fn mse(y: &[f32], t: &[f32], saturation: Option<f32>) -> f32 {
    let s: f64 = y
        .iter()
        .zip(t)
        .map(|(a, b)| (err(*a, *b, saturation) as f64).powi(2))
        .sum();
    (s / y.len().max(1) as f64) as f32
}

/// Student output minus label, saturation-aware (see [`Student::set_saturation`]).
fn err(y: f32, t: f32, saturation: Option<f32>) -> f32 {
    match saturation {
        Some(m) if (t >= m && y >= m) || (t <= -m && y <= -m) => 0.0,
        Some(m) => y - t.clamp(-m, m),
        None => y - t,
    }
}

/// The student's input rows of `n` robots: the last `history` o_prop rows, oldest first,
/// then the episode's command (`command_dim` entries).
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
        let c = self.dims.command_dim;
        if c == 0 {
            return Ok(());
        }
        if source_dim != c {
            return Err(LearnerError::InvalidInput(format!(
                "student command: {c} entries, the environment gives {source_dim}"
            )));
        }
        check_len("student commands", commands.len(), self.n * c)?;
        let (w, off) = (self.dims.input_dim(), self.dims.input_dim() - c);
        for (i, cmd) in commands.chunks(c).enumerate() {
            self.rows[i * w + off..(i + 1) * w].copy_from_slice(cmd);
        }
        Ok(())
    }

    /// `n` rows of `prop_dim * history + command_dim`.
    pub fn rows(&self) -> &[f32] {
        &self.rows
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    fn dims() -> StudentDims {
        StudentDims {
            prop_dim: 3,
            history: 2,
            num_joints: 2,
            command_dim: 0,
        }
    }

    fn hist_dims(prop_dim: usize, history: usize, command_dim: usize) -> StudentDims {
        StudentDims {
            prop_dim,
            history,
            num_joints: 1,
            command_dim,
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
        assert_eq!(d.input_dim(), 155);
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
    fn regression_onto_a_fixed_teacher_drives_the_loss_down() {
        // Teacher: a fixed nonlinear map of the input; the student must learn it.
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let n = 256;
        let d = dims();
        let x: Vec<f32> = (0..n * d.input_dim())
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let t: Vec<f32> = x
            .chunks(d.input_dim())
            .flat_map(|r| [(r[0] * r[5]).tanh(), r[1] - 0.5 * r[3]])
            .collect();
        let mut s = Student::new(d, &[32, 32], 3e-3, 0).unwrap();
        let before = s.loss(&x, &t, n).unwrap();
        for _ in 0..300 {
            s.train_step(&x, &t, n).unwrap();
        }
        let after = s.loss(&x, &t, n).unwrap();
        assert!(after < 0.1 * before, "loss {before} -> {after}");
    }

    #[test]
    fn safetensors_round_trip_and_bad_inputs() {
        let s = Student::new(dims(), &[8], 1e-3, 4).unwrap();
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
    fn with_saturation_the_fit_may_overshoot_a_saturated_label() {
        // Labels at +-3 with the bound at 1: any output beyond +-1 on the label's side is
        // the same command, so training drives the loss to 0 with outputs past the bound.
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let n = 64;
        let d = dims();
        let x: Vec<f32> = (0..n * d.input_dim())
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let t: Vec<f32> = x
            .chunks(d.input_dim())
            .flat_map(|r| if r[0] > 0.0 { [3.0, -3.0] } else { [-3.0, 3.0] })
            .collect();
        let mut s = Student::new(d, &[32, 32], 3e-3, 0).unwrap();
        s.set_saturation(Some(1.0));
        for _ in 0..300 {
            s.train_step(&x, &t, n).unwrap();
        }
        assert!(s.loss(&x, &t, n).unwrap() < 1e-3);
        let y = s.act(&x, n).unwrap();
        let beyond = y
            .iter()
            .zip(&t)
            .filter(|(a, b)| **a * **b > 0.0 && a.abs() >= 1.0)
            .count();
        assert!(
            beyond >= y.len() * 95 / 100,
            "outputs beyond the bound: {y:?}"
        );
        // The same first step without the bound moves the weights differently.
        let mut plain = Student::new(d, &[32, 32], 3e-3, 0).unwrap();
        plain.train_step(&x, &t, n).unwrap();
        let mut sat = Student::new(d, &[32, 32], 3e-3, 0).unwrap();
        sat.set_saturation(Some(1.0));
        sat.train_step(&x, &t, n).unwrap();
        assert_ne!(plain.act(&x, n).unwrap(), sat.act(&x, n).unwrap());
    }

    #[test]
    fn saturated_actions_on_the_same_side_cost_nothing() {
        assert_eq!(err(5.0, 9.0, Some(4.0)), 0.0, "both saturate high");
        assert_eq!(err(-4.5, -7.0, Some(4.0)), 0.0, "both saturate low");
        assert_eq!(err(3.0, 9.0, Some(4.0)), -1.0, "short of the bound");
        assert_eq!(err(5.0, -9.0, Some(4.0)), 9.0, "opposite sides");
        assert_eq!(err(5.0, 2.0, Some(4.0)), 3.0, "label inside the range");
        assert_eq!(err(5.0, 9.0, None), -4.0, "no bound: plain error");
        assert_eq!(mse(&[5.0, 3.0], &[9.0, 9.0], Some(4.0)), 0.5);
    }

    #[test]
    fn config_validation_names_the_field() {
        let c = DistillConfig {
            history: 0,
            ..Default::default()
        };
        let refused = |c: DistillConfig, field: &str| {
            let e = c.validate().unwrap_err().to_string();
            assert!(e.contains(field), "{e}");
        };
        refused(c, "distill.history");
        let d = DistillConfig::default;
        refused(
            DistillConfig {
                minibatch: 0,
                ..d()
            },
            "distill.minibatch",
        );
        refused(
            DistillConfig {
                history: 1_000_000,
                ..d()
            },
            "distill.history",
        );
        refused(
            DistillConfig {
                envs: 1 << 20,
                ..d()
            },
            "distill.envs",
        );
        let huge = StudentDims {
            prop_dim: 31,
            history: usize::MAX,
            num_joints: 12,
            command_dim: 0,
        };
        assert!(
            Student::new(huge, &[8], 1e-3, 0).is_err(),
            "no overflow, no allocation"
        );
        let c = DistillConfig::default();
        c.validate().unwrap();
        assert_eq!(c.beta(0), 1.0);
        assert_eq!(c.beta(30), 0.5);
        assert_eq!(c.beta(60), 0.0);
        assert_eq!(c.beta(1000), 0.0);
    }
}
