//! Decoders and loaders under generated and mutated input (issue 21, part 3): a seeded mutation
//! harness (no nightly toolchain for cargo-fuzz here), starting from valid messages and files.
//! Every proto decoder, the robot/task/sim/reward TOML loaders, MJCF through the robot
//! builder, a checkpoint's metadata and safetensors weights, and a curriculum snapshot get
//! `WARL_FUZZ_ITERS` inputs each (CI: 20 000; the long run: 1 000 000, see the note).
//! Each must return (Ok or an error), never panic, and never allocate more than
//! [`ALLOC_CAP`] while decoding an input of a few KB: no length field may make a decoder
//! reserve what the input cannot hold.

use std::alloc::{GlobalAlloc, Layout, System};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

use warl_proto::*;

/// Counts live bytes and their peak, so a decoder's largest allocation can be bounded.
struct Counting;

static LIVE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        let p = unsafe { System.alloc(l) };
        if !p.is_null() {
            let now = LIVE.fetch_add(l.size(), Ordering::Relaxed) + l.size();
            PEAK.fetch_max(now, Ordering::Relaxed);
        }
        p
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) };
        LIVE.fetch_sub(l.size(), Ordering::Relaxed);
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// The most a decode may allocate above what was live before it (the largest seed is ~25 KB;
/// a legitimate decode needs a small multiple of its input).
const ALLOC_CAP: usize = 64 << 20;

/// The tests of this binary run one at a time: the allocation counter is global.
static SERIAL: Mutex<()> = Mutex::new(());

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
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

/// Interesting values to write over a field: lengths and counts at the edges.
const MAGIC_U64: [u64; 8] = [
    0,
    1,
    0x7f,
    0xff,
    0xffff,
    0xffff_ffff,
    u64::MAX / 2,
    u64::MAX,
];

/// One mutation of `seed`: bit flips, byte overwrites, a little-endian u32/u64 written over
/// (length fields), truncation, insertion, duplication of a slice, or pure junk.
fn mutate(rng: &mut XorShift, seed: &[u8]) -> Vec<u8> {
    let mut v = seed.to_vec();
    for _ in 0..1 + rng.below(4) {
        let n = v.len();
        match rng.below(8) {
            0 if n > 0 => {
                let i = rng.below(n);
                v[i] ^= 1 << rng.below(8);
            }
            1 if n > 0 => {
                let i = rng.below(n);
                v[i] = rng.next() as u8;
            }
            2 if n >= 8 => {
                let i = rng.below(n - 7);
                let x = MAGIC_U64[rng.below(MAGIC_U64.len())];
                v[i..i + 8].copy_from_slice(&x.to_le_bytes());
            }
            3 if n >= 4 => {
                let i = rng.below(n - 3);
                let x = MAGIC_U64[rng.below(MAGIC_U64.len())] as u32;
                v[i..i + 4].copy_from_slice(&x.to_le_bytes());
            }
            4 => v.truncate(rng.below(n + 1)),
            5 => {
                let i = rng.below(n + 1);
                let junk: Vec<u8> = (0..1 + rng.below(16)).map(|_| rng.next() as u8).collect();
                v.splice(i..i, junk);
            }
            6 if n > 0 => {
                let (a, b) = (rng.below(n), rng.below(n));
                let (a, b) = (a.min(b), a.max(b));
                let part = v[a..b].to_vec();
                let i = rng.below(v.len() + 1);
                v.splice(i..i, part);
            }
            _ => {
                v = (0..rng.below(512)).map(|_| rng.next() as u8).collect();
            }
        }
    }
    v
}

fn iterations() -> usize {
    std::env::var("WARL_FUZZ_ITERS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20_000)
}

/// Runs `decode` on `iterations()` mutations of the seeds; panics (fails the test) on a
/// panic inside it or an allocation above [`ALLOC_CAP`]. Returns (inputs, accepted).
fn fuzz(name: &str, seeds: &[Vec<u8>], decode: impl FnMut(&[u8]) -> bool) -> (usize, usize) {
    fuzz_n(name, iterations(), seeds, decode)
}

fn fuzz_n(
    name: &str,
    n: usize,
    seeds: &[Vec<u8>],
    mut decode: impl FnMut(&[u8]) -> bool,
) -> (usize, usize) {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let mut rng = XorShift(0x9E37_79B9_7F4A_7C15 ^ name.len() as u64);
    let mut accepted = 0;
    let t = std::time::Instant::now();
    for i in 0..n {
        let input = if i < seeds.len() {
            seeds[i].clone()
        } else {
            let k = rng.below(seeds.len());
            mutate(&mut rng, &seeds[k])
        };
        let before = LIVE.load(Ordering::Relaxed);
        PEAK.store(before, Ordering::Relaxed);
        let r = catch_unwind(AssertUnwindSafe(|| decode(&input)));
        let grew = PEAK.load(Ordering::Relaxed).saturating_sub(before);
        match r {
            Ok(ok) => accepted += ok as usize,
            Err(_) => panic!(
                "{name}: the decoder panicked on input {i} ({} bytes): {:02x?}",
                input.len(),
                &input[..input.len().min(256)]
            ),
        }
        assert!(
            grew <= ALLOC_CAP,
            "{name}: input {i} ({} bytes) made the decoder allocate {grew} bytes",
            input.len()
        );
    }
    eprintln!(
        "fuzz {name}: {n} inputs ({} seeds), {accepted} accepted, {:.1} s",
        seeds.len(),
        t.elapsed().as_secs_f64()
    );
    (n, accepted)
}

fn episode(env: u32) -> EpisodeReport {
    EpisodeReport {
        env,
        task: "hurdle-jump".into(),
        success: env.is_multiple_of(2),
        length: 100 + env,
        stay_in_place: false,
        terminated: false,
        non_finite: false,
        ret: 1.0,
    }
}

fn rollout() -> RolloutBatch {
    let (t, n, o, j, w) = (3usize, 2usize, 5usize, 2usize, WRENCH_DIM as usize);
    let v = |k: usize| (0..k).map(|i| i as f32 * 0.25 - 1.0).collect::<Vec<f32>>();
    RolloutBatch {
        actor_id: "actor-0".into(),
        policy_version: 4,
        num_steps: t as u32,
        num_envs: n as u32,
        obs_dim: o as u32,
        num_joints: j as u32,
        wrench_dim: w as u32,
        wrench_active: true,
        obs: v(t * n * o),
        joint_actions: v(t * n * j),
        wrench_actions: v(t * n * w),
        joint_mean: v(t * n * j),
        wrench_mean: v(t * n * w),
        log_probs: v(t * n),
        values: v(t * n),
        rewards: v(t * n),
        dones: vec![0, 1, 0, 0, 0, 1],
        timeouts: vec![0; t * n],
        bootstrap_values: v(t * n),
        last_values: v(n),
        reward_terms: vec![("collision".into(), -0.5)],
        episodes: vec![episode(0), episode(1)],
        non_finite_resets: 0,
        times: CollectTimes::default(),
    }
}

#[test]
fn proto_decoders_survive_mutated_messages() {
    let l = Limits::default();
    let r = rollout();
    fuzz("RolloutBatch", &[r.encode()], |b| {
        RolloutBatch::decode(b, &l).is_ok()
    });
    let p = PolicyUpdate {
        version: 3,
        attempt: 1,
        weights: (0..600u32).map(|i| i as u8).collect(),
        obs_mean: vec![0.5, -1.0],
        obs_var: vec![1.0, 2.0],
        obs_count: 10.0,
    };
    fuzz("PolicyUpdate", &[p.encode()], |b| {
        PolicyUpdate::decode(b, &l).is_ok()
    });
    let e = EpisodeBatch {
        actor_id: "a1".into(),
        policy_version: 2,
        episodes: vec![episode(0), episode(3)],
        wrench_sequences: vec![WrenchSequence {
            env: 0,
            steps: vec![[1.0, 2.0, 3.0, 0.1, 0.2, 0.3]; 20],
        }],
    };
    fuzz("EpisodeBatch", &[e.encode()], |b| {
        EpisodeBatch::decode(b, &l).is_ok()
    });
    let w = SavedWrench {
        version: 5,
        steps: vec![[10.0, 0.0, 50.0, 0.0, 1.0, 0.0]; 30],
    };
    fuzz("SavedWrench", &[w.encode()], |b| {
        SavedWrench::decode(b, &l).is_ok()
    });
}

#[test]
fn json_telemetry_decoders_survive_mutated_messages() {
    let state = CurriculumState {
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
    };
    fuzz(
        "CurriculumState",
        &[state.to_json().unwrap().into_bytes()],
        |b| CurriculumState::from_json(b).is_ok(),
    );
    let stats = LearnerStats {
        run: "run1".into(),
        iteration: 3,
        policy_version: 3,
        mean_reward: 0.1,
        episodes: 8,
        success_rate: Some(0.5),
        alpha: 0.8,
        phase: Phase::JointWrench,
        policy_loss: 0.0,
        value_loss: 0.1,
        entropy: 17.0,
        kl: 0.01,
        learning_rate: 1e-4,
        collect_steps_per_s: 1e4,
        learn_time_s: 1.0,
        collect_time_s: 1.0,
        policy_lag_max: 0,
        dropped_batches: 0,
        rejected_messages: 0,
        live_actors: vec!["a".into()],
        quarantined_actors: vec!["b".into()],
        reward_terms: [("collision".to_string(), -0.1)].into(),
    };
    fuzz(
        "LearnerStats",
        &[stats.to_json().unwrap().into_bytes()],
        |b| LearnerStats::from_json(b).is_ok(),
    );
    let wj = SavedWrenchJson {
        run: "run1".into(),
        version: 2,
        alpha: 0.8,
        replay_scale: 1.0,
        steps: vec![[1.0, 2.0, 3.0, 0.0, 0.0, 0.0]; 10],
    };
    fuzz(
        "SavedWrenchJson",
        &[wj.to_json().unwrap().into_bytes()],
        |b| SavedWrenchJson::from_json(b).is_ok(),
    );
}

#[test]
fn config_loaders_survive_mutated_files() {
    use warl_sim::config::{embedded, RewardConfig, RobotConfig, SimParams, TaskConfig};
    let text = |b: &[u8]| String::from_utf8_lossy(b).into_owned();
    let tasks: Vec<Vec<u8>> = embedded::TASKS
        .iter()
        .map(|(_, t)| t.as_bytes().to_vec())
        .collect();
    fuzz("task TOML", &tasks, |b| {
        TaskConfig::from_toml(&text(b)).is_ok()
    });
    fuzz("sim TOML", &[embedded::SIM.as_bytes().to_vec()], |b| {
        SimParams::from_toml(&text(b)).is_ok()
    });
    fuzz(
        "reward TOML",
        &[embedded::REWARDS.as_bytes().to_vec()],
        |b| RewardConfig::from_toml(&text(b)).is_ok(),
    );
    let (_, robot_toml, mjcf) = embedded::ROBOTS[0];
    fuzz("robot TOML", &[robot_toml.as_bytes().to_vec()], |b| {
        RobotConfig::from_toml(&text(b), mjcf.to_string()).is_ok()
    });
}

/// MJCF through the whole robot builder (parse, bodies, joints, colliders): slower per input
/// (a world is built), so a tenth of the inputs.
#[test]
fn the_robot_builder_survives_mutated_mjcf() {
    use warl_sim::config::{embedded, RobotConfig, SimParams};
    use warl_sim::physics::RobotWorld;
    use warl_sim::terrain::Terrain;
    let (_, robot_toml, mjcf) = embedded::ROBOTS[0];
    let sim = SimParams::embedded().unwrap();
    let terrain =
        Terrain::new(&warl_sim::config::TerrainConfig::Flat { half_extent: 5.0 }).unwrap();
    let n = (iterations() / 10).max(100);
    fuzz_n("MJCF (robot build)", n, &[mjcf.as_bytes().to_vec()], |b| {
        let Ok(robot) = RobotConfig::from_toml(robot_toml, String::from_utf8_lossy(b).into_owned())
        else {
            return false;
        };
        RobotWorld::build(&robot, &sim, &terrain, &robot.q_def).is_ok()
    });
}

#[test]
fn checkpoints_and_snapshots_survive_mutated_files() {
    use warl_policy::{ActorCritic, ObsNormalizer, PolicyConfig};
    let cfg = PolicyConfig {
        actor_hidden: vec![8],
        critic_hidden: vec![8],
        ..PolicyConfig::default()
    };
    let model = ActorCritic::new(6, 2, WRENCH_DIM as usize, 6, &cfg, 1).unwrap();
    let weights = model.to_safetensors_bytes().unwrap();
    fuzz("weights (safetensors)", &[weights], |b| {
        ActorCritic::from_safetensors_bytes(b).is_ok()
    });
    let norm = ObsNormalizer::new(6);
    let meta = serde_json::json!({"normalizer": norm.state()}).to_string();
    fuzz(
        "normaliser (checkpoint metadata)",
        &[meta.into_bytes()],
        |b| {
            serde_json::from_slice::<serde_json::Value>(b)
                .ok()
                .and_then(|m| serde_json::from_value(m["normalizer"].clone()).ok())
                .and_then(|st| ObsNormalizer::from_state(st).ok())
                .is_some()
        },
    );
    let cur =
        warl_curriculum::SwitchingCurriculum::new(warl_curriculum::CurriculumConfig::default())
            .unwrap();
    let snap = cur.to_json().unwrap();
    fuzz("curriculum snapshot", &[snap], |b| {
        warl_curriculum::SwitchingCurriculum::from_json(b, Path::new("fuzz.json")).is_ok()
    });
}

/// The harness itself: a "decoder" that reserves 100 MB for a tiny input is caught.
#[test]
#[should_panic(expected = "made the decoder allocate")]
fn the_allocation_bound_is_enforced() {
    fuzz_n("allocates", 2, &[vec![1, 2, 3]], |_| {
        let v = vec![1u8; 100 << 20];
        std::hint::black_box(&v);
        true
    });
}

/// The harness itself: a decoder that panics is reported, not ignored.
#[test]
#[should_panic(expected = "the decoder panicked")]
fn a_panicking_decoder_fails_the_harness() {
    fuzz_n("panics", 2, &[vec![1, 2, 3]], |b| b[10] == 0);
}
