//! The WARL actor-critic: a joint policy pi_j, an optional wrench policy pi_w and a critic,
//! three separate ELU MLPs (rsl_rl's `ActorCritic`, with a second actor head).
//!
//! * pi_j: obs -> `num_joints` action means; learned state-independent log-std `pi_j.log_std`.
//! * pi_w: obs -> 7 means (force 3, torque 3, scale 1; the environment applies
//!   `sigmoid(scale)` and the clip); own log-std `pi_w.log_std`. Present iff `wrench_dim == 7`;
//!   the joint-only baseline has `wrench_dim == 0`.
//! * critic: critic_obs -> 1.
//!
//! Parameters are candle [`Var`]s registered in a [`VarMap`] under the names
//! `pi_j.{i}.weight|bias`, `pi_j.log_std`, `pi_w.*`, `critic.*`. Inference uses the fast
//! no-graph path of [`crate::mlp`]; sampling uses a caller-supplied seeded `rand` RNG
//! (candle's CPU RNG cannot be seeded).

use std::collections::{BTreeMap, HashMap};

use candle_core::{Device, Tensor, Var};
use candle_nn::VarMap;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::config::PolicyConfig;
use crate::distributions::log_prob_f32;
use crate::error::{check_len, shape_err, PolicyError, Result};
use crate::mlp::{with_slice, Mlp};
use crate::st;

/// Size of the wrench action: force (3), torque (3), scale (1) (eq. 5); the wire's
/// [`warl_proto::WRENCH_DIM`], as a `usize`.
pub const WRENCH_DIM: usize = warl_proto::WRENCH_DIM as usize;

const FORMAT: &str = "warl-actor-critic-v1";

/// Input / output sizes of an [`ActorCritic`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelDims {
    pub obs_dim: usize,
    pub num_joints: usize,
    /// 0 (joint-only baseline) or [`WRENCH_DIM`].
    pub wrench_dim: usize,
    pub critic_obs_dim: usize,
}

/// Result of [`ActorCritic::act`]; row-major `[n, dim]` buffers.
#[derive(Debug, Clone, PartialEq)]
pub struct ActOutput {
    pub joint_actions: Vec<f32>,
    /// `Some` iff the wrench was sampled (`sample_wrench` and the model has pi_w).
    pub wrench_actions: Option<Vec<f32>>,
    /// log pi(a|s): joint dims, plus wrench dims when the wrench was sampled.
    pub log_probs: Vec<f32>,
    pub values: Vec<f32>,
    pub joint_mean: Vec<f32>,
    pub wrench_mean: Option<Vec<f32>>,
}

/// Joint policy, optional wrench policy and critic.
pub struct ActorCritic {
    dims: ModelDims,
    config: PolicyConfig,
    device: Device,
    varmap: VarMap,
    pi_j: Mlp,
    pi_w: Option<Mlp>,
    critic: Mlp,
    joint_log_std: Var,
    wrench_log_std: Option<Var>,
}

impl std::fmt::Debug for ActorCritic {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ActorCritic")
            .field("dims", &self.dims)
            .field("config", &self.config)
            .finish_non_exhaustive()
    }
}

impl ActorCritic {
    /// Build a freshly initialised network; the same `seed` gives the same weights.
    pub fn new(
        obs_dim: usize,
        num_joints: usize,
        wrench_dim: usize,
        critic_obs_dim: usize,
        config: &PolicyConfig,
        seed: u64,
    ) -> Result<Self> {
        config.validate()?;
        let dims = ModelDims {
            obs_dim,
            num_joints,
            wrench_dim,
            critic_obs_dim,
        };
        if obs_dim == 0 || num_joints == 0 || critic_obs_dim == 0 {
            return Err(PolicyError::InvalidInput(format!(
                "obs_dim, num_joints and critic_obs_dim must be > 0, got {dims:?}"
            )));
        }
        if wrench_dim != 0 && wrench_dim != WRENCH_DIM {
            return Err(PolicyError::InvalidInput(format!(
                "wrench_dim must be 0 (joint-only) or {WRENCH_DIM}, got {wrench_dim}"
            )));
        }
        let device = Device::Cpu;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let pi_j = Mlp::new(obs_dim, &config.actor_hidden, num_joints, &mut rng, &device)?;
        let pi_w = if wrench_dim == WRENCH_DIM {
            Some(Mlp::new(
                obs_dim,
                &config.actor_hidden,
                WRENCH_DIM,
                &mut rng,
                &device,
            )?)
        } else {
            None
        };
        let critic = Mlp::new(critic_obs_dim, &config.critic_hidden, 1, &mut rng, &device)?;
        let log_std0 = config.init_noise_std.ln();
        let joint_log_std = Var::from_vec(vec![log_std0; num_joints], num_joints, &device)?;
        let wrench_log_std = match pi_w {
            Some(_) => Some(Var::from_vec(
                vec![log_std0; WRENCH_DIM],
                WRENCH_DIM,
                &device,
            )?),
            None => None,
        };
        let model = Self {
            dims,
            config: config.clone(),
            device,
            varmap: VarMap::new(),
            pi_j,
            pi_w,
            critic,
            joint_log_std,
            wrench_log_std,
        };
        {
            let mut data = model
                .varmap
                .data()
                .lock()
                .map_err(|_| PolicyError::InvalidInput("VarMap lock poisoned".into()))?;
            for (name, var) in model.named_vars() {
                data.insert(name, var);
            }
        }
        Ok(model)
    }

    pub fn dims(&self) -> ModelDims {
        self.dims
    }

    pub fn config(&self) -> &PolicyConfig {
        &self.config
    }

    pub fn device(&self) -> &Device {
        &self.device
    }

    pub fn has_wrench(&self) -> bool {
        self.pi_w.is_some()
    }

    /// pi_j's network (the learner's backward pass runs through it).
    pub fn pi_j(&self) -> &Mlp {
        &self.pi_j
    }

    /// pi_w's network, where the model has one.
    pub fn pi_w(&self) -> Option<&Mlp> {
        self.pi_w.as_ref()
    }

    /// The critic's network.
    pub fn critic(&self) -> &Mlp {
        &self.critic
    }

    /// pi_j's log-std parameter (see [`Self::joint_log_std`] for its values).
    pub fn joint_log_std_var(&self) -> &Var {
        &self.joint_log_std
    }

    /// pi_w's log-std parameter, where the model has pi_w.
    pub fn wrench_log_std_var(&self) -> Option<&Var> {
        self.wrench_log_std.as_ref()
    }

    /// The candle `VarMap` holding every parameter (same `Var`s as the model uses).
    pub fn varmap(&self) -> &VarMap {
        &self.varmap
    }

    /// Every parameter, in a stable order (pi_j, pi_w, critic).
    pub fn named_vars(&self) -> Vec<(String, Var)> {
        let mut v: Vec<(String, Var)> = self
            .pi_j
            .named_vars()
            .into_iter()
            .map(|(n, var)| (format!("pi_j.{n}"), var))
            .collect();
        v.push(("pi_j.log_std".into(), self.joint_log_std.clone()));
        if let (Some(w), Some(ls)) = (&self.pi_w, &self.wrench_log_std) {
            v.extend(
                w.named_vars()
                    .into_iter()
                    .map(|(n, var)| (format!("pi_w.{n}"), var)),
            );
            v.push(("pi_w.log_std".into(), ls.clone()));
        }
        v.extend(
            self.critic
                .named_vars()
                .into_iter()
                .map(|(n, var)| (format!("critic.{n}"), var)),
        );
        v
    }

    /// pi_j's layers (obs -> joint action means), for export: ELU after each but the last.
    pub fn joint_policy_layers(&self) -> Result<Vec<crate::mlp::DenseLayer>> {
        self.pi_j.dense_layers()
    }

    /// Current joint log-std `[num_joints]`.
    pub fn joint_log_std(&self) -> Result<Vec<f32>> {
        Ok(self.joint_log_std.as_tensor().to_vec1()?)
    }

    /// Clamp both log-stds to `ln(max_noise_std)` (no-op when the config sets none); the
    /// learner calls this after every optimiser step (see [`PolicyConfig::max_noise_std`]).
    pub fn clamp_noise_std(&self) -> Result<()> {
        let Some(max) = self.config.max_noise_std else {
            return Ok(());
        };
        let max_log_std = max.ln();
        for var in std::iter::once(&self.joint_log_std).chain(self.wrench_log_std.as_ref()) {
            var.set(&var.as_tensor().minimum(max_log_std)?)?;
        }
        Ok(())
    }

    /// Replaces the noise bound (a training setting, unlike the architecture): a resumed run
    /// takes it from its training config, not from the checkpoint. Clamps at once, so the
    /// next rollout already acts with the new bound.
    pub fn set_max_noise_std(&mut self, max_noise_std: Option<f32>) -> Result<()> {
        let config = PolicyConfig {
            max_noise_std,
            ..self.config.clone()
        };
        config.validate()?;
        self.config = config;
        self.clamp_noise_std()
    }

    /// The noise bound in force ([`PolicyConfig::max_noise_std`]).
    pub fn max_noise_std(&self) -> Option<f32> {
        self.config.max_noise_std
    }

    /// Current wrench log-std `[7]`, if the model has pi_w.
    pub fn wrench_log_std(&self) -> Result<Option<Vec<f32>>> {
        match &self.wrench_log_std {
            Some(v) => Ok(Some(v.as_tensor().to_vec1()?)),
            None => Ok(None),
        }
    }

    fn input(&self, what: &str, x: &[f32], n: usize, dim: usize) -> Result<Tensor> {
        batch_input(what, x, n, dim, &self.device)
    }

    /// Sample actions for `n` rows of `obs`; the critic sees `obs` too
    /// (requires `critic_obs_dim == obs_dim`; otherwise use [`Self::act_with_critic_obs`]).
    /// `sample_wrench = false` (joint-only adaptation phase, wrench replayed from saved
    /// sequences) skips pi_w and the log-prob covers the joint dims only.
    pub fn act<R: Rng + ?Sized>(
        &self,
        obs: &[f32],
        n: usize,
        rng: &mut R,
        sample_wrench: bool,
    ) -> Result<ActOutput> {
        if self.dims.critic_obs_dim != self.dims.obs_dim {
            return Err(shape_err(
                "act: critic_obs_dim (use act_with_critic_obs)",
                self.dims.obs_dim,
                self.dims.critic_obs_dim,
            ));
        }
        self.act_with_critic_obs(obs, obs, n, rng, sample_wrench)
    }

    /// [`Self::act`] with separate (privileged) critic observations.
    pub fn act_with_critic_obs<R: Rng + ?Sized>(
        &self,
        obs: &[f32],
        critic_obs: &[f32],
        n: usize,
        rng: &mut R,
        sample_wrench: bool,
    ) -> Result<ActOutput> {
        let x = self.input("obs", obs, n, self.dims.obs_dim)?;
        let values = self.values(critic_obs, n)?;
        let joint_mean = tensor_vec(&self.pi_j.forward(&x)?)?;
        let joint_ls = self.joint_log_std()?;
        let (joint_actions, mut log_probs) = sample_rows(&joint_mean, &joint_ls, n, rng);
        let (mut wrench_actions, mut wrench_mean) = (None, None);
        if let (true, Some(pi_w), Some(ls)) = (sample_wrench, &self.pi_w, &self.wrench_log_std) {
            let mean = tensor_vec(&pi_w.forward(&x)?)?;
            let ls: Vec<f32> = ls.as_tensor().to_vec1()?;
            let (a, lp) = sample_rows(&mean, &ls, n, rng);
            log_probs.iter_mut().zip(lp).for_each(|(l, w)| *l += w);
            wrench_actions = Some(a);
            wrench_mean = Some(mean);
        }
        Ok(ActOutput {
            joint_actions,
            wrench_actions,
            log_probs,
            values,
            joint_mean,
            wrench_mean,
        })
    }

    /// pi_w's mean action `[n, 7]` alone (the frozen wrench policy's closed-loop share of
    /// an adaptation's replay); an error for a model without pi_w.
    pub fn wrench_mean(&self, obs: &[f32], n: usize) -> Result<Vec<f32>> {
        let x = self.input("obs", obs, n, self.dims.obs_dim)?;
        match &self.pi_w {
            Some(w) => tensor_vec(&w.forward(&x)?),
            None => Err(shape_err("wrench_mean: pi_w", "a wrench policy", "none")),
        }
    }

    /// Deterministic actions (the means): `(joint [n, J], wrench [n, 7] if pi_w exists)`.
    pub fn act_deterministic(&self, obs: &[f32], n: usize) -> Result<(Vec<f32>, Option<Vec<f32>>)> {
        let x = self.input("obs", obs, n, self.dims.obs_dim)?;
        let joint = tensor_vec(&self.pi_j.forward(&x)?)?;
        let wrench = match &self.pi_w {
            Some(w) => Some(tensor_vec(&w.forward(&x)?)?),
            None => None,
        };
        Ok((joint, wrench))
    }

    /// Critic values `[n]`.
    pub fn values(&self, critic_obs: &[f32], n: usize) -> Result<Vec<f32>> {
        let x = self.input("critic_obs", critic_obs, n, self.dims.critic_obs_dim)?;
        tensor_vec(&self.critic.forward(&x)?)
    }

    /// Weights as safetensors bytes, with dims and policy config in the metadata.
    pub fn to_safetensors_bytes(&self) -> Result<Vec<u8>> {
        let arrays = st::arrays_of(self.named_vars(), "")?;
        let mut meta = HashMap::new();
        meta.insert("format".into(), FORMAT.into());
        meta.insert("dims".into(), serde_json::to_string(&self.dims)?);
        meta.insert("policy".into(), serde_json::to_string(&self.config)?);
        st::encode(&arrays, meta)
    }

    /// Load weights saved by [`Self::to_safetensors_bytes`] into this model. Every name and
    /// shape is checked before anything is written, so a failed load leaves the model as it was.
    pub fn load_safetensors_bytes(&mut self, bytes: &[u8]) -> Result<()> {
        let (arrays, _) = st::decode(bytes)?;
        let want: BTreeMap<String, Vec<usize>> = self
            .named_vars()
            .into_iter()
            .map(|(n, v)| (n, v.dims().to_vec()))
            .collect();
        st::check_layout("actor-critic weights", &want, &arrays)?;
        if let Some((name, _)) = arrays
            .iter()
            .find(|(_, a)| a.data.iter().any(|v| !v.is_finite()))
        {
            return Err(PolicyError::Checkpoint(format!(
                "tensor `{name}` holds non-finite values"
            )));
        }
        for (name, var) in self.named_vars() {
            let a = &arrays[&name];
            var.set(&Tensor::from_slice(
                &a.data,
                a.shape.as_slice(),
                &self.device,
            )?)?;
        }
        Ok(())
    }

    /// Build a model from bytes of [`Self::to_safetensors_bytes`] (dims and config from the
    /// metadata), e.g. in an actor process.
    pub fn from_safetensors_bytes(bytes: &[u8]) -> Result<Self> {
        let (arrays, meta) = st::decode(bytes)?;
        st::check_format(&meta, "metadata", FORMAT)?;
        let dims: ModelDims = serde_json::from_str(st::meta_field(&meta, "dims")?)?;
        let config: PolicyConfig = serde_json::from_str(st::meta_field(&meta, "policy")?)?;
        // The metadata sizes the network that is built below; a crafted header (a weights
        // message from the network, a damaged checkpoint) must not make it allocate more
        // than the tensors that actually came with it.
        let held: usize = arrays.values().map(|a| a.data.len()).sum();
        match parameter_count(dims, &config) {
            Some(n) if n == held => {}
            n => {
                return Err(PolicyError::Checkpoint(format!(
                    "metadata `dims` {dims:?} and hidden sizes {:?} / {:?} imply {} parameters, the tensors hold {held}",
                    config.actor_hidden,
                    config.critic_hidden,
                    n.map_or("more than usize::MAX".to_string(), |n| n.to_string())
                )))
            }
        }
        let mut m = Self::new(
            dims.obs_dim,
            dims.num_joints,
            dims.wrench_dim,
            dims.critic_obs_dim,
            &config,
            0,
        )?;
        m.load_safetensors_bytes(bytes)?;
        Ok(m)
    }
}

/// Parameters of [`ActorCritic::new`]'s network for these sizes (weights, biases and
/// log-stds), or `None` on overflow.
fn parameter_count(dims: ModelDims, config: &PolicyConfig) -> Option<usize> {
    fn mlp(input: usize, hidden: &[usize], output: usize) -> Option<usize> {
        let mut n = 0usize;
        let mut fan_in = input;
        for &fan_out in hidden.iter().chain(std::iter::once(&output)) {
            n = n.checked_add(fan_in.checked_mul(fan_out)?.checked_add(fan_out)?)?;
            fan_in = fan_out;
        }
        Some(n)
    }
    let mut n = mlp(dims.obs_dim, &config.actor_hidden, dims.num_joints)?
        .checked_add(dims.num_joints)?
        .checked_add(mlp(dims.critic_obs_dim, &config.critic_hidden, 1)?)?;
    if dims.wrench_dim > 0 {
        n = n
            .checked_add(mlp(dims.obs_dim, &config.actor_hidden, dims.wrench_dim)?)?
            .checked_add(dims.wrench_dim)?;
    }
    Some(n)
}

impl ActorCritic {
    /// Every parameter as `(name, flat values)`, in [`Self::named_vars`] order.
    pub fn flat_weights(&self) -> Result<Vec<(String, Vec<f32>)>> {
        self.named_vars()
            .into_iter()
            .map(|(n, v)| Ok((n, v.as_tensor().flatten_all()?.to_vec1()?)))
            .collect()
    }
}

/// Contiguous `f32` tensor data as a `Vec`.
/// Row-major `[n, dim]` input as a tensor, after checking its length and finiteness.
pub fn batch_input(what: &str, x: &[f32], n: usize, dim: usize, device: &Device) -> Result<Tensor> {
    if n == 0 {
        return Err(PolicyError::InvalidInput(format!("{what}: batch is empty")));
    }
    check_len(what, x.len(), n * dim)?;
    if let Some(i) = x.iter().position(|v| !v.is_finite()) {
        return Err(PolicyError::InvalidInput(format!(
            "{what}: non-finite value at row {}, column {}",
            i / dim,
            i % dim
        )));
    }
    Ok(Tensor::from_slice(x, (n, dim), device)?)
}

pub fn tensor_vec(t: &Tensor) -> Result<Vec<f32>> {
    with_slice(t, |s| s.to_vec())
}

/// `a = mu + sigma * eps`, eps ~ N(0, 1), and log pi(a) per row.
fn sample_rows<R: Rng + ?Sized>(
    mean: &[f32],
    log_std: &[f32],
    n: usize,
    rng: &mut R,
) -> (Vec<f32>, Vec<f32>) {
    let k = log_std.len();
    let std: Vec<f32> = log_std.iter().map(|s| s.exp()).collect();
    let mut actions = Vec::with_capacity(n * k);
    let mut log_probs = Vec::with_capacity(n);
    for row in mean.chunks_exact(k) {
        let start = actions.len();
        for (&m, &s) in row.iter().zip(&std) {
            let eps: f32 = rng.sample(StandardNormal);
            actions.push(m + s * eps);
        }
        log_probs.push(log_prob_f32(&actions[start..], row, log_std));
    }
    (actions, log_probs)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small(wrench: usize) -> ActorCritic {
        let cfg = PolicyConfig {
            actor_hidden: vec![16, 8],
            critic_hidden: vec![12],
            init_noise_std: 0.5,
            max_noise_std: None,
        };
        ActorCritic::new(5, 3, wrench, 5, &cfg, 7).unwrap()
    }

    #[test]
    fn set_max_noise_std_clamps_at_once_and_is_saved() {
        let mut m = small(7);
        assert!(m
            .joint_log_std()
            .unwrap()
            .iter()
            .all(|l| (l - 0.5f32.ln()).abs() < 1e-6));
        m.set_max_noise_std(Some(0.25)).unwrap();
        let bound = 0.25f32.ln() + 1e-6;
        assert!(m.joint_log_std().unwrap().iter().all(|l| *l <= bound));
        assert!(m
            .wrench_log_std()
            .unwrap()
            .unwrap()
            .iter()
            .all(|l| *l <= bound));
        let back = ActorCritic::from_safetensors_bytes(&m.to_safetensors_bytes().unwrap()).unwrap();
        assert_eq!(back.max_noise_std(), Some(0.25));
        assert!(m.set_max_noise_std(Some(-1.0)).is_err(), "validated");
    }

    #[test]
    fn act_shapes_and_log_prob() {
        let m = small(7);
        let obs: Vec<f32> = (0..20).map(|i| i as f32 * 0.1).collect();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let out = m.act(&obs, 4, &mut rng, true).unwrap();
        assert_eq!(out.joint_actions.len(), 12);
        assert_eq!(out.wrench_actions.as_ref().unwrap().len(), 28);
        assert_eq!(out.values.len(), 4);
        let jl = m.joint_log_std().unwrap();
        let wl = m.wrench_log_std().unwrap().unwrap();
        let wa = out.wrench_actions.as_ref().unwrap();
        let wm = out.wrench_mean.as_ref().unwrap();
        for r in 0..4 {
            let want = log_prob_f32(
                &out.joint_actions[3 * r..3 * r + 3],
                &out.joint_mean[3 * r..3 * r + 3],
                &jl,
            ) + log_prob_f32(&wa[7 * r..7 * r + 7], &wm[7 * r..7 * r + 7], &wl);
            assert!((out.log_probs[r] - want).abs() < 1e-5);
        }
        let joint_only = m.act(&obs, 4, &mut rng, false).unwrap();
        assert!(joint_only.wrench_actions.is_none());
        // Means agree with the autograd reference forward.
        let x = Tensor::from_slice(&obs, (4, 5), m.device()).unwrap();
        let reference = m.pi_j.forward_autograd(&x).unwrap().flatten_all().unwrap();
        let reference: Vec<f32> = reference.to_vec1().unwrap();
        for (a, b) in reference.iter().zip(&out.joint_mean) {
            assert!((a - b).abs() < 1e-5);
        }
        // Same seed, same samples.
        let mut r1 = ChaCha8Rng::seed_from_u64(9);
        let mut r2 = ChaCha8Rng::seed_from_u64(9);
        assert_eq!(
            m.act(&obs, 4, &mut r1, true).unwrap(),
            m.act(&obs, 4, &mut r2, true).unwrap()
        );
    }

    #[test]
    fn bad_inputs_are_errors() {
        let m = small(0);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        assert!(m.act(&[0.0; 9], 2, &mut rng, true).is_err());
        assert!(m.act(&[], 0, &mut rng, true).is_err());
        let mut obs = vec![0.0; 10];
        obs[7] = f32::NAN;
        let e = m.act(&obs, 2, &mut rng, true).unwrap_err().to_string();
        assert!(e.contains("row 1"), "{e}");
        assert!(ActorCritic::new(5, 3, 6, 5, &PolicyConfig::default(), 0).is_err());
        assert!(!m.has_wrench());
        assert!(m
            .act(&[0.0; 10], 2, &mut rng, true)
            .unwrap()
            .wrench_actions
            .is_none());
    }

    #[test]
    fn safetensors_round_trip_and_rejections() {
        let a = small(7);
        let bytes = a.to_safetensors_bytes().unwrap();
        let mut b = small(7);
        // different seed -> different weights
        b.pi_j.layers[0]
            .weight
            .set(
                &b.pi_j.layers[0]
                    .weight
                    .as_tensor()
                    .affine(2.0, 1.0)
                    .unwrap(),
            )
            .unwrap();
        b.load_safetensors_bytes(&bytes).unwrap();
        assert!(a.flat_weights().unwrap() == b.flat_weights().unwrap());
        let c = ActorCritic::from_safetensors_bytes(&bytes).unwrap();
        let obs = [0.3f32; 5];
        assert_eq!(
            a.act_deterministic(&obs, 1).unwrap(),
            c.act_deterministic(&obs, 1).unwrap()
        );
        assert_eq!(c.varmap().all_vars().len(), a.named_vars().len());

        // Wrong shapes: a model with other hidden widths.
        let cfg = PolicyConfig {
            actor_hidden: vec![16, 9],
            critic_hidden: vec![12],
            init_noise_std: 0.5,
            max_noise_std: None,
        };
        let other = ActorCritic::new(5, 3, 7, 5, &cfg, 7).unwrap();
        let before = b.flat_weights().unwrap();
        let e = b
            .load_safetensors_bytes(&other.to_safetensors_bytes().unwrap())
            .unwrap_err()
            .to_string();
        assert!(e.contains("pi_j.1.weight") && e.contains("shape"), "{e}");
        assert!(
            b.flat_weights().unwrap() == before,
            "failed load changed weights"
        );
        // Missing wrench head.
        let e = b
            .load_safetensors_bytes(&small(0).to_safetensors_bytes().unwrap())
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing `pi_w.0.weight`"), "{e}");
        assert!(b.load_safetensors_bytes(b"garbage").is_err());
    }

    #[test]
    fn metadata_cannot_size_a_network_its_tensors_do_not_hold() {
        let a = small(7);
        let arrays = st::arrays_of(a.named_vars(), "").unwrap();
        let with = |dims: &str, policy: &str| {
            let mut meta = HashMap::new();
            meta.insert("format".to_string(), FORMAT.to_string());
            meta.insert("dims".to_string(), dims.to_string());
            meta.insert("policy".to_string(), policy.to_string());
            ActorCritic::from_safetensors_bytes(&st::encode(&arrays, meta).unwrap())
        };
        let policy = serde_json::to_string(a.config()).unwrap();
        let dims = serde_json::to_string(&a.dims()).unwrap();
        assert!(with(&dims, &policy).is_ok(), "the honest header loads");
        // A terabyte-sized first layer, and one whose size overflows usize: refused before
        // anything is allocated (an allocation this size would abort the process).
        let huge = r#"{"obs_dim":1000000000,"num_joints":3,"wrench_dim":7,"critic_obs_dim":5}"#;
        let e = with(huge, &policy).unwrap_err().to_string();
        assert!(e.contains("imply") && e.contains("parameters"), "{e}");
        let wide = policy.replacen("[16,8]", &format!("[{},8]", usize::MAX / 2), 1);
        assert_ne!(wide, policy, "the test edits actor_hidden: {policy}");
        let e = with(&dims, &wide).unwrap_err().to_string();
        assert!(e.contains("more than usize::MAX"), "{e}");
    }

    /// A deterministic eval must not depend on how many robots share the batch: row i of a
    /// batched forward is the same to the bit whatever the row count, on and off the
    /// single-threaded path, for pi_j, pi_w and the critic (outputs 12, 7 and 1 wide: gemm's
    /// small-product kernel, `sgemm::SMALL_PRODUCT`, would otherwise take batches of up to
    /// 21, 36 and 256 rows).
    #[test]
    fn deterministic_actions_do_not_depend_on_the_batch_size() {
        let cfg = PolicyConfig {
            actor_hidden: vec![512, 256, 128],
            critic_hidden: vec![64],
            init_noise_std: 1.0,
            max_noise_std: None,
        };
        let (obs_dim, joints) = (51, 12);
        let m = ActorCritic::new(obs_dim, joints, 7, obs_dim, &cfg, 3).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let rows = 300;
        let obs: Vec<f32> = (0..rows * obs_dim)
            .map(|_| rng.random_range(-2.0..2.0))
            .collect();
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        for single in [false, true] {
            let run = |n: usize| {
                let f = || {
                    let x = &obs[..n * obs_dim];
                    let (j, w) = m.act_deterministic(x, n).unwrap();
                    (j, w.unwrap(), m.values(x, n).unwrap())
                };
                if single {
                    crate::sgemm::single_threaded(f)
                } else {
                    f()
                }
            };
            let (full_j, full_w, full_v) = run(rows);
            for n in [1, 2, 4, 8, 13, 21, 22, 36, 37, 50, 64, 128, 256, 257] {
                let (j, w, v) = run(n);
                let what = format!("{n} rows (single-threaded: {single})");
                assert_eq!(bits(&j), bits(&full_j[..n * joints]), "pi_j, {what}");
                assert_eq!(bits(&w), bits(&full_w[..n * 7]), "pi_w, {what}");
                assert_eq!(bits(&v), bits(&full_v[..n]), "critic, {what}");
            }
        }
    }
}
