//! metrics.jsonl, the run's one line per iteration: [`IterationMetrics`], built from what an
//! iteration measured, written by [`MetricsLog`] (with its TensorBoard mirror), and opened for
//! appending after a crash.
//!
//! Two things a killed learner leaves behind are repaired before anything is appended:
//! - a torn last line (killed mid-write): it is ended, so that the next lines stay readable;
//! - lines of iterations after the checkpoint it resumes from (killed between checkpoints):
//!   those updates were lost with the process and are done again, so their lines would be
//!   duplicates with other numbers. They move to `metrics.superseded.jsonl` (kept, not
//!   deleted: they still say what happened), and metrics.jsonl is rewritten durably.
//!
//! After the repair every iteration has exactly one line, in strictly increasing order.
//!
//! A finished run kept in `results/` may hold its record gzipped ([`ARCHIVED_FILE`], a tenth
//! of the size): [`read_text`] reads either, and [`open`] unpacks the archive before a resumed
//! run appends to it.

use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use tracing::warn;
use warl_proto::{CurriculumState, LearnerStats, Phase, RolloutBatch};

use crate::checkpoint::io_err;
use crate::gather::Gathered;
use crate::tensorboard::EventWriter;
use crate::UpdateStats;

/// One line of `metrics.jsonl`.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct IterationMetrics {
    pub iteration: u64,
    pub env_steps: u64,
    pub episodes: u64,
    pub mean_reward: f32,
    /// Mean return of the `episodes` that ended this iteration; null when none did.
    pub mean_episode_return: Option<f32>,
    /// Over the `episodes` that ended this iteration; null when none did (the first iterations
    /// of a run or a resume, while the actors' burn-in reports nothing). Older records
    /// hold 0 there: [`IterationMetrics::normalize_legacy`] reads them as null.
    pub success_rate: Option<f32>,
    pub alpha: f32,
    pub phase: String,
    pub cycle: u32,
    pub zeta: f32,
    /// Scale of the replayed W_saved (adaptation phase only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub replay_scale: Option<f32>,
    /// The frozen pi_w's share of the replay (`replay_feedback`; adaptation with it only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub replay_feedback: Option<f32>,
    pub wrench_active: bool,
    pub policy_loss: f32,
    pub value_loss: f32,
    pub entropy: f32,
    pub kl: f32,
    pub learning_rate: f32,
    pub grad_norm: f32,
    pub collect_time_s: f64,
    pub learn_time_s: f64,
    pub collect_steps_per_s: f64,
    pub learn_steps_per_s: f64,
    pub policy_lag_max: u64,
    pub dropped_batches: u64,
    pub rejected_messages: u64,
    pub non_finite_resets: u64,
    pub actors: Vec<String>,
    /// Actors whose batches are being dropped ([`crate::quarantine`]); absent in older files.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub quarantined_actors: Vec<String>,
    /// Per-term reward, mean per env step (names from Tables II-III).
    pub reward_terms: BTreeMap<String, f32>,
    pub wall_time_s: f64,
    /// Where the iteration's time went (absent in metrics written before it existed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub timing: Option<IterationTiming>,
}

/// Where one iteration's time went, in seconds (`metrics.jsonl` `timing`).
///
/// `collect_time_s` = `first_batch_s` + `slowest_actor_s`; `learn_time_s` is `storage_s` +
/// the update's four parts + `normalizer_s`; `iteration_s` adds `publish_s` and the metrics,
/// telemetry and checkpoint writes.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct IterationTiming {
    /// The whole iteration, publish to publish.
    pub iteration_s: f64,
    /// Serialising the weights and publishing them.
    pub publish_s: f64,
    /// Published -> the version's first rollout batch in.
    pub first_batch_s: f64,
    /// First batch -> the last live actor's batch in (waiting for the slowest actor).
    pub slowest_actor_s: f64,
    /// Copying and decoding the batches (inside the collect time).
    pub decode_s: f64,
    /// Building the time-major storage and normalising its observations.
    pub storage_s: f64,
    /// [`crate::UpdateTimes`]: GAE, gathering, forward/backward, optimiser.
    pub update: crate::UpdateTimes,
    /// Updating the observation normaliser.
    pub normalizer_s: f64,
    /// Threads the minibatch rows were split over.
    pub learn_threads: usize,
    /// The actors' own account ([`warl_proto::CollectTimes`]), mean over this iteration's
    /// batches.
    pub actor: warl_proto::CollectTimes,
}

/// What one iteration measured besides the batches ([`IterationMetrics::new`]).
pub struct Measured<'a> {
    pub version: u64,
    pub gathered: &'a Gathered,
    pub env_steps: u64,
    pub stats: &'a UpdateStats,
    /// The curriculum's last published state (None before the first).
    pub curriculum: Option<&'a CurriculumState>,
    /// 0 for a joint-only run (its alpha is 0 without a curriculum).
    pub wrench_dim: usize,
    pub learn_time_s: f64,
    pub dropped: u64,
    pub rejected: u64,
    pub quarantined: Vec<String>,
    pub wall_time_s: f64,
    pub timing: IterationTiming,
}

impl IterationMetrics {
    /// Sums the batches' rewards, episodes and reward terms, and labels them with the
    /// curriculum's state.
    pub fn new(x: Measured<'_>) -> Self {
        let batches = &x.gathered.batches;
        let env_steps = x.env_steps;
        let mut terms: BTreeMap<String, f32> = BTreeMap::new();
        let (mut rew, mut eps, mut succ, mut ret, mut nonfinite) =
            (0.0f64, 0u64, 0u64, 0.0f64, 0u64);
        for b in batches {
            rew += b.rewards.iter().map(|x| *x as f64).sum::<f64>();
            for (k, v) in &b.reward_terms {
                *terms.entry(k.clone()).or_default() += *v / env_steps as f32;
            }
            for e in &b.episodes {
                eps += 1;
                succ += e.success as u64;
                ret += e.ret as f64;
            }
            nonfinite += b.non_finite_resets as u64;
        }
        let cs = x.curriculum;
        let collect_time = x.gathered.collect_time_s;
        Self {
            iteration: x.version,
            env_steps,
            episodes: eps,
            mean_reward: (rew / env_steps as f64) as f32,
            mean_episode_return: (eps > 0).then(|| (ret / eps as f64) as f32),
            success_rate: (eps > 0).then(|| succ as f32 / eps as f32),
            alpha: cs.map_or(if x.wrench_dim > 0 { 1.0 } else { 0.0 }, |c| c.alpha),
            phase: cs.map_or(Phase::JointWrench, |c| c.phase).as_str().into(),
            cycle: cs.map_or(0, |c| c.cycle),
            zeta: cs.map_or(0.0, |c| c.zeta),
            replay_scale: cs
                .filter(|c| c.phase == Phase::Adaptation)
                .map(|c| c.replay_scale),
            replay_feedback: cs
                .filter(|c| c.phase == Phase::Adaptation && c.replay_feedback > 0.0)
                .map(|c| c.replay_feedback),
            wrench_active: batches[0].wrench_active,
            policy_loss: x.stats.policy_loss,
            value_loss: x.stats.value_loss,
            entropy: x.stats.entropy,
            kl: x.stats.kl,
            learning_rate: x.stats.learning_rate,
            grad_norm: x.stats.grad_norm,
            collect_time_s: collect_time,
            learn_time_s: x.learn_time_s,
            collect_steps_per_s: env_steps as f64 / collect_time.max(1e-9),
            learn_steps_per_s: env_steps as f64 / x.learn_time_s.max(1e-9),
            policy_lag_max: x.gathered.lag_max,
            dropped_batches: x.dropped,
            rejected_messages: x.rejected,
            non_finite_resets: nonfinite,
            actors: batches.iter().map(|b| b.actor_id.clone()).collect(),
            quarantined_actors: x.quarantined,
            reward_terms: terms,
            wall_time_s: x.wall_time_s,
            timing: Some(x.timing),
        }
    }

    /// The iteration's successful episodes, `success_rate x episodes` (0 when none ended):
    /// what an episode-weighted success rate over several iterations sums.
    pub fn successes(&self) -> f64 {
        self.success_rate
            .map_or(0.0, |r| r as f64 * self.episodes as f64)
    }

    /// Records from before these fields were optional hold 0 as the success rate and mean
    /// return of an iteration in which no episode ended; this reads them as null, as newer
    /// records write them.
    pub fn normalize_legacy(&mut self) {
        if self.episodes == 0 {
            self.success_rate = None;
            self.mean_episode_return = None;
        }
    }

    /// The telemetry message of this iteration (`warl/<run>/learner/stats`).
    pub fn learner_stats(&self, run: &str, phase: Phase, live_actors: Vec<String>) -> LearnerStats {
        LearnerStats {
            run: run.to_string(),
            iteration: self.iteration,
            policy_version: self.iteration,
            mean_reward: self.mean_reward,
            episodes: self.episodes,
            success_rate: self.success_rate,
            alpha: self.alpha,
            phase,
            policy_loss: self.policy_loss,
            value_loss: self.value_loss,
            entropy: self.entropy,
            kl: self.kl,
            learning_rate: self.learning_rate,
            collect_steps_per_s: self.collect_steps_per_s,
            learn_time_s: self.learn_time_s,
            collect_time_s: self.collect_time_s,
            policy_lag_max: self.policy_lag_max,
            dropped_batches: self.dropped_batches,
            rejected_messages: self.rejected_messages,
            live_actors,
            quarantined_actors: self.quarantined_actors.clone(),
            reward_terms: self.reward_terms.clone(),
        }
    }
}

/// Field-wise mean of the batches' [`warl_proto::CollectTimes`].
pub(crate) fn mean_times(batches: &[RolloutBatch]) -> warl_proto::CollectTimes {
    let n = batches.len().max(1) as f32;
    let mut m = warl_proto::CollectTimes::default();
    for t in batches.iter().map(|b| &b.times) {
        m.policy_wait_s += t.policy_wait_s / n;
        m.policy_load_s += t.policy_load_s / n;
        m.curriculum_wait_s += t.curriculum_wait_s / n;
        m.env_step_s += t.env_step_s / n;
        m.physics_s += t.physics_s / n;
        m.task_s += t.task_s / n;
        m.policy_forward_s += t.policy_forward_s / n;
        m.collect_s += t.collect_s / n;
        m.publish_prev_s += t.publish_prev_s / n;
    }
    m
}

/// The run's metrics sinks: `metrics.jsonl` (the record) and its TensorBoard mirror (a
/// failure to write the mirror is logged, never fatal).
pub struct MetricsLog {
    path: PathBuf,
    file: File,
    tensorboard: Option<EventWriter>,
}

impl MetricsLog {
    /// Opens `run_dir/metrics.jsonl` ([`open`]: repaired after a crash) and a new event file.
    pub fn open(run_dir: &Path, resumed: Option<u64>) -> crate::Result<Self> {
        let path = run_dir.join(METRICS_FILE);
        let file = open(run_dir, resumed).map_err(|e| io_err(&path, e))?;
        let tensorboard = match EventWriter::create(run_dir) {
            Ok(w) => Some(w),
            Err(e) => {
                warn!(dir = %run_dir.display(), error = %e, "no TensorBoard event file");
                None
            }
        };
        Ok(Self {
            path,
            file,
            tensorboard,
        })
    }

    /// Appends one line (one `write_all` of the whole line, usually one write(2); a line a kill
    /// still tears is ended by the next [`open`] and skipped by `warl plot`).
    pub fn write(&mut self, m: &IterationMetrics) -> crate::Result<()> {
        let line = serde_json::to_string(m)?;
        self.file
            .write_all(format!("{line}\n").as_bytes())
            .map_err(|e| io_err(&self.path, e))?;
        if let Some(w) = self.tensorboard.as_mut() {
            if let Err(e) = w.write_iteration(m) {
                warn!(path = %w.path().display(), error = %e, "TensorBoard writes stopped");
                self.tensorboard = None;
            }
        }
        Ok(())
    }
}

/// The run's record, one JSON line per iteration.
pub const METRICS_FILE: &str = "metrics.jsonl";
/// The record of a finished run, archived (`gzip -9 metrics.jsonl`).
pub const ARCHIVED_FILE: &str = "metrics.jsonl.gz";

/// Whether `run_dir` holds a record, plain or archived.
pub fn has_record(run_dir: &Path) -> bool {
    run_dir.join(METRICS_FILE).exists() || run_dir.join(ARCHIVED_FILE).exists()
}

/// The text of `run_dir`'s record and the file it came from: [`METRICS_FILE`], or else
/// [`ARCHIVED_FILE`] unpacked. A missing record is `NotFound` naming the plain file.
pub fn read_text(run_dir: &Path) -> std::io::Result<(PathBuf, String)> {
    let plain = run_dir.join(METRICS_FILE);
    match std::fs::read_to_string(&plain) {
        Ok(t) => Ok((plain, t)),
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(e),
        Err(e) => {
            let gz = run_dir.join(ARCHIVED_FILE);
            if !gz.exists() {
                return Err(e);
            }
            let mut text = String::new();
            flate2::read::GzDecoder::new(File::open(&gz)?)
                .read_to_string(&mut text)
                .map_err(|e| std::io::Error::new(e.kind(), format!("{}: {e}", gz.display())))?;
            Ok((gz, text))
        }
    }
}

/// A resumed run appends to the plain record: an archive without one is unpacked into it
/// (durably) and then removed.
fn unarchive(run_dir: &Path) -> std::io::Result<()> {
    let (plain, gz) = (run_dir.join(METRICS_FILE), run_dir.join(ARCHIVED_FILE));
    if plain.exists() || !gz.exists() {
        return Ok(());
    }
    let (_, text) = read_text(run_dir)?;
    warl_durable::write(&plain, text.as_bytes())?;
    std::fs::remove_file(&gz)?;
    warn!(from = %gz.display(), to = %plain.display(), "archived record unpacked to append to it");
    Ok(())
}

/// Where [`open`] moves the lines of iterations the resumed checkpoint does not contain.
pub const SUPERSEDED_FILE: &str = "metrics.superseded.jsonl";

/// The `iteration` of a metrics line, if it parses (a torn or foreign line does not).
fn line_iteration(line: &str) -> Option<u64> {
    serde_json::from_str::<serde_json::Value>(line)
        .ok()?
        .get("iteration")?
        .as_u64()
}

/// Opens `run_dir/metrics.jsonl` for appending, after the repairs above. `resumed` is the
/// checkpoint's iteration count (lines `0..resumed` stay), or None for a fresh run.
pub fn open(run_dir: &Path, resumed: Option<u64>) -> std::io::Result<File> {
    unarchive(run_dir)?;
    let path = run_dir.join(METRICS_FILE);
    if let Some(done) = resumed {
        drop_after(run_dir, &path, done)?;
    }
    let mut file = OpenOptions::new().create(true).append(true).open(&path)?;
    let mut f = File::open(&path)?;
    let len = f.seek(SeekFrom::End(0))?;
    let mut last = [b'\n'];
    if len > 0 {
        f.seek(SeekFrom::End(-1))?;
        f.read_exact(&mut last)?;
    }
    if last[0] != b'\n' {
        warn!(path = %path.display(), "metrics.jsonl ended mid-line: line ended");
        file.write_all(b"\n")?;
    }
    Ok(file)
}

/// Moves the lines of iterations >= `done` (and torn lines after them) to
/// [`SUPERSEDED_FILE`]; a file without such lines is left untouched.
fn drop_after(run_dir: &Path, path: &Path, done: u64) -> std::io::Result<()> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(e),
    };
    // The first line of an iteration the checkpoint does not hold: it and all after it go.
    let mut offset = 0usize;
    let mut cut = None;
    for line in text.split_inclusive('\n') {
        if line_iteration(line.trim()).is_some_and(|i| i >= done) {
            cut = Some(offset);
            break;
        }
        offset += line.len();
    }
    let Some(cut) = cut else { return Ok(()) };
    let (keep, superseded) = text.split_at(cut);
    let moved = superseded.lines().filter(|l| !l.trim().is_empty()).count();
    let side = run_dir.join(SUPERSEDED_FILE);
    let mut s = OpenOptions::new().create(true).append(true).open(&side)?;
    s.write_all(superseded.as_bytes())?;
    if !superseded.ends_with('\n') {
        s.write_all(b"\n")?;
    }
    s.sync_all()?;
    warl_durable::write(path, keep.as_bytes())?;
    warn!(
        lines = moved,
        resumed_at = done,
        to = %side.display(),
        "metrics.jsonl: lines of iterations after the checkpoint (lost with the killed learner, done again now) moved aside"
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lines(iters: &[u64]) -> String {
        iters
            .iter()
            .map(|i| format!("{{\"iteration\":{i},\"mean_reward\":0.5}}\n"))
            .collect()
    }

    fn iterations(text: &str) -> Vec<u64> {
        text.lines().filter_map(line_iteration).collect()
    }

    #[test]
    fn resume_moves_the_lines_after_the_checkpoint_aside_and_ends_a_torn_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("metrics.jsonl");
        // Killed at iteration 7 mid-line, last checkpoint after 5 iterations (0..5).
        std::fs::write(
            &path,
            lines(&[0, 1, 2, 3, 4, 5, 6]) + "{\"iteration\":7,\"me",
        )
        .unwrap();
        let mut f = open(dir.path(), Some(5)).unwrap();
        f.write_all(lines(&[5]).as_bytes()).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(iterations(&text), [0, 1, 2, 3, 4, 5]);
        assert!(text.ends_with('\n'));
        let side = std::fs::read_to_string(dir.path().join(SUPERSEDED_FILE)).unwrap();
        assert_eq!(iterations(&side), [5, 6], "{side}");
        assert!(
            side.contains("{\"iteration\":7,\"me\n"),
            "the torn line is kept"
        );
    }

    #[test]
    fn a_file_up_to_the_checkpoint_or_a_fresh_run_is_only_line_ended() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("metrics.jsonl");
        std::fs::write(&path, lines(&[0, 1, 2])).unwrap();
        drop(open(dir.path(), Some(3)).unwrap());
        assert_eq!(std::fs::read_to_string(&path).unwrap(), lines(&[0, 1, 2]));
        assert!(!dir.path().join(SUPERSEDED_FILE).exists());
        std::fs::write(&path, lines(&[0, 1]) + "{\"iter").unwrap();
        drop(open(dir.path(), None).unwrap());
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(
            text,
            lines(&[0, 1]) + "{\"iter\n",
            "a fresh run keeps every line"
        );
        let empty = tempfile::tempdir().unwrap();
        drop(open(empty.path(), Some(4)).unwrap());
        assert_eq!(
            std::fs::read_to_string(empty.path().join("metrics.jsonl")).unwrap(),
            ""
        );
    }

    #[test]
    fn an_archived_record_reads_and_is_unpacked_for_a_resumed_run() {
        let dir = tempfile::tempdir().unwrap();
        let gz = dir.path().join(ARCHIVED_FILE);
        let mut enc =
            flate2::write::GzEncoder::new(File::create(&gz).unwrap(), flate2::Compression::best());
        enc.write_all(lines(&[0, 1, 2, 3]).as_bytes()).unwrap();
        enc.finish().unwrap();
        assert!(has_record(dir.path()));
        let (from, text) = read_text(dir.path()).unwrap();
        assert_eq!((from, iterations(&text)), (gz.clone(), vec![0, 1, 2, 3]));

        // Resumed from the checkpoint after 3 iterations: unpacked, then repaired as usual.
        let mut f = open(dir.path(), Some(3)).unwrap();
        f.write_all(lines(&[3]).as_bytes()).unwrap();
        assert!(!gz.exists(), "the archive is replaced by the plain record");
        let (from, text) = read_text(dir.path()).unwrap();
        assert_eq!(from, dir.path().join(METRICS_FILE));
        assert_eq!(iterations(&text), [0, 1, 2, 3]);

        // A broken archive is an error naming it, not an empty record.
        let bad = tempfile::tempdir().unwrap();
        std::fs::write(bad.path().join(ARCHIVED_FILE), b"not gzip").unwrap();
        let e = read_text(bad.path()).unwrap_err().to_string();
        assert!(e.contains(ARCHIVED_FILE), "{e}");
        let none = tempfile::tempdir().unwrap();
        assert_eq!(
            read_text(none.path()).unwrap_err().kind(),
            std::io::ErrorKind::NotFound
        );
    }
}
