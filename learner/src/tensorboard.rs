//! TensorBoard event files for the per-iteration metrics, so `tensorboard --logdir runs/`
//! shows a warl run the way it shows an rsl_rl one (same tag families: `Train/`, `Loss/`,
//! `Policy/`, `Perf/`, `Episode/`, plus `Curriculum/` for WARL's alpha and zeta).
//!
//! Why hand-written: no maintained Rust crate writes event files (`tensorboard-rs` was last
//! released in 2020 and pulls in a protobuf toolchain). The format is small: a file of
//! TFRecords, each `u64 length | u32 masked-crc32c(length) | data | u32 masked-crc32c(data)`,
//! whose data is a serialized `tensorflow.Event` protobuf. Only the fields needed for
//! scalars are written: `Event { wall_time = 1 (double), step = 2 (int64),
//! file_version = 3 (string), summary = 5 (Summary) }`, `Summary { value = 1 (repeated
//! Value) }`, `Value { tag = 1 (string), simple_value = 2 (float) }`.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use crate::metrics::IterationMetrics;

/// CRC-32C (Castagnoli, reflected polynomial 0x82F63B78), as TFRecord uses.
pub fn crc32c(data: &[u8]) -> u32 {
    const TABLE: [u32; 256] = {
        let mut t = [0u32; 256];
        let mut i = 0;
        while i < 256 {
            let mut c = i as u32;
            let mut k = 0;
            while k < 8 {
                c = if c & 1 != 0 {
                    0x82F6_3B78 ^ (c >> 1)
                } else {
                    c >> 1
                };
                k += 1;
            }
            t[i] = c;
            i += 1;
        }
        t
    };
    let mut crc = !0u32;
    for &b in data {
        crc = TABLE[((crc ^ u32::from(b)) & 0xff) as usize] ^ (crc >> 8);
    }
    !crc
}

/// TFRecord's masked CRC (guards against CRCs of data that itself holds CRCs).
pub fn masked_crc(data: &[u8]) -> u32 {
    let c = crc32c(data);
    (c.rotate_right(15)).wrapping_add(0xa282_ead8)
}

fn varint(mut v: u64, out: &mut Vec<u8>) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn key(field: u32, wire: u32, out: &mut Vec<u8>) {
    varint(u64::from(field << 3 | wire), out);
}

fn bytes_field(field: u32, data: &[u8], out: &mut Vec<u8>) {
    key(field, 2, out);
    varint(data.len() as u64, out);
    out.extend_from_slice(data);
}

/// A serialized `Event` with `wall_time`, `step` and either a file version or scalars.
pub fn encode_event(
    wall_time: f64,
    step: i64,
    file_version: Option<&str>,
    scalars: &[(String, f32)],
) -> Vec<u8> {
    let mut e = Vec::new();
    key(1, 1, &mut e);
    e.extend_from_slice(&wall_time.to_le_bytes());
    key(2, 0, &mut e);
    varint(step as u64, &mut e);
    if let Some(v) = file_version {
        bytes_field(3, v.as_bytes(), &mut e);
    }
    if !scalars.is_empty() {
        let mut summary = Vec::new();
        for (tag, x) in scalars {
            let mut value = Vec::new();
            bytes_field(1, tag.as_bytes(), &mut value);
            key(2, 5, &mut value);
            value.extend_from_slice(&x.to_le_bytes());
            bytes_field(1, &value, &mut summary);
        }
        bytes_field(5, &summary, &mut e);
    }
    e
}

/// One TFRecord around `data`.
pub fn encode_record(data: &[u8]) -> Vec<u8> {
    let len = (data.len() as u64).to_le_bytes();
    let mut r = Vec::with_capacity(data.len() + 16);
    r.extend_from_slice(&len);
    r.extend_from_slice(&masked_crc(&len).to_le_bytes());
    r.extend_from_slice(data);
    r.extend_from_slice(&masked_crc(data).to_le_bytes());
    r
}

/// The scalars of one iteration, tagged like rsl_rl's (`Train/mean_reward`, `Loss/value_function`,
/// ...) where rsl_rl has the quantity.
pub fn scalars_of(m: &IterationMetrics) -> Vec<(String, f32)> {
    let mut s: Vec<(String, f32)> = vec![
        ("Train/mean_reward".into(), m.mean_reward),
        ("Curriculum/alpha".into(), m.alpha),
        ("Curriculum/zeta".into(), m.zeta),
        ("Curriculum/cycle".into(), m.cycle as f32),
        (
            "Curriculum/wrench_active".into(),
            f32::from(u8::from(m.wrench_active)),
        ),
        ("Loss/surrogate".into(), m.policy_loss),
        ("Loss/value_function".into(), m.value_loss),
        ("Loss/entropy".into(), m.entropy),
        ("Loss/learning_rate".into(), m.learning_rate),
        ("Policy/kl".into(), m.kl),
        ("Policy/grad_norm".into(), m.grad_norm),
        (
            "Perf/collect_steps_per_s".into(),
            m.collect_steps_per_s as f32,
        ),
        ("Perf/learn_steps_per_s".into(), m.learn_steps_per_s as f32),
        ("Perf/collection_time".into(), m.collect_time_s as f32),
        ("Perf/learning_time".into(), m.learn_time_s as f32),
        ("Perf/policy_lag_max".into(), m.policy_lag_max as f32),
        ("Perf/dropped_batches".into(), m.dropped_batches as f32),
    ];
    // An iteration in which no episode ended has no return or success rate: no scalar, as
    // rsl_rl logs episode means only when there are episodes.
    if let Some(v) = m.mean_episode_return {
        s.push(("Train/mean_episode_return".into(), v));
    }
    if let Some(v) = m.success_rate {
        s.push(("Train/success_rate".into(), v));
    }
    for (name, v) in &m.reward_terms {
        s.push((format!("Episode/rew_{name}"), *v));
    }
    s.retain(|(_, v)| v.is_finite());
    s
}

/// Appends scalar events to `<dir>/events.out.tfevents.<unix seconds>.warl`.
pub struct EventWriter {
    path: PathBuf,
    out: BufWriter<File>,
}

impl EventWriter {
    /// Creates `dir` and a new event file in it (a resumed run gets a second file; TensorBoard
    /// merges the files of one directory).
    pub fn create(dir: &Path) -> std::io::Result<Self> {
        std::fs::create_dir_all(dir)?;
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or_default();
        let mut path = dir.join(format!("events.out.tfevents.{}.warl", now.as_secs()));
        let mut n = 1;
        while path.exists() {
            path = dir.join(format!("events.out.tfevents.{}.warl.{n}", now.as_secs()));
            n += 1;
        }
        let mut w = Self {
            out: BufWriter::new(File::create(&path)?),
            path,
        };
        w.write(&encode_event(
            now.as_secs_f64(),
            0,
            Some("brain.Event:2"),
            &[],
        ))?;
        Ok(w)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn write(&mut self, event: &[u8]) -> std::io::Result<()> {
        self.out.write_all(&encode_record(event))?;
        self.out.flush()
    }

    /// Writes one iteration's scalars at step = iteration.
    pub fn write_iteration(&mut self, m: &IterationMetrics) -> std::io::Result<()> {
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or_default()
            .as_secs_f64();
        self.write(&encode_event(now, m.iteration as i64, None, &scalars_of(m)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Reads back the records of an event file, checking both CRCs of every record.
    fn read_records(bytes: &[u8]) -> Vec<Vec<u8>> {
        let mut out = Vec::new();
        let mut i = 0;
        while i < bytes.len() {
            let len_bytes = &bytes[i..i + 8];
            let len = u64::from_le_bytes(len_bytes.try_into().unwrap()) as usize;
            let crc = u32::from_le_bytes(bytes[i + 8..i + 12].try_into().unwrap());
            assert_eq!(crc, masked_crc(len_bytes), "length crc");
            let data = &bytes[i + 12..i + 12 + len];
            let crc = u32::from_le_bytes(bytes[i + 12 + len..i + 16 + len].try_into().unwrap());
            assert_eq!(crc, masked_crc(data), "data crc");
            out.push(data.to_vec());
            i += 16 + len;
        }
        out
    }

    #[test]
    fn crc32c_matches_the_standard_check_value() {
        // The CRC-32C check value of "123456789" (RFC 3720, iSCSI).
        assert_eq!(crc32c(b"123456789"), 0xE306_9283);
        assert_eq!(crc32c(b""), 0);
    }

    #[test]
    fn event_encoding_is_the_protobuf_wire_format() {
        let e = encode_event(1.5, 7, None, &[("a/b".into(), 2.0)]);
        let mut want = vec![0x09];
        want.extend_from_slice(&1.5f64.to_le_bytes());
        want.extend_from_slice(&[0x10, 7]);
        // summary (field 5, len 12) { value (field 1, len 10) { tag "a/b", simple_value 2.0 } }
        want.extend_from_slice(&[0x2a, 12, 0x0a, 10, 0x0a, 3, b'a', b'/', b'b', 0x15]);
        want.extend_from_slice(&2.0f32.to_le_bytes());
        assert_eq!(e, want);
    }

    #[test]
    fn writer_files_hold_valid_records_with_every_tag() {
        let dir = tempfile::tempdir().unwrap();
        let m = IterationMetrics {
            iteration: 3,
            episodes: 2,
            mean_reward: 0.5,
            mean_episode_return: Some(1.5),
            success_rate: Some(0.25),
            alpha: 0.8,
            cycle: 1,
            zeta: 0.4,
            value_loss: 0.02,
            entropy: 17.0,
            reward_terms: [("collision".to_string(), -0.002)].into(),
            ..Default::default()
        };
        let mut w = EventWriter::create(&dir.path().join("tb")).unwrap();
        w.write_iteration(&m).unwrap();
        let path = w.path().to_path_buf();
        drop(w);
        let records = read_records(&std::fs::read(path).unwrap());
        assert_eq!(records.len(), 2, "file version + one iteration");
        assert!(records[0].windows(13).any(|s| s == b"brain.Event:2"));
        for (tag, _) in scalars_of(&m) {
            assert!(
                records[1].windows(tag.len()).any(|s| s == tag.as_bytes()),
                "{tag} missing"
            );
        }
        let tag: &[u8] = b"Episode/rew_collision";
        assert!(records[1].windows(tag.len()).any(|s| s == tag));
    }

    #[test]
    fn an_iteration_without_episodes_has_no_success_or_return_scalar() {
        let tags = |m: &IterationMetrics| -> Vec<String> {
            scalars_of(m).into_iter().map(|(t, _)| t).collect()
        };
        let none = IterationMetrics::default();
        assert!(!tags(&none).iter().any(|t| t.starts_with("Train/success")));
        assert!(!tags(&none).iter().any(|t| t.contains("episode_return")));
        let some = IterationMetrics {
            episodes: 4,
            success_rate: Some(0.0),
            mean_episode_return: Some(-1.0),
            ..Default::default()
        };
        assert!(tags(&some).contains(&"Train/success_rate".to_string()));
        assert!(tags(&some).contains(&"Train/mean_episode_return".to_string()));
    }
}
