//! `warl export`: a policy as an ONNX file that runs outside warl (onnxruntime, tract, a robot's
//! C++ stack), with the observation normaliser folded in, as rsl_rl and Isaac Lab export.
//!
//! Two kinds of policy:
//! * a `warl distill` student pi_s(a | o_prop history, command): inputs `o_prop_history`
//!   `[batch, history, prop_dim]` (oldest step first; after a reset every slot holds the first
//!   o_prop, as warl fills it), `command` `[batch, 3]` (`[batch, 6]` with `[distill] odometry =
//!   "pose"`: the offset, then the attitude error) and, for a student distilled with
//!   `[distill] measured_velocity`, `base_velocity` `[batch, 3]` (body frame, m/s);
//! * a training run's joint policy pi_j(a | o_prop, o_priv): input `obs` `[batch, obs_dim]`
//!   (privileged, so for sim2sim and analysis rather than a robot).
//!
//! Inputs are raw (unnormalised) values in the order of `warl_sim::task::obs_layout`. Outputs:
//! `actions` `[batch, joints]`, the mean action a before eq. (2); and `q_ref` `[batch, joints]`,
//! the joint targets of eq. (2) as warl applies them:
//! `q_ref = clamp(q_def + q_range * clip(lambda_joint * a, -1, 1), q_lo, q_hi)`. The PD law
//! `tau = kp (q_ref - q) - kd qd`, clipped to the torque limits (and 0 in the direction of motion
//! at the speed limit), runs at `dt` for `decimation` substeps per policy step; the file's
//! metadata holds all of these.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Args;
use rand::{Rng, SeedableRng};
use serde::Serialize;
use warl_policy::{ActorCritic, DenseLayer, ObsNormalizer, OdometrySource, Student};
use warl_sim::task::{obs_layout, COMMAND_DIM};
use warl_sim::{EnvConfig, EnvSpec};

use crate::onnx::{attr_f, attr_i, Dim, GraphBuilder};

/// The file's `warl.format` metadata value: bump it when inputs, outputs or metadata change.
pub const FORMAT: &str = "warl-policy-onnx-v1";

#[derive(Args)]
pub struct ExportArgs {
    /// A `warl distill` student (its directory or student.json), or a training run (a run
    /// directory, its checkpoints/ directory, or a checkpoint .json): its joint policy pi_j.
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// The .onnx file to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Task and robot for q_ref's bounds and the metadata (default: the ones the student or the
    /// run recorded).
    #[arg(long)]
    pub task: Option<String>,
    #[arg(long)]
    pub robot: Option<String>,
    /// Also write this many random inputs with warl's own outputs for them to --samples-out
    /// (JSON), to check the file in another runtime (`scripts/onnx-check.sh`).
    #[arg(long, default_value_t = 0)]
    pub samples: usize,
    #[arg(long, requires = "samples")]
    pub samples_out: Option<PathBuf>,
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
}

/// The loaded network, for warl's own forward.
pub enum Network {
    Student(Student),
    JointPolicy(ActorCritic),
}

/// The policy to export.
pub struct Exportable {
    /// `student` or `joint_policy`.
    pub kind: &'static str,
    pub net: Network,
    pub layers: Vec<DenseLayer>,
    /// The student's estimator (normalised history -> estimate; empty: none).
    pub estimator: Vec<DenseLayer>,
    pub norm: ObsNormalizer,
    /// Student: o_prop steps per input (1 for the joint policy, whose input is one `obs`).
    pub history: usize,
    /// Normalised width of one step (prop_dim, or obs_dim for the joint policy).
    pub step_dim: usize,
    /// Raw command entries appended after the normalised history (student only).
    pub command_dim: usize,
    /// What the command input holds after the start (`[distill] odometry`; student only).
    pub odometry: OdometrySource,
    /// Raw measured base velocity entries after the command (`[distill] measured_velocity`;
    /// student only).
    pub velocity_dim: usize,
    pub iteration: u64,
    pub task: String,
    pub robot: String,
}

impl Exportable {
    pub fn num_joints(&self) -> usize {
        self.layers.last().map_or(0, |l| l.out_dim)
    }

    /// Loads a student or a run's joint policy, checking that the pieces agree.
    pub fn load(a: &ExportArgs) -> Result<Self> {
        let p = &a.checkpoint;
        let e = if crate::load::is_student(p) {
            let (student, norm, meta) = crate::load::student(p)?;
            let d = student.dims();
            Self {
                kind: "student",
                layers: student.layers()?,
                estimator: student.estimator_layers()?,
                net: Network::Student(student),
                norm,
                history: d.history,
                step_dim: d.prop_dim,
                command_dim: d.command_dim,
                odometry: meta.config.odometry,
                velocity_dim: d.velocity_dim,
                iteration: meta.iterations,
                task: a.task.clone().unwrap_or(meta.task),
                robot: a.robot.clone().unwrap_or(meta.robot),
            }
        } else {
            let (model, norm, meta) = crate::load::policy(p, "--checkpoint")?;
            let dir = crate::load::locate(p);
            let (task, robot) = crate::load::recorded_task(&dir, &a.task, &a.robot)?;
            let obs_dim = model.dims().obs_dim;
            Self {
                kind: "joint_policy",
                layers: model.joint_policy_layers()?,
                estimator: Vec::new(),
                net: Network::JointPolicy(model),
                norm,
                history: 1,
                step_dim: obs_dim,
                command_dim: 0,
                odometry: OdometrySource::Off,
                velocity_dim: 0,
                iteration: meta.iteration,
                task,
                robot,
            }
        };
        anyhow::ensure!(
            e.norm.dim() == e.step_dim,
            "--checkpoint: the normaliser has {} dims, the policy reads {} per step",
            e.norm.dim(),
            e.step_dim
        );
        let est_dim = e.estimator.last().map_or(0, |l| l.out_dim);
        let want = e.raw_dim() + est_dim;
        anyhow::ensure!(
            e.layers.first().map(|l| l.in_dim) == Some(want),
            "--checkpoint: the network reads {:?} inputs, history {} x {} + command {} + velocity {} + estimate {est_dim} = {want}",
            e.layers.first().map(|l| l.in_dim),
            e.history,
            e.step_dim,
            e.command_dim,
            e.velocity_dim
        );
        anyhow::ensure!(
            e.estimator
                .first()
                .is_none_or(|l| l.in_dim == e.history * e.step_dim),
            "--checkpoint: the estimator reads {:?} inputs, the history has {} x {}",
            e.estimator.first().map(|l| l.in_dim),
            e.history,
            e.step_dim
        );
        Ok(e)
    }

    /// One raw input row: the history, the command, the measured velocity.
    pub fn raw_dim(&self) -> usize {
        self.history * self.step_dim + self.command_dim + self.velocity_dim
    }

    /// warl's own forward on raw rows ([`Self::raw_dim`] each): the history normalised as
    /// `warl eval` does, then the candle network's mean action.
    pub fn forward(&self, raw: &[f32], n: usize) -> Result<Vec<f32>> {
        let hw = self.history * self.step_dim;
        let w = self.raw_dim();
        anyhow::ensure!(
            raw.len() == n * w,
            "forward: {} values for {n} rows of {w}",
            raw.len()
        );
        let mut x = raw.to_vec();
        for row in x.chunks_exact_mut(w) {
            self.norm.normalize(&mut row[..hw])?;
        }
        Ok(match &self.net {
            Network::Student(s) => s.act(&x, n)?,
            Network::JointPolicy(m) => m.act_deterministic(&x, n)?.0,
        })
    }
}

/// The ONNX graph of `e`, with eq. (2) as `spec` applies it as the second output.
pub fn build_graph(e: &Exportable, spec: &EnvSpec) -> GraphBuilder {
    let (r, lambda_joint) = (&spec.cfg.robot, spec.cfg.sim.lambda_joint);
    let nj = e.num_joints();
    let st = e.norm.state();
    let mean: Vec<f32> = st.mean.iter().map(|&m| m as f32).collect();
    let inv_std: Vec<f32> = st
        .var
        .iter()
        .map(|&v| (1.0 / (v.sqrt() + st.eps)) as f32)
        .collect();
    let mut g = GraphBuilder::new(&format!("warl_{}", e.kind));
    let batch = Dim::Named("batch");
    let (input, step_dims) = if e.kind == "student" {
        let x = g.input(
            "o_prop_history",
            &[batch.clone(), Dim::Fixed(e.history), Dim::Fixed(e.step_dim)],
            "o_prop of the last `history` policy steps, oldest first, raw values",
        );
        (x, vec![1, 1, e.step_dim])
    } else {
        let x = g.input(
            "obs",
            &[batch.clone(), Dim::Fixed(e.step_dim)],
            "[o_prop, o_priv], raw values",
        );
        (x, vec![1, e.step_dim])
    };
    // The normaliser: clip((x - mean) * (1 / (std + eps)), -clip, clip), as warl computes it.
    let m = g.constant("obs_mean", &step_dims, &mean);
    let s = g.constant("obs_inv_std", &step_dims, &inv_std);
    let lo = g.constant("clip_lo", &[], &[-st.clip]);
    let hi = g.constant("clip_hi", &[], &[st.clip]);
    let d = g.node("Sub", &[&input, &m], vec![]);
    let z = g.node("Mul", &[&d, &s], vec![]);
    let mut h = g.node("Clip", &[&z, &lo, &hi], vec![]);
    if e.kind == "student" {
        let shape = g.constant_i64("flat", &[-1, (e.history * e.step_dim) as i64]);
        h = g.node("Reshape", &[&h, &shape], vec![]);
        let flat = h.clone();
        // The raw inputs after the normalised history, in the student's row order.
        for (name, dim, doc) in [
            (
                "command",
                e.command_dim,
                "the episode's command, raw: goal offset in the start heading frame (m, 0 when staying), or [turns, 0, 0]",
            ),
            (
                "base_velocity",
                e.velocity_dim,
                "the measured base linear velocity in the body frame (m/s, raw), as a state estimator reports it",
            ),
        ] {
            if dim > 0 {
                let x = g.input(name, &[batch.clone(), Dim::Fixed(dim)], doc);
                h = g.node("Concat", &[&h, &x], vec![attr_i("axis", 1)]);
            }
        }
        if !e.estimator.is_empty() {
            // The estimator reads the normalised history; its estimate follows the command.
            let v = mlp(&mut g, "est_", &e.estimator, flat);
            h = g.node("Concat", &[&h, &v], vec![attr_i("axis", 1)]);
        }
    }
    let actions = mlp(&mut g, "", &e.layers, h);
    // Eq. (2) with warl's clamps.
    let lam = g.constant("lambda_joint", &[], &[lambda_joint]);
    let one_lo = g.constant("minus_one", &[], &[-1.0]);
    let one_hi = g.constant("one", &[], &[1.0]);
    let range = g.constant("q_range", &[1, nj], &r.q_range);
    let qdef = g.constant("q_def", &[1, nj], &r.q_def);
    let qlo = g.constant("q_lo", &[1, nj], &spec.q_lo);
    let qhi = g.constant("q_hi", &[1, nj], &spec.q_hi);
    let sa = g.node("Mul", &[&actions, &lam], vec![]);
    let ca = g.node("Clip", &[&sa, &one_lo, &one_hi], vec![]);
    let ra = g.node("Mul", &[&ca, &range], vec![]);
    let q = g.node("Add", &[&ra, &qdef], vec![]);
    let q = g.node("Max", &[&q, &qlo], vec![]);
    let q = g.node("Min", &[&q, &qhi], vec![]);
    g.output(
        &actions,
        "actions",
        &[batch.clone(), Dim::Fixed(nj)],
        "mean joint action a, before eq. (2)",
    );
    g.output(
        &q,
        "q_ref",
        &[batch, Dim::Fixed(nj)],
        "joint targets (rad): clamp(q_def + q_range * clip(lambda_joint * a, -1, 1), q_lo, q_hi)",
    );
    g
}

/// Gemm (+ Elu but after the last) nodes of `layers` on `h`, constants named `{prefix}w{i}`.
fn mlp(g: &mut GraphBuilder, prefix: &str, layers: &[DenseLayer], mut h: String) -> String {
    let last = layers.len().saturating_sub(1);
    for (i, l) in layers.iter().enumerate() {
        let w = g.constant(&format!("{prefix}w{i}"), &[l.out_dim, l.in_dim], &l.weight);
        let b = g.constant(&format!("{prefix}b{i}"), &[l.out_dim], &l.bias);
        h = g.node("Gemm", &[&h, &w, &b], vec![attr_i("transB", 1)]);
        if i < last {
            h = g.node("Elu", &[&h], vec![attr_f("alpha", 1.0)]);
        }
    }
    h
}

/// The file's metadata: everything a robot-side runner needs besides the graph.
fn metadata(e: &Exportable, spec: &EnvSpec) -> Result<Vec<(String, String)>> {
    let cfg = &spec.cfg;
    let r = &cfg.robot;
    let nj = r.joints.len();
    let layout: Vec<serde_json::Value> = obs_layout(cfg.task.kind, nj)
        .into_iter()
        .map(|(name, size)| serde_json::json!({"name": name, "size": size}))
        .collect();
    let (prop_dim, _) = warl_sim::task::obs_dims(cfg.task.kind, nj);
    let mut m = vec![
        ("warl.format", FORMAT.to_string()),
        ("warl.version", env!("CARGO_PKG_VERSION").to_string()),
        ("policy", e.kind.to_string()),
        ("robot", r.name.clone()),
        ("task", cfg.task.name.clone()),
        ("iteration", e.iteration.to_string()),
        ("obs_layout", serde_json::to_string(&layout)?),
        ("prop_dim", prop_dim.to_string()),
        ("history", e.history.to_string()),
        ("command_dim", e.command_dim.to_string()),
        ("velocity_dim", e.velocity_dim.to_string()),
        ("joint_names", json(&r.joints)?),
        ("q_def", json(&r.q_def)?),
        ("q_range", json(&r.q_range)?),
        ("q_lo", json(&spec.q_lo)?),
        ("q_hi", json(&spec.q_hi)?),
        ("lambda_joint", cfg.sim.lambda_joint.to_string()),
        (
            "action_to_q_ref",
            "q_ref = clamp(q_def + q_range * clip(lambda_joint * a, -1, 1), q_lo, q_hi)".into(),
        ),
        ("kp", json(&r.kp)?),
        ("kd", json(&r.kd)?),
        ("torque_limits", json(&r.torque_limits)?),
        ("velocity_limits", json(&r.velocity_limits)?),
        (
            "pd_law",
            "tau = clip(kp (q_ref - q) - kd qd, -torque_limits, torque_limits); tau = 0 where \
             |qd| >= velocity_limits and tau qd > 0"
                .into(),
        ),
        ("dt", cfg.sim.dt.to_string()),
        ("decimation", cfg.sim.decimation.to_string()),
        ("policy_dt", cfg.sim.policy_dt().to_string()),
        ("z_star", r.z_star.to_string()),
        ("episode_s", cfg.task.episode_s.to_string()),
        (
            "normalizer",
            "folded in: clip((x - mean) / (sqrt(var) + eps), -clip, clip)".into(),
        ),
    ];
    if e.kind == "student" {
        m.push((
            "history_reset",
            "after a reset every history slot holds the first o_prop".into(),
        ));
        m.push((
            "odometry",
            match e.odometry {
                OdometrySource::Off => "off: `command` is the start's goal offset in the start's heading frame for the whole episode".into(),
                OdometrySource::Measured => "measured: `command` is, at every step, the offset to p* in the body frame that dead reckoning gives: roll and pitch from the projected gravity, yaw integrated from the body rates (yaw += policy_dt (sin roll w_y + cos roll w_z) / max(cos pitch, 0.1)), position p += policy_dt Rz(yaw) Ry(pitch) Rx(roll) v_body with the measured body-frame base velocity, both 0 at the start; command = R^T (goal offset - p) (warl_policy::odometry)".to_string(),
                OdometrySource::Pose => "pose: `command` is, at every step, the measured odometry's offset to p* (see \"measured\") and then the attitude error to q*, upright at the start heading: the rotation vector (axis times angle, shortest arc) of R^T with R = Rz(yaw) Ry(pitch) Rx(roll) from the same integrator (warl_policy::odometry)".to_string(),
            },
        ));
        if let Some(l) = e.estimator.last() {
            m.push((
                "estimator",
                format!(
                    "an MLP from the normalised history to {} entries (the base linear velocity in the body frame, normalised), appended to the policy's input after the command",
                    l.out_dim
                ),
            ));
        }
    }
    Ok(m.into_iter().map(|(k, v)| (k.to_string(), v)).collect())
}

/// JSON of a value, for metadata.
fn json<T: Serialize + ?Sized>(v: &T) -> Result<String> {
    Ok(serde_json::to_string(v)?)
}

/// Random raw inputs with warl's outputs, for another runtime to reproduce.
#[derive(Serialize)]
pub struct Samples {
    pub input_names: Vec<String>,
    /// Per input: `n` rows, flattened.
    pub inputs: Vec<Vec<f32>>,
    pub input_shapes: Vec<Vec<usize>>,
    pub actions: Vec<f32>,
    pub q_ref: Vec<f32>,
    pub n: usize,
    pub num_joints: usize,
}

/// `n` random raw inputs around the normaliser's statistics (out to 3 std, so that some pass
/// the clip), and warl's outputs for them.
pub fn samples(e: &Exportable, spec: &EnvSpec, n: usize, seed: u64) -> Result<Samples> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let st = e.norm.state();
    let mut x = Vec::with_capacity(n * e.history * e.step_dim);
    let mut cmd = Vec::with_capacity(n * e.command_dim);
    let mut vel = Vec::with_capacity(n * e.velocity_dim);
    for _ in 0..n {
        for _ in 0..e.history {
            for k in 0..e.step_dim {
                let u: f64 = rng.random_range(-3.0..3.0);
                x.push((st.mean[k] + u * (st.var[k].sqrt() + st.eps)) as f32);
            }
        }
        for _ in 0..e.command_dim {
            cmd.push(rng.random_range(-2.0f32..2.0));
        }
        for _ in 0..e.velocity_dim {
            vel.push(rng.random_range(-3.0f32..3.0));
        }
    }
    let (hw, c, vd) = (e.history * e.step_dim, e.command_dim, e.velocity_dim);
    let mut rows = Vec::with_capacity(n * e.raw_dim());
    for i in 0..n {
        rows.extend_from_slice(&x[i * hw..(i + 1) * hw]);
        rows.extend_from_slice(&cmd[i * c..(i + 1) * c]);
        rows.extend_from_slice(&vel[i * vd..(i + 1) * vd]);
    }
    let actions = e.forward(&rows, n)?;
    let nj = e.num_joints();
    let mut q_ref = vec![0.0f32; actions.len()];
    for (a, q) in actions.chunks(nj).zip(q_ref.chunks_mut(nj)) {
        spec.joint_targets(a, spec.cfg.sim.lambda_joint, q);
    }
    let (mut names, mut inputs, mut shapes) = (vec![], vec![], vec![]);
    if e.kind == "student" {
        names.push("o_prop_history".to_string());
        shapes.push(vec![n, e.history, e.step_dim]);
    } else {
        names.push("obs".to_string());
        shapes.push(vec![n, e.step_dim]);
    }
    inputs.push(x);
    if e.command_dim > 0 {
        names.push("command".to_string());
        shapes.push(vec![n, e.command_dim]);
        inputs.push(cmd);
    }
    if e.velocity_dim > 0 {
        names.push("base_velocity".to_string());
        shapes.push(vec![n, e.velocity_dim]);
        inputs.push(vel);
    }
    Ok(Samples {
        input_names: names,
        inputs,
        input_shapes: shapes,
        actions,
        q_ref,
        n,
        num_joints: e.num_joints(),
    })
}

/// Creates the parent directory, then writes durably (temporary file, sync, rename).
fn write_file(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(d) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
    }
    warl_durable::write(path, bytes).with_context(|| format!("writing {}", path.display()))
}

pub fn run(a: ExportArgs) -> Result<()> {
    let e = Exportable::load(&a)?;
    let cfg = EnvConfig::load(&e.robot, &e.task)
        .with_context(|| format!("--task {} / --robot {}", e.task, e.robot))?;
    let nj = cfg.robot.joints.len();
    anyhow::ensure!(
        nj == e.num_joints(),
        "--robot {}: {nj} joints, the policy outputs {}",
        e.robot,
        e.num_joints()
    );
    let (prop_dim, priv_dim) = warl_sim::task::obs_dims(cfg.task.kind, nj);
    let want = if e.kind == "student" {
        prop_dim
    } else {
        prop_dim + priv_dim
    };
    anyhow::ensure!(
        e.step_dim == want,
        "--task {}: a step of its observation has {want} values, the policy reads {}",
        e.task,
        e.step_dim
    );
    if e.command_dim > 0 {
        let want = COMMAND_DIM + e.odometry.attitude_dim();
        anyhow::ensure!(
            e.command_dim == want,
            "--checkpoint: a command of {} entries, warl's has {want} with odometry {:?}",
            e.command_dim,
            e.odometry
        );
    }
    if e.velocity_dim > 0 {
        let (_, len) =
            warl_sim::task::obs_segment(cfg.task.kind, nj, warl_sim::task::BASE_VELOCITY)
                .context("--task: its observation has no base velocity for the student's input")?;
        anyhow::ensure!(
            e.velocity_dim == len,
            "--checkpoint: a velocity input of {} entries, the task measures {len}",
            e.velocity_dim
        );
    }
    // The env's own eq. (2) (q_lo/q_hi are the MJCF joint ranges of the built robot).
    let spec = EnvSpec::new(cfg).context("building the robot for q_ref's bounds")?;
    let doc = format!(
        "warl {} of task {} on robot {} (iteration {}). Inputs raw, normaliser folded in; outputs \
         `actions` (before eq. 2) and `q_ref` (joint targets).",
        e.kind, e.task, e.robot, e.iteration
    );
    let bytes =
        build_graph(&e, &spec).finish(env!("CARGO_PKG_VERSION"), &doc, &metadata(&e, &spec)?)?;
    write_file(&a.out, &bytes)?;
    println!(
        "wrote {} ({} bytes): {} of {} on {}, opset {}",
        a.out.display(),
        bytes.len(),
        e.kind,
        e.task,
        e.robot,
        crate::onnx::OPSET
    );
    if let Some(path) = &a.samples_out {
        let s = samples(&e, &spec, a.samples.max(1), a.seed)?;
        write_file(path, serde_json::to_string(&s)?.as_bytes())?;
        println!("wrote {} ({} samples)", path.display(), s.n);
    }
    Ok(())
}
