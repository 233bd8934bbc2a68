//! `warl train --resume`: the run continues where it stopped (iteration, learning rate,
//! curriculum), and a fresh `warl train` refuses a run directory that has checkpoints.

mod common;

use std::time::{Duration, Instant};

use common::*;

/// rsl_rl's adaptive rule (desired_kl 0.01, lr clamped to [1e-5, 1e-2]), in f32 like the learner.
fn adaptive(lr: f32, kl: f32) -> f32 {
    let desired = 0.01f32;
    if kl > 2.0 * desired {
        (lr / 1.5).max(1e-5)
    } else if kl < desired / 2.0 && kl > 0.0 {
        (lr * 1.5).min(1e-2)
    } else {
        lr
    }
}

fn f32_of(v: &serde_json::Value) -> f32 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}")) as f32
}

#[test]
fn resume_continues_iteration_lr_and_curriculum() {
    let t0 = Instant::now();
    let tmp = TempDir::new("resume");
    let mut over = small_nets();
    // One minibatch step per iteration: the reported kl is the one the adaptive schedule
    // used, so each iteration's lr follows exactly from the previous one.
    over.push(("ppo.num_learning_epochs", toml::Value::Integer(1)));
    over.push(("ppo.num_mini_batches", toml::Value::Integer(1)));
    let cfg = train_config(tmp.path(), "train.toml", &over)
        .display()
        .to_string();
    // The resume's own config asks for another gamma: the curriculum ignores it and goes on
    // with its persisted one, and the run's config.toml must say so.
    let mut over2 = over.clone();
    over2.push(("curriculum.gamma", toml::Value::Float(0.55)));
    over2.push(("run.keep_checkpoints", toml::Value::Integer(7)));
    let cfg2 = train_config(tmp.path(), "train2.toml", &over2)
        .display()
        .to_string();
    let runs = tmp.join("runs").display().to_string();
    let run_dir = tmp.join("runs/r");
    let train = |first: &[&str], iterations: &str, cfg: &str| {
        let mut a = args(&["train"]);
        a.extend(args(first));
        a.extend(args(&[
            "--runs-dir",
            &runs,
            "--config",
            cfg,
            "--iterations",
            iterations,
            "--envs",
            "4",
            "--actors",
            "1",
            "--task",
            "reach",
            "--no-progress",
        ]));
        warl(&a, tmp.path(), Duration::from_secs(45))
    };

    // 1. Three iterations.
    let r = train(&["--run", "r"], "3", &cfg);
    assert!(r.status.success(), "first run failed:\n{}", r.stderr);
    let m1 = metrics(&run_dir);
    assert_eq!(m1.len(), 3);
    let ck1 = read_json(&run_dir.join("checkpoints/latest.json"));
    assert_eq!(ck1["iteration"].as_u64(), Some(3), "{ck1}");
    let ck_lr = f32_of(&ck1["learning_rate"]);
    assert_eq!(
        ck_lr,
        f32_of(&m1[2]["learning_rate"]),
        "checkpoint lr = last iteration's lr"
    );
    let cur1 = read_json(&run_dir.join("curriculum.json"));
    assert_eq!(
        cur1["iteration"].as_u64(),
        Some(3),
        "curriculum after run 1: {cur1}"
    );
    eprintln!("run 1: {:?}", r.wall);

    // 2. A fresh run on the same directory is refused and leaves it untouched.
    let r = train(&["--run", "r"], "6", &cfg);
    assert!(
        !r.status.success(),
        "a fresh train over checkpoints must fail"
    );
    assert!(r.stderr.contains("--resume"), "{}", r.stderr);
    assert!(!r.stderr.contains("panicked"), "{}", r.stderr);
    assert_eq!(metrics(&run_dir).len(), 3);
    assert_eq!(read_json(&run_dir.join("checkpoints/latest.json")), ck1);

    // 3. Resume to six iterations.
    let r = train(&["--resume", "r"], "6", &cfg2);
    assert!(r.status.success(), "resumed run failed:\n{}", r.stderr);
    eprintln!("run 2: {:?}", r.wall);
    let summary: serde_json::Value = serde_json::from_str(r.stdout.trim().lines().last().unwrap())
        .unwrap_or_else(|e| panic!("train summary: {e}: {}", r.stdout));
    assert_eq!(summary["iterations"].as_u64(), Some(6), "{summary}");

    let m = metrics(&run_dir);
    let its: Vec<u64> = m.iter().map(|x| x["iteration"].as_u64().unwrap()).collect();
    assert_eq!(its, [0, 1, 2, 3, 4, 5], "metrics iterations");
    assert_eq!(
        &m[..3],
        &m1[..],
        "the first run's lines are kept as they were"
    );
    let ck2 = read_json(&run_dir.join("checkpoints/latest.json"));
    assert_eq!(ck2["iteration"].as_u64(), Some(6), "{ck2}");

    // The learning rate: iteration 0 starts from the config's 1e-3, every later one from
    // the previous iteration's, across the resume from the checkpoint's.
    let mut lr = 1e-3f32;
    for x in &m {
        let want = adaptive(lr, f32_of(&x["kl"]));
        assert_eq!(
            f32_of(&x["learning_rate"]),
            want,
            "iteration {}: lr from {lr} with kl {}",
            x["iteration"],
            x["kl"]
        );
        lr = want;
    }
    let first_resumed = &m[3];
    assert_eq!(
        f32_of(&first_resumed["learning_rate"]),
        adaptive(ck_lr, f32_of(&first_resumed["kl"])),
        "the resumed run starts from the checkpoint's lr {ck_lr}"
    );
    assert!(
        first_resumed["wall_time_s"].as_f64().unwrap() >= ck1["wall_time_s"].as_f64().unwrap(),
        "wall time continues"
    );
    // Alpha and phase continue from the curriculum state the first run ended with.
    assert_eq!(f32_of(&first_resumed["alpha"]), f32_of(&cur1["alpha"]));
    assert_eq!(first_resumed["phase"], cur1["phase"]);

    let snapshot = std::fs::read_to_string(run_dir.join("config.toml")).unwrap();
    assert!(
        snapshot.contains("# resumed at iteration 3:"),
        "config.toml header: {snapshot}"
    );
    let snap: toml::Value = toml::from_str(&snapshot).unwrap();
    assert_eq!(
        snap["curriculum"]["gamma"].as_float(),
        cur1["config"]["gamma"].as_f64(),
        "config.toml's [curriculum] is the persisted one, not the resume's gamma 0.55"
    );
    assert_ne!(snap["curriculum"]["gamma"].as_float(), Some(0.55));
    assert_eq!(
        snap["run"]["keep_checkpoints"].as_integer(),
        Some(7),
        "the other sections are the resume's config"
    );

    let cur2 = read_json(&run_dir.join("curriculum.json"));
    assert_eq!(
        cur2["iteration"].as_u64(),
        Some(6),
        "curriculum after resume: {cur2}"
    );
    assert_eq!(
        cur2["phase_iterations"].as_u64().unwrap(),
        cur1["phase_iterations"].as_u64().unwrap() + 3,
        "phase iterations continue: {cur1} -> {cur2}"
    );
    eprintln!("resume test: {:?}", t0.elapsed());
}
