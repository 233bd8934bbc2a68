//! Round trips and rejections for every message.

use std::collections::BTreeMap;

use warl_proto::*;

/// Tiny deterministic PRNG so the property loop needs no extra deps.
struct XorShift(u64);

impl XorShift {
    fn next(&mut self) -> u64 {
        let mut x = self.0;
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        self.0 = x;
        x
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
    fn f32(&mut self) -> f32 {
        (self.next() >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0
    }
    fn vec(&mut self, n: usize) -> Vec<f32> {
        (0..n).map(|_| self.f32()).collect()
    }
    fn flags(&mut self, n: usize) -> Vec<u8> {
        (0..n).map(|_| (self.next() & 1) as u8).collect()
    }
}

fn episode(env: u32) -> EpisodeReport {
    EpisodeReport {
        env,
        task: "backflip".into(),
        success: env.is_multiple_of(2),
        length: 120 + env,
        stay_in_place: false,
        terminated: env.is_multiple_of(3),
        non_finite: false,
        ret: 1.5 * env as f32,
    }
}

fn batch(rng: &mut XorShift, t: u32, n: u32, obs: u32, j: u32, w: u32) -> RolloutBatch {
    let tn = (t * n) as usize;
    RolloutBatch {
        actor_id: "actor-0".into(),
        policy_version: rng.next(),
        num_steps: t,
        num_envs: n,
        obs_dim: obs,
        num_joints: j,
        wrench_dim: w,
        wrench_active: w > 0,
        obs: rng.vec(tn * obs as usize),
        joint_actions: rng.vec(tn * j as usize),
        wrench_actions: rng.vec(tn * w as usize),
        joint_mean: rng.vec(tn * j as usize),
        wrench_mean: rng.vec(tn * w as usize),
        log_probs: rng.vec(tn),
        values: rng.vec(tn),
        rewards: rng.vec(tn),
        dones: rng.flags(tn),
        timeouts: rng.flags(tn),
        bootstrap_values: rng.vec(tn),
        last_values: rng.vec(n as usize),
        reward_terms: vec![("track".into(), 3.0), ("energy".into(), -0.5)],
        episodes: (0..n.min(3)).map(episode).collect(),
        non_finite_resets: 2,
        times: warl_proto::CollectTimes {
            physics_s: 0.25,
            collect_s: 0.5,
            ..Default::default()
        },
    }
}

fn small() -> RolloutBatch {
    batch(&mut XorShift(7), 4, 3, 5, 2, WRENCH_DIM)
}

#[test]
fn rollout_round_trip() {
    let b = small();
    b.validate(&Limits::default()).unwrap();
    let bytes = b.encode();
    assert_eq!(RolloutBatch::decode(&bytes, &Limits::default()).unwrap(), b);
}

/// The actor's times are telemetry, but a sender's NaN or negative duration is still rejected
/// with the field named; the behaviour means are checked like every other block.
#[test]
fn rollout_times_and_means_are_validated() {
    let lim = Limits::default();
    for bad in [f32::NAN, -1.0, f32::INFINITY, 1e9] {
        let mut b = small();
        b.times.curriculum_wait_s = bad;
        let err = RolloutBatch::decode(&b.encode(), &lim).unwrap_err();
        assert!(
            matches!(
                err,
                ProtoError::Invalid {
                    field: "times.curriculum_wait_s",
                    ..
                }
            ),
            "{bad}: {err}"
        );
    }
    let mut b = small();
    b.joint_mean[1] = f32::NAN;
    let err = RolloutBatch::decode(&b.encode(), &lim).unwrap_err();
    assert!(
        matches!(
            err,
            ProtoError::NonFinite {
                field: "joint_mean",
                ..
            }
        ),
        "{err}"
    );
    let mut b = small();
    b.wrench_mean.pop();
    assert!(RolloutBatch::decode(&b.encode(), &lim).is_err());
}

#[test]
fn rollout_property_random_shapes() {
    let mut rng = XorShift(0x9e37_79b9_7f4a_7c15);
    for _ in 0..200 {
        let t = 1 + rng.below(16) as u32;
        let n = 1 + rng.below(16) as u32;
        let obs = 1 + rng.below(40) as u32;
        let j = 1 + rng.below(12) as u32;
        let w = if rng.below(2) == 0 { 0 } else { WRENCH_DIM };
        let b = batch(&mut rng, t, n, obs, j, w);
        let bytes = b.encode();
        assert_eq!(RolloutBatch::decode(&bytes, &Limits::default()).unwrap(), b);
        // Any strict prefix is rejected, never panics.
        let cut = rng.below(bytes.len() as u64) as usize;
        assert!(RolloutBatch::decode(&bytes[..cut], &Limits::default()).is_err());
        // A random byte flip is either rejected or yields a valid batch.
        let mut flipped = bytes.clone();
        let at = rng.below(bytes.len() as u64) as usize;
        flipped[at] ^= 1 << rng.below(8);
        if let Ok(d) = RolloutBatch::decode(&flipped, &Limits::default()) {
            d.validate(&Limits::default()).unwrap();
        }
    }
}

#[test]
fn rollout_rejects_truncation_at_several_offsets() {
    let bytes = small().encode();
    for cut in [0, 1, 3, 4, 6, 9, 10, 20, bytes.len() / 2, bytes.len() - 1] {
        let err = RolloutBatch::decode(&bytes[..cut], &Limits::default()).unwrap_err();
        assert!(
            matches!(
                err,
                ProtoError::Truncated { .. } | ProtoError::Envelope { .. }
            ),
            "cut {cut}: {err:?}"
        );
    }
    let mut long = bytes.clone();
    long.push(0);
    assert!(matches!(
        RolloutBatch::decode(&long, &Limits::default()),
        Err(ProtoError::Length { .. })
    ));
}

#[test]
fn rollout_rejects_magic_and_version() {
    let mut bytes = small().encode();
    bytes[0] = b'X';
    assert!(matches!(
        RolloutBatch::decode(&bytes, &Limits::default()),
        Err(ProtoError::Magic { .. })
    ));
    let mut bytes = small().encode();
    bytes[4..6].copy_from_slice(&(PROTOCOL_VERSION + 1).to_le_bytes());
    assert_eq!(
        RolloutBatch::decode(&bytes, &Limits::default()).unwrap_err(),
        ProtoError::Version {
            got: PROTOCOL_VERSION + 1,
            expected: PROTOCOL_VERSION
        }
    );
    // Another message kind is not a rollout.
    let other = SavedWrench {
        version: 1,
        steps: vec![[0.0; 6]],
    }
    .encode();
    assert!(matches!(
        RolloutBatch::decode(&other, &Limits::default()),
        Err(ProtoError::Magic { .. })
    ));
}

#[test]
fn rollout_rejects_non_finite_in_each_block() {
    type Pick = fn(&mut RolloutBatch) -> &mut Vec<f32>;
    let blocks: [(&str, Pick); 8] = [
        ("obs", |b| &mut b.obs),
        ("joint_actions", |b| &mut b.joint_actions),
        ("wrench_actions", |b| &mut b.wrench_actions),
        ("log_probs", |b| &mut b.log_probs),
        ("values", |b| &mut b.values),
        ("rewards", |b| &mut b.rewards),
        ("bootstrap_values", |b| &mut b.bootstrap_values),
        ("last_values", |b| &mut b.last_values),
    ];
    for (name, pick) in blocks {
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            let mut b = small();
            let v = pick(&mut b);
            let idx = v.len() - 1;
            v[idx] = bad;
            assert_eq!(
                b.validate(&Limits::default()).unwrap_err(),
                ProtoError::NonFinite {
                    field: name_static(name),
                    index: idx as u64
                }
            );
            let err = RolloutBatch::decode(&b.encode(), &Limits::default()).unwrap_err();
            assert_eq!(
                err,
                ProtoError::NonFinite {
                    field: name_static(name),
                    index: idx as u64
                },
                "{name}"
            );
        }
    }
    let mut b = small();
    b.reward_terms[0].1 = f32::NAN;
    assert!(RolloutBatch::decode(&b.encode(), &Limits::default()).is_err());
    let mut b = small();
    b.episodes[0].ret = f32::INFINITY;
    assert!(RolloutBatch::decode(&b.encode(), &Limits::default()).is_err());
}

/// Field names are `&'static str`; map test names onto them.
fn name_static(name: &str) -> &'static str {
    [
        "obs",
        "joint_actions",
        "wrench_actions",
        "log_probs",
        "values",
        "rewards",
        "bootstrap_values",
        "last_values",
    ]
    .into_iter()
    .find(|n| *n == name)
    .unwrap()
}

#[test]
fn rollout_rejects_bad_flags() {
    let mut b = small();
    b.dones[2] = 2;
    let err = RolloutBatch::decode(&b.encode(), &Limits::default()).unwrap_err();
    assert!(
        matches!(err, ProtoError::Invalid { field: "dones", .. }),
        "{err:?}"
    );
    let mut b = small();
    b.timeouts[0] = 255;
    let err = RolloutBatch::decode(&b.encode(), &Limits::default()).unwrap_err();
    assert!(
        matches!(
            err,
            ProtoError::Invalid {
                field: "timeouts",
                ..
            }
        ),
        "{err:?}"
    );
}

#[test]
fn rollout_rejects_shape_mismatch() {
    let mut b = small();
    b.obs.pop();
    assert!(matches!(
        b.validate(&Limits::default()),
        Err(ProtoError::Shape { field: "obs", .. })
    ));
    // The header then disagrees with the payload size.
    assert!(matches!(
        RolloutBatch::decode(&b.encode(), &Limits::default()),
        Err(ProtoError::Truncated { .. })
    ));
    let mut b = small();
    b.last_values.push(0.0);
    assert!(matches!(
        b.validate(&Limits::default()),
        Err(ProtoError::Shape {
            field: "last_values",
            ..
        })
    ));
    assert!(matches!(
        RolloutBatch::decode(&b.encode(), &Limits::default()),
        Err(ProtoError::Length { .. })
    ));
    let mut b = small();
    b.wrench_dim = 6;
    assert!(matches!(
        RolloutBatch::decode(&b.encode(), &Limits::default()),
        Err(ProtoError::Invalid {
            field: "wrench_dim",
            ..
        })
    ));
    let mut b = small();
    b.episodes[0].env = b.num_envs;
    assert!(RolloutBatch::decode(&b.encode(), &Limits::default()).is_err());
    let mut b = small();
    b.actor_id = "a/b".into();
    assert!(matches!(
        RolloutBatch::decode(&b.encode(), &Limits::default()),
        Err(ProtoError::Invalid {
            field: "actor_id",
            ..
        })
    ));
}

#[test]
fn rollout_rejects_oversize_by_limits() {
    let bytes = small().encode();
    let tight = |f: fn(&mut Limits)| {
        let mut l = Limits::default();
        f(&mut l);
        RolloutBatch::decode(&bytes, &l).unwrap_err()
    };
    assert!(matches!(
        tight(|l| l.max_bytes = 100),
        ProtoError::TooLarge {
            field: "message bytes",
            ..
        }
    ));
    assert!(matches!(
        tight(|l| l.max_envs = 2),
        ProtoError::TooLarge {
            field: "num_envs",
            ..
        }
    ));
    assert!(matches!(
        tight(|l| l.max_steps = 3),
        ProtoError::TooLarge {
            field: "num_steps",
            ..
        }
    ));
    assert!(matches!(
        tight(|l| l.max_dim = 4),
        ProtoError::TooLarge {
            field: "obs_dim",
            ..
        }
    ));
    assert!(matches!(
        tight(|l| l.max_episodes = 1),
        ProtoError::TooLarge {
            field: "episodes",
            ..
        }
    ));
    // A forged header claiming a huge shape is rejected before allocation.
    let mut b = small();
    b.num_envs = 1 << 30;
    assert!(matches!(
        RolloutBatch::decode(&b.encode(), &Limits::default()),
        Err(ProtoError::TooLarge {
            field: "num_envs",
            ..
        })
    ));
}

#[test]
fn garbage_never_panics() {
    let mut rng = XorShift(42);
    for len in 0..300 {
        let junk: Vec<u8> = (0..len).map(|_| rng.next() as u8).collect();
        let l = Limits::default();
        assert!(RolloutBatch::decode(&junk, &l).is_err());
        assert!(PolicyUpdate::decode(&junk, &l).is_err());
        assert!(EpisodeBatch::decode(&junk, &l).is_err());
        assert!(SavedWrench::decode(&junk, &l).is_err());
        assert!(CurriculumState::from_json(&junk).is_err());
        assert!(LearnerStats::from_json(&junk).is_err());
    }
}

fn policy() -> PolicyUpdate {
    PolicyUpdate {
        version: 17,
        attempt: 2,
        weights: (0..1000u32).map(|i| i as u8).collect(),
        obs_mean: vec![0.5, -1.0, 2.0],
        obs_var: vec![1.0, 0.25, 4.0],
        obs_count: 12345.0,
    }
}

#[test]
fn policy_round_trip_and_rejections() {
    let p = policy();
    let bytes = p.encode();
    assert_eq!(PolicyUpdate::decode(&bytes, &Limits::default()).unwrap(), p);
    for cut in [0, 5, 10, bytes.len() - 1] {
        assert!(PolicyUpdate::decode(&bytes[..cut], &Limits::default()).is_err());
    }
    let mut bad = policy();
    bad.obs_var[1] = -1.0;
    assert!(matches!(
        PolicyUpdate::decode(&bad.encode(), &Limits::default()),
        Err(ProtoError::Invalid {
            field: "obs_var",
            ..
        })
    ));
    let mut bad = policy();
    bad.obs_mean[0] = f32::NAN;
    assert!(matches!(
        PolicyUpdate::decode(&bad.encode(), &Limits::default()),
        Err(ProtoError::NonFinite {
            field: "obs_mean",
            index: 0
        })
    ));
    let mut bad = policy();
    bad.obs_count = f64::INFINITY;
    assert!(PolicyUpdate::decode(&bad.encode(), &Limits::default()).is_err());
    let mut bad = policy();
    bad.obs_var.pop();
    assert!(matches!(
        bad.validate(&Limits::default()),
        Err(ProtoError::Shape {
            field: "obs_var",
            ..
        })
    ));
    assert!(PolicyUpdate::decode(&bad.encode(), &Limits::default()).is_err());
    let limits = Limits {
        max_bytes: 500,
        ..Limits::default()
    };
    assert!(matches!(
        PolicyUpdate::decode(&bytes, &limits),
        Err(ProtoError::TooLarge { .. })
    ));
}

fn episode_batch() -> EpisodeBatch {
    EpisodeBatch {
        actor_id: "a1".into(),
        policy_version: 3,
        episodes: (0..4).map(episode).collect(),
        wrench_sequences: vec![
            WrenchSequence {
                env: 0,
                steps: vec![[1.0, 2.0, 3.0, 0.1, 0.2, 0.3]; 50],
            },
            WrenchSequence {
                env: 2,
                steps: vec![[0.0; 6]; 7],
            },
        ],
    }
}

#[test]
fn episode_batch_round_trip_and_rejections() {
    let e = episode_batch();
    let bytes = e.encode();
    assert_eq!(EpisodeBatch::decode(&bytes, &Limits::default()).unwrap(), e);
    for cut in [0, 4, 10, bytes.len() / 2, bytes.len() - 1] {
        assert!(EpisodeBatch::decode(&bytes[..cut], &Limits::default()).is_err());
    }
    let mut bad = episode_batch();
    bad.wrench_sequences[1].steps[3][4] = f32::NAN;
    assert!(matches!(
        EpisodeBatch::decode(&bad.encode(), &Limits::default()),
        Err(ProtoError::NonFinite { index: 22, .. })
    ));
    let limits = Limits {
        max_sequence_len: 10,
        ..Limits::default()
    };
    assert!(matches!(
        EpisodeBatch::decode(&bytes, &limits),
        Err(ProtoError::TooLarge { .. })
    ));
    let limits = Limits {
        max_sequences: 1,
        ..Limits::default()
    };
    assert!(matches!(
        EpisodeBatch::decode(&bytes, &limits),
        Err(ProtoError::TooLarge {
            field: "wrench_sequences",
            ..
        })
    ));
    let mut bytes_v = bytes.clone();
    bytes_v[4] = 9;
    assert!(matches!(
        EpisodeBatch::decode(&bytes_v, &Limits::default()),
        Err(ProtoError::Version { got: 9, .. })
    ));
}

#[test]
fn saved_wrench_round_trip_and_rejections() {
    let s = SavedWrench {
        version: 4,
        steps: (0..300)
            .map(|i| [i as f32, 0.0, -1.0, 0.5, 0.0, 2.0])
            .collect(),
    };
    let bytes = s.encode();
    assert_eq!(SavedWrench::decode(&bytes, &Limits::default()).unwrap(), s);
    for cut in [0, 4, 10, bytes.len() - 1] {
        assert!(SavedWrench::decode(&bytes[..cut], &Limits::default()).is_err());
    }
    let mut bad = s.clone();
    bad.steps[1][0] = f32::NEG_INFINITY;
    assert!(matches!(
        SavedWrench::decode(&bad.encode(), &Limits::default()),
        Err(ProtoError::NonFinite {
            field: "steps",
            index: 6
        })
    ));
    let mut long = s.clone();
    long.steps = vec![[0.0; 6]; 10_001];
    assert!(matches!(
        SavedWrench::decode(&long.encode(), &Limits::default()),
        Err(ProtoError::TooLarge { field: "steps", .. })
    ));
}

fn state() -> CurriculumState {
    CurriculumState {
        run: "run1".into(),
        cycle: 2,
        phase: Phase::Adaptation,
        alpha: 0.64,
        zeta: 0.7,
        delta_zeta: -0.01,
        iteration: 1200,
        phase_iterations: 300,
        episodes_in_phase: 9000,
        saved_wrench_version: 5,
        saved_wrench_len: 240,
        cap_fired: false,
        mode: "warl".into(),
        replay_scale: 0.8,
        replay_feedback: 0.25,
        feedback_alpha: 0.8,
    }
}

#[test]
fn curriculum_state_json() {
    let s = state();
    let json = s.to_json().unwrap();
    assert!(json.contains("\"phase\":\"adaptation\""), "{json}");
    assert!(json.contains("\"protocol_version\":3"), "{json}");
    assert_eq!(CurriculumState::from_json(&json).unwrap(), s);
    let mut bad = state();
    bad.alpha = 1.5;
    assert!(matches!(
        bad.to_json(),
        Err(ProtoError::Invalid { field: "alpha", .. })
    ));
    let mut bad = state();
    bad.zeta = f32::NAN;
    assert!(bad.to_json().is_err());
    let wrong_alpha = json.replace("\"alpha\":0.64", "\"alpha\":-0.1");
    assert!(CurriculumState::from_json(&wrong_alpha).is_err());
    let wrong_version = json.replace("\"protocol_version\":3", "\"protocol_version\":4");
    assert!(matches!(
        CurriculumState::from_json(&wrong_version),
        Err(ProtoError::Version { got: 4, .. })
    ));
    let no_version = json.replace("\"protocol_version\":3,", "");
    assert!(CurriculumState::from_json(&no_version).is_err());
    assert!(CurriculumState::from_json(json.replace("adaptation", "bogus")).is_err());
    let mut bad = state();
    bad.replay_feedback = 1.25;
    assert!(matches!(
        bad.to_json(),
        Err(ProtoError::Invalid {
            field: "replay_feedback",
            ..
        })
    ));
    // A state from before replay_feedback existed reads as the paper's replay.
    let older = json
        .replace(",\"replay_feedback\":0.25", "")
        .replace(",\"feedback_alpha\":0.8", "");
    assert_ne!(older, json);
    let back = CurriculumState::from_json(&older).unwrap();
    assert_eq!((back.replay_feedback, back.feedback_alpha), (0.0, 0.0));
}

#[test]
fn learner_stats_json() {
    let s = LearnerStats {
        run: "run1".into(),
        iteration: 10,
        policy_version: 10,
        mean_reward: 3.5,
        episodes: 40,
        success_rate: Some(0.25),
        alpha: 1.0,
        phase: Phase::JointWrench,
        policy_loss: -0.01,
        value_loss: 0.5,
        entropy: 1.2,
        kl: 0.01,
        learning_rate: 1e-3,
        collect_steps_per_s: 123456.0,
        learn_time_s: 1.5,
        collect_time_s: 2.5,
        policy_lag_max: 1,
        dropped_batches: 0,
        rejected_messages: 3,
        live_actors: vec!["a0".into(), "a1".into()],
        quarantined_actors: vec![],
        reward_terms: BTreeMap::from([("track".into(), 0.5), ("energy".into(), -0.1)]),
    };
    let json = s.to_json().unwrap();
    assert!(json.contains("\"phase\":\"joint_wrench\""), "{json}");
    assert_eq!(LearnerStats::from_json(json.as_bytes()).unwrap(), s);
    let mut bad = s.clone();
    bad.kl = f32::INFINITY;
    assert!(matches!(
        bad.to_json(),
        Err(ProtoError::NonFinite { field: "kl", .. })
    ));
    let mut bad = s.clone();
    bad.success_rate = Some(2.0);
    assert!(bad.to_json().is_err());
    // No episode ended: the rate is null, not 0; a rate over none, or none over some, is refused.
    let mut none = s.clone();
    (none.episodes, none.success_rate) = (0, None);
    let json = none.to_json().unwrap();
    assert!(json.contains("\"success_rate\":null"), "{json}");
    assert_eq!(LearnerStats::from_json(json.as_bytes()).unwrap(), none);
    for (episodes, rate) in [(0, Some(0.0)), (3, None)] {
        let mut bad = s.clone();
        (bad.episodes, bad.success_rate) = (episodes, rate);
        assert!(matches!(
            bad.to_json(),
            Err(ProtoError::Invalid {
                field: "success_rate",
                ..
            })
        ));
    }
    let huge = vec![b' '; MAX_JSON_BYTES + 1];
    assert!(matches!(
        LearnerStats::from_json(&huge),
        Err(ProtoError::TooLarge { .. })
    ));
}

#[test]
fn saved_wrench_json_round_trip_and_checks() {
    let w = SavedWrenchJson {
        run: "run1".into(),
        version: 7,
        alpha: 0.64,
        replay_scale: 0.9,
        steps: vec![
            [3.0, 0.0, 4.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, -12.0, 2.0, 0.0, 0.0],
        ],
    };
    let json = w.to_json().unwrap();
    assert!(json.contains("\"protocol_version\":3"), "{json}");
    assert!(
        json.contains("\"steps\":[[3.0,0.0,4.0,0.0,1.0,0.0],"),
        "{json}"
    );
    assert_eq!(SavedWrenchJson::from_json(&json).unwrap(), w);
    assert_eq!(w.peaks(), (12.0, 2.0));
    let mut bad = w.clone();
    bad.steps[1][2] = f32::NAN;
    assert!(matches!(
        bad.to_json(),
        Err(ProtoError::NonFinite { field: "steps", .. })
    ));
    let mut bad = w.clone();
    bad.alpha = 2.0;
    assert!(matches!(
        bad.to_json(),
        Err(ProtoError::Invalid { field: "alpha", .. })
    ));
    for garbage in [
        json.replace("\"version\":7", "\"version\":-1"),
        json.replace("\"run\":\"run1\"", "\"run\":\"a/b\""),
        json.replace("[0.0,0.0,-12.0,2.0,0.0,0.0]", "[0.0,0.0,-12.0]"),
        json.replace("\"protocol_version\":3", "\"protocol_version\":1"),
        "{}".to_string(),
        "not json".to_string(),
    ] {
        assert!(SavedWrenchJson::from_json(&garbage).is_err(), "{garbage}");
    }
    assert_eq!(
        keys::curriculum_wrench_json("r1").unwrap(),
        "warl/r1/curriculum/wrench/json"
    );
}
