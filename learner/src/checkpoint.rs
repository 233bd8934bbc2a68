//! Checkpoints of a run directory: `checkpoints/model_<it>.safetensors`,
//! `optimizer_<it>.safetensors`, `checkpoint_<it>.json` and `latest.json`, the record that
//! names the newest. Written durably ([`warl_durable::write`]), so that a kill mid-save leaves
//! the previous checkpoint whole; pruned by a [`Retention`] rule.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use tracing::warn;

use crate::{LearnerError, Ppo, PpoConfig};
use warl_policy::{ActorCritic, ModelDims, ObsNormalizer};

pub(crate) fn io_err(path: &Path, e: impl std::fmt::Display) -> LearnerError {
    LearnerError::InvalidInput(format!("{}: {e}", path.display()))
}

fn write_atomic(path: &Path, bytes: &[u8]) -> crate::Result<()> {
    warl_durable::write(path, bytes).map_err(|e| io_err(path, e))
}

/// Which checkpoints are kept: the newest `keep_last` and every iteration divisible by
/// `keep_every` (0: none of those). Long runs otherwise fill the disk (11 MB a checkpoint of
/// the default WARL network: a 2654-iteration run kept 1.1 GB).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Retention {
    pub keep_last: u64,
    pub keep_every: u64,
}

impl Default for Retention {
    /// Keep everything.
    fn default() -> Self {
        Self {
            keep_last: u64::MAX,
            keep_every: 0,
        }
    }
}

/// The files of the checkpoint at `iteration`: weights, optimiser state, its record.
fn checkpoint_files(iteration: u64) -> [String; 3] {
    [
        format!("model_{iteration:06}.safetensors"),
        format!("optimizer_{iteration:06}.safetensors"),
        format!("checkpoint_{iteration:06}.json"),
    ]
}

/// Deletes the checkpoints of `dir` (a run directory) that `keep` does not retain; the newest
/// is always kept. Returns the iterations removed.
pub fn prune_checkpoints(dir: &Path, keep: Retention) -> crate::Result<Vec<u64>> {
    let ck = dir.join("checkpoints");
    let mut its: Vec<u64> = std::fs::read_dir(&ck)
        .map_err(|e| io_err(&ck, e))?
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            name.strip_prefix("model_")?
                .strip_suffix(".safetensors")?
                .parse()
                .ok()
        })
        .collect();
    its.sort_unstable_by(|a, b| b.cmp(a));
    let mut removed = Vec::new();
    for (rank, &it) in its.iter().enumerate() {
        let kept = (rank as u64) < keep.keep_last.max(1)
            || (keep.keep_every > 0 && it % keep.keep_every == 0);
        if kept {
            continue;
        }
        for name in checkpoint_files(it) {
            let p = ck.join(name);
            match std::fs::remove_file(&p) {
                Ok(()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => return Err(io_err(&p, e)),
            }
        }
        removed.push(it);
    }
    Ok(removed)
}

/// What a checkpoint's `latest.json` records (the tensors live beside it).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CheckpointMeta {
    pub format: u32,
    /// Iterations completed: the next policy version to publish.
    pub iteration: u64,
    pub learning_rate: f32,
    pub seed: u64,
    pub dims: ModelDims,
    pub normalizer: warl_policy::NormalizerState,
    pub weights_file: String,
    pub optimizer_file: String,
    pub wall_time_s: f64,
}

/// Writes weights, optimiser state, `checkpoint_<iteration>.json` and `latest.json`
/// (atomically, so a crash mid-write leaves the previous checkpoint intact).
pub fn save_checkpoint(
    dir: &Path,
    ppo: &Ppo,
    norm: &ObsNormalizer,
    iteration: u64,
    seed: u64,
    wall: f64,
) -> crate::Result<PathBuf> {
    let ck = dir.join("checkpoints");
    std::fs::create_dir_all(&ck).map_err(|e| io_err(&ck, e))?;
    let [weights_file, optimizer_file, record_file] = checkpoint_files(iteration);
    write_atomic(
        &ck.join(&weights_file),
        &ppo.model().to_safetensors_bytes()?,
    )?;
    write_atomic(&ck.join(&optimizer_file), &ppo.optimizer_state_bytes()?)?;
    let meta = CheckpointMeta {
        format: 1,
        iteration,
        learning_rate: ppo.learning_rate(),
        seed,
        dims: ppo.model().dims(),
        normalizer: norm.state().clone(),
        weights_file,
        optimizer_file,
        wall_time_s: wall,
    };
    let json =
        serde_json::to_vec_pretty(&meta).map_err(|e| LearnerError::InvalidInput(e.to_string()))?;
    // The same record under the iteration's name, so that any checkpoint (not only the
    // latest) can be evaluated with its own observation normaliser: `warl eval
    // --checkpoint runs/R/checkpoints/checkpoint_000100.json`.
    write_atomic(&ck.join(record_file), &json)?;
    let latest = ck.join("latest.json");
    write_atomic(&latest, &json)?;
    Ok(latest)
}

/// Loads `checkpoints/latest.json` of a run directory; with `optimizer` false, Adam starts
/// afresh instead of from the checkpoint's optimizer file (which need not exist then).
pub fn load_checkpoint(
    dir: &Path,
    ppo_cfg: PpoConfig,
    optimizer: bool,
) -> crate::Result<(Ppo, ObsNormalizer, CheckpointMeta)> {
    let ck = dir.join("checkpoints");
    let latest = ck.join("latest.json");
    let text = std::fs::read(&latest).map_err(|e| io_err(&latest, e))?;
    let meta: CheckpointMeta = serde_json::from_slice(&text).map_err(|e| io_err(&latest, e))?;
    let wpath = ck.join(&meta.weights_file);
    let weights = std::fs::read(&wpath).map_err(|e| io_err(&wpath, e))?;
    let model = ActorCritic::from_safetensors_bytes(&weights)?;
    if model.dims() != meta.dims {
        return Err(LearnerError::InvalidInput(format!(
            "{}: dims disagree with latest.json",
            wpath.display()
        )));
    }
    let mut ppo = Ppo::new(model, ppo_cfg)?;
    if optimizer {
        let opath = ck.join(&meta.optimizer_file);
        let opt = std::fs::read(&opath).map_err(|e| io_err(&opath, e))?;
        ppo.load_optimizer_state(&opt)?;
    }
    ppo.set_learning_rate(meta.learning_rate)?;
    let norm = ObsNormalizer::from_state(meta.normalizer.clone())?;
    if norm.dim() != meta.dims.obs_dim {
        return Err(LearnerError::Checkpoint(format!(
            "{}: `normalizer` has {} dims, `dims.obs_dim` is {}",
            latest.display(),
            norm.dim(),
            meta.dims.obs_dim
        )));
    }
    Ok((ppo, norm, meta))
}

/// Saves the learner's checkpoint, then drops those the run's retention does not keep (a
/// failed prune is logged: it must not stop training).
pub fn save_and_prune(
    dir: &Path,
    keep: Retention,
    ppo: &Ppo,
    norm: &ObsNormalizer,
    iteration: u64,
    seed: u64,
    wall: f64,
) -> crate::Result<()> {
    save_checkpoint(dir, ppo, norm, iteration, seed, wall)?;
    if let Err(e) = prune_checkpoints(dir, keep) {
        warn!(error = %e, "old checkpoints not pruned");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pruning_keeps_the_newest_and_every_nth_checkpoint() {
        let dir = tempfile::tempdir().unwrap();
        let ck = dir.path().join("checkpoints");
        std::fs::create_dir_all(&ck).unwrap();
        for it in (25..=300).step_by(25) {
            for name in checkpoint_files(it) {
                std::fs::write(ck.join(name), b"x").unwrap();
            }
        }
        std::fs::write(ck.join("latest.json"), b"{}").unwrap();
        let keep = Retention {
            keep_last: 3,
            keep_every: 100,
        };
        let mut removed = prune_checkpoints(dir.path(), keep).unwrap();
        removed.sort_unstable();
        assert_eq!(removed, vec![25, 50, 75, 125, 150, 175, 225]);
        for it in [100u64, 200, 250, 275, 300] {
            for name in checkpoint_files(it) {
                assert!(ck.join(&name).exists(), "{name} was removed");
            }
        }
        assert!(!ck.join("model_000225.safetensors").exists());
        assert!(ck.join("latest.json").exists());
        // Keeping everything removes nothing.
        assert!(prune_checkpoints(dir.path(), Retention::default())
            .unwrap()
            .is_empty());
    }

    /// results/ keeps weights only: a resume needs the optimizer file unless told to start
    /// Adam afresh, and then loads the same weights.
    #[test]
    fn a_checkpoint_without_its_optimizer_loads_only_with_a_fresh_adam() {
        let cfg = warl_policy::PolicyConfig {
            actor_hidden: vec![8],
            critic_hidden: vec![8],
            init_noise_std: 1.0,
            max_noise_std: None,
        };
        let model = ActorCritic::new(5, 2, 7, 5, &cfg, 3).unwrap();
        let ppo = Ppo::new(model, PpoConfig::default()).unwrap();
        let dir = tempfile::tempdir().unwrap();
        save_checkpoint(dir.path(), &ppo, &ObsNormalizer::new(5), 40, 1, 2.0).unwrap();
        let [_, optimizer, _] = checkpoint_files(40);
        std::fs::remove_file(dir.path().join("checkpoints").join(&optimizer)).unwrap();
        let Err(err) = load_checkpoint(dir.path(), PpoConfig::default(), true) else {
            panic!("loaded without its optimizer file");
        };
        assert!(err.to_string().contains(&optimizer), "{err}");
        let (loaded, _, meta) = load_checkpoint(dir.path(), PpoConfig::default(), false).unwrap();
        assert_eq!(meta.iteration, 40);
        // The same weights: the same actions (the file's header order is a HashMap's).
        let obs: Vec<f32> = (0..15).map(|i| (i as f32 * 0.37).sin()).collect();
        assert_eq!(
            loaded.model().act_deterministic(&obs, 3).unwrap().0,
            ppo.model().act_deterministic(&obs, 3).unwrap().0
        );
    }
}
