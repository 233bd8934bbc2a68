//! Reading what `warl train` and `warl distill` saved: a run's policy checkpoint, a student,
//! and the task and physics a run recorded. `eval`, `distill`, `export` and `render` all
//! load through here.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use warl_learner::checkpoint::CheckpointMeta;
use warl_learner::DistillConfig;
use warl_policy::{ActorCritic, NormalizerState, ObsNormalizer, Student, StudentDims};
use warl_sim::Randomization;

/// A checkpoint file, or the `latest.json` of a checkpoints/ directory or of a run directory.
pub fn locate(p: &Path) -> PathBuf {
    if p.is_file() {
        p.to_path_buf()
    } else if p.join("latest.json").exists() {
        p.join("latest.json")
    } else {
        p.join("checkpoints").join("latest.json")
    }
}

/// A `warl train` checkpoint's policy; `flag` names the command-line option that gave
/// `p` (`--checkpoint`, `--teacher`), so that errors point at what the user typed.
pub fn policy(p: &Path, flag: &str) -> Result<(ActorCritic, ObsNormalizer, CheckpointMeta)> {
    if !p.exists() {
        // Say what was asked for, not the `checkpoints/latest.json` guess below it (older
        // checkpoints are pruned: `[run] keep_checkpoints`).
        anyhow::bail!(
            "{flag}: {} does not exist (a run directory, its checkpoints/ directory, or a checkpoint .json)",
            p.display()
        );
    }
    let latest = locate(p);
    anyhow::ensure!(
        latest.exists(),
        "{flag}: {} holds no checkpoint (latest.json or checkpoints/latest.json) and no student (student.json)",
        p.display()
    );
    let meta: CheckpointMeta = serde_json::from_slice(
        &std::fs::read(&latest).with_context(|| format!("{flag}: reading {}", latest.display()))?,
    )
    .with_context(|| format!("{flag}: {} is not a warl checkpoint", latest.display()))?;
    let dir = latest.parent().unwrap_or(Path::new("."));
    let wpath = dir.join(&meta.weights_file);
    let model = ActorCritic::from_safetensors_bytes(
        &std::fs::read(&wpath).with_context(|| format!("{flag}: reading {}", wpath.display()))?,
    )
    .with_context(|| format!("{flag}: loading {}", wpath.display()))?;
    let norm = ObsNormalizer::from_state(meta.normalizer.clone())
        .with_context(|| format!("{flag}: {}: `normalizer`", latest.display()))?;
    anyhow::ensure!(
        norm.dim() == model.dims().obs_dim,
        "{flag}: {}: `normalizer` has {} dims, the policy reads {}",
        latest.display(),
        norm.dim(),
        model.dims().obs_dim
    );
    Ok((model, norm, meta))
}

/// The run directory whose physics `checkpoint` was trained in: a run's own, or a student's
/// teacher's (student.json `teacher`).
pub fn trained_in(checkpoint: &Path) -> PathBuf {
    if is_student(checkpoint) {
        if let Ok(meta) = student_meta(checkpoint) {
            return meta.teacher;
        }
    }
    let latest = locate(checkpoint);
    latest
        .parent()
        .and_then(|d| d.parent())
        .unwrap_or(Path::new("."))
        .to_path_buf()
}

/// The rapier solver iterations `checkpoint` (a run or a student) was trained with: a
/// student's own record, else its teacher's (or the run's) run.json; `None` without either.
pub fn trained_solver_iterations(checkpoint: &Path) -> Result<Option<usize>> {
    if is_student(checkpoint) {
        if let Some(n) = student_meta(checkpoint)
            .ok()
            .and_then(|m| m.solver_iterations)
        {
            return Ok(Some(n));
        }
    }
    crate::physics::recorded_solver_iterations(&trained_in(checkpoint))
}

/// `student.json`: what `warl eval --checkpoint` needs besides the weights.
#[derive(Debug, Serialize, Deserialize)]
pub struct StudentMeta {
    pub format: String,
    pub dims: StudentDims,
    /// The teacher's observation normaliser cut to the o_prop dims.
    pub normalizer: NormalizerState,
    pub weights_file: String,
    pub teacher: PathBuf,
    pub teacher_iteration: u64,
    pub iterations: u64,
    pub config: DistillConfig,
    /// The physics randomisation it was distilled under (absent: none).
    #[serde(default, skip_serializing_if = "Randomization::is_off")]
    pub randomization: Randomization,
    /// rapier solver iterations it was distilled at (absent in older students, which were
    /// always distilled at their teacher's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub solver_iterations: Option<usize>,
    pub task: String,
    pub robot: String,
}

pub use warl_policy::student::FORMAT as STUDENT_FORMAT;

fn student_json(p: &Path) -> PathBuf {
    if p.is_dir() {
        p.join("student.json")
    } else {
        p.to_path_buf()
    }
}

/// A student's student.json alone (no weights read): what it was distilled from and with.
pub fn student_meta(p: &Path) -> Result<StudentMeta> {
    let json = student_json(p);
    let meta: StudentMeta = serde_json::from_slice(
        &std::fs::read(&json).with_context(|| format!("reading {}", json.display()))?,
    )
    .with_context(|| format!("{} is not a warl student", json.display()))?;
    anyhow::ensure!(
        meta.format == STUDENT_FORMAT,
        "{}: format `{}`, expected `{STUDENT_FORMAT}`",
        json.display(),
        meta.format
    );
    Ok(meta)
}

/// A student saved by `warl distill`, from its directory or its student.json.
pub fn student(p: &Path) -> Result<(Student, ObsNormalizer, StudentMeta)> {
    let json = student_json(p);
    let meta = student_meta(p)?;
    let dir = json.parent().unwrap_or(Path::new("."));
    let w = dir.join(&meta.weights_file);
    let student = Student::from_safetensors_bytes(
        &std::fs::read(&w).with_context(|| format!("reading {}", w.display()))?,
    )
    .with_context(|| format!("loading {}", w.display()))?;
    anyhow::ensure!(
        student.dims() == meta.dims,
        "{}: dims {:?} disagree with the weights' {:?}",
        json.display(),
        meta.dims,
        student.dims()
    );
    let norm = ObsNormalizer::from_state(meta.normalizer.clone())
        .with_context(|| format!("{}: normalizer", json.display()))?;
    anyhow::ensure!(
        norm.dim() == meta.dims.prop_dim,
        "{}: normalizer has {} dims, o_prop {}",
        json.display(),
        norm.dim(),
        meta.dims.prop_dim
    );
    Ok((student, norm, meta))
}

/// Whether `p` names a student (its directory holds student.json, or it is one).
pub fn is_student(p: &Path) -> bool {
    p.join("student.json").exists() || p.file_name().is_some_and(|f| f == "student.json")
}

/// Task and robot: the flags where given, else what the run.json next to `path` (a run
/// directory, its checkpoints/ directory, or a checkpoint file in it) recorded.
pub fn recorded_task(
    path: &Path,
    task: &Option<String>,
    robot: &Option<String>,
) -> Result<(String, String)> {
    let run_json = [path.join("run.json"), path.join("../run.json")]
        .into_iter()
        .chain(path.parent().map(|p| p.join("../run.json")))
        .chain(path.parent().map(|p| p.join("run.json")))
        .find(|p| p.is_file());
    let recorded: Option<serde_json::Value> = run_json
        .as_ref()
        .and_then(|p| std::fs::read(p).ok())
        .and_then(|b| serde_json::from_slice(&b).ok());
    let field = |flag: &Option<String>, key: &str| -> Result<String> {
        if let Some(v) = flag {
            return Ok(v.clone());
        }
        recorded
            .as_ref()
            .and_then(|r| r[key].as_str().map(str::to_string))
            .with_context(|| {
                format!("--{key}: not given, and the run's run.json does not name one")
            })
    };
    Ok((field(task, "task")?, field(robot, "robot")?))
}
