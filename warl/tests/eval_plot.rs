//! End to end: a short `warl train`, then `warl eval` of its checkpoint and `warl plot` of
//! its metrics.

mod common;

use std::time::{Duration, Instant};

use common::*;

#[test]
fn train_then_eval_and_plot() {
    let t0 = Instant::now();
    let tmp = TempDir::new("eval-plot");
    let cfg = train_config(tmp.path(), "train.toml", &small_nets());
    let runs = tmp.join("runs");
    let run_dir = runs.join("e");
    let r = warl(
        &args(&[
            "train",
            "--run",
            "e",
            "--runs-dir",
            &runs.display().to_string(),
            "--config",
            &cfg.display().to_string(),
            "--task",
            "reach",
            "--robot",
            "go2",
            "--iterations",
            "3",
            "--envs",
            "4",
            "--actors",
            "1",
            "--no-progress",
        ]),
        tmp.path(),
        Duration::from_secs(45),
    );
    assert!(r.status.success(), "train failed:\n{}", r.stderr);
    eprintln!("train: {:?}", r.wall);

    let dir = run_dir.display().to_string();
    let eval_with = |checkpoint: &str, extra: &[&str]| {
        let mut a = vec![
            "eval",
            "--checkpoint",
            checkpoint,
            "--task",
            "reach",
            "--robot",
            "go2",
            "--episodes",
            "20",
            "--envs",
            "20",
            "--json",
        ];
        a.extend_from_slice(extra);
        warl(&args(&a), tmp.path(), Duration::from_secs(50))
    };
    let r = eval_with(&dir, &["--alpha", "0"]);
    assert!(r.status.success(), "eval failed:\n{}", r.stderr);
    eprintln!("eval: {:?}", r.wall);
    let j: serde_json::Value = serde_json::from_str(r.stdout.trim())
        .unwrap_or_else(|e| panic!("eval --json printed no JSON object ({e}):\n{}", r.stdout));
    let s = j["success_rate"].as_f64().expect("success_rate");
    assert!((0.0..=1.0).contains(&s), "{j}");
    assert_eq!(j["episodes"].as_u64(), Some(20), "{j}");
    assert_eq!(j["checkpoint_iteration"].as_u64(), Some(3), "{j}");
    assert_eq!(j["alpha"].as_f64(), Some(0.0), "{j}");
    let (g, st) = (
        j["goal_episodes"].as_u64().unwrap(),
        j["stay_episodes"].as_u64().unwrap(),
    );
    assert_eq!(g + st, 20, "{j}");

    // The learner mirrors metrics.jsonl into a TensorBoard event file.
    let events: Vec<_> = std::fs::read_dir(&run_dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| {
            e.file_name()
                .to_string_lossy()
                .starts_with("events.out.tfevents.")
        })
        .collect();
    assert_eq!(events.len(), 1, "one TensorBoard event file expected");
    assert!(
        events[0].metadata().unwrap().len() > 100,
        "event file is empty"
    );

    // Every checkpoint carries its own record, so an older one can be evaluated exactly.
    let ck3 = run_dir.join("checkpoints/checkpoint_000003.json");
    let r = eval_with(&ck3.display().to_string(), &[]);
    assert!(
        r.status.success(),
        "eval of {} failed:\n{}",
        ck3.display(),
        r.stderr
    );
    let j: serde_json::Value = serde_json::from_str(r.stdout.trim()).unwrap();
    assert_eq!(j["checkpoint_iteration"].as_u64(), Some(3), "{j}");
    // Sampled actions, as in training.
    let r = eval_with(&dir, &["--stochastic"]);
    assert!(
        r.status.success(),
        "eval --stochastic failed:\n{}",
        r.stderr
    );
    let j: serde_json::Value = serde_json::from_str(r.stdout.trim()).unwrap();
    assert_eq!(j["stochastic"].as_bool(), Some(true), "{j}");
    assert_eq!(j["episodes"].as_u64(), Some(20), "{j}");
    // Start-velocity noise: reported in the JSON; out of range is an error naming the flag.
    let r = eval_with(&dir, &["--reset-velocity-noise", "0.3"]);
    assert!(
        r.status.success(),
        "eval --reset-velocity-noise failed:\n{}",
        r.stderr
    );
    let j: serde_json::Value = serde_json::from_str(r.stdout.trim()).unwrap();
    let v = j["reset_velocity_noise_m_s"]
        .as_f64()
        .expect("reset_velocity_noise_m_s");
    assert!((v - 0.3).abs() < 1e-6, "{j}");
    // Replaying the saved wrench: three iterations saved none, which is an error naming it;
    // and the replay cannot be combined with the wrench policy.
    for (extra, want) in [
        (&["--replay", "0.5"][..], "saved wrench"),
        (
            &["--replay", "0.5", "--alpha", "0.5"][..],
            "--replay excludes --alpha",
        ),
        (&["--replay", "1.5"][..], "--replay"),
        (
            &["--reset-velocity-noise", "7"][..],
            "--reset-velocity-noise",
        ),
    ] {
        let r = eval_with(&dir, extra);
        assert!(!r.status.success(), "{extra:?} should fail");
        assert!(
            r.stderr.contains(want),
            "{extra:?}: expected `{want}` in:\n{}",
            r.stderr
        );
        assert!(!r.stderr.contains("panicked"), "{}", r.stderr);
    }
    // A pruned (or mistyped) checkpoint file is named as such, not as a guessed latest.json.
    let gone = run_dir.join("checkpoints/checkpoint_999999.json");
    let r = eval_with(&gone.display().to_string(), &[]);
    assert!(!r.status.success());
    assert!(
        r.stderr.contains("checkpoint_999999.json does not exist"),
        "{}",
        r.stderr
    );

    // Fig. 4: --trace writes robot 0's first episode, one line per policy step (reach: 4 s
    // at 50 Hz); `plot --trace` draws it; the eval's own figures are unchanged by tracing.
    let trace = tmp.join("trace.jsonl");
    let r = eval_with(
        &dir,
        &["--alpha", "0.5", "--trace", &trace.display().to_string()],
    );
    assert!(r.status.success(), "eval --trace failed:\n{}", r.stderr);
    let traced: serde_json::Value = serde_json::from_str(r.stdout.trim()).unwrap();
    let r = eval_with(&dir, &["--alpha", "0.5"]);
    let untraced: serde_json::Value = serde_json::from_str(r.stdout.trim()).unwrap();
    assert_eq!(traced, untraced, "tracing changes nothing the eval reports");
    let steps = read_jsonl(&trace);
    // One line per policy step of the episode: 200 at 50 Hz unless it ended early.
    assert!(
        !steps.is_empty() && steps.len() <= 200,
        "{} lines",
        steps.len()
    );
    for (i, s) in steps.iter().enumerate() {
        assert_eq!(s["step"].as_u64(), Some(i as u64), "{s}");
        assert_eq!(s["joint_targets"].as_array().unwrap().len(), 12, "{s}");
        assert_eq!(s["wrench_source"], "policy", "{s}");
        // The raw o_prop the policy read (31 values on the Go2) and the base position: what
        // the MuJoCo runner's --trace writes too.
        assert_eq!(s["o_prop"].as_array().unwrap().len(), 31, "{s}");
        let p = s["base_pos_m"].as_array().unwrap();
        assert_eq!(p.len(), 3, "{s}");
        assert_eq!(p[2].as_f64(), s["base_height_m"].as_f64(), "{s}");
        let f = s["force_n"].as_array().unwrap();
        let norm = f
            .iter()
            .map(|x| x.as_f64().unwrap().powi(2))
            .sum::<f64>()
            .sqrt();
        // eq. (6): |f| <= alpha f_max per axis (Go2: 1000 N), so well under sqrt(3) x 500 N.
        assert!(norm <= 0.5 * 1000.0 * 3f64.sqrt() + 1e-3, "{s}");
        assert!(
            ["stance", "flight"].contains(&s["phase"].as_str().unwrap()),
            "{s}"
        );
        // N_contact: the Go2's non-foot collision shapes (trunk, thighs, calves) on the ground.
        assert!(s["link_contacts"].as_u64().is_some_and(|n| n <= 9), "{s}");
    }
    assert!(steps
        .iter()
        .any(|s| s["force_n"] != serde_json::json!([0.0, 0.0, 0.0])));
    let png = tmp.join("fig4.png");
    let r = warl(
        &args(&[
            "plot",
            "--trace",
            &trace.display().to_string(),
            "--out",
            &png.display().to_string(),
        ]),
        tmp.path(),
        Duration::from_secs(30),
    );
    assert!(r.status.success(), "plot --trace failed:\n{}", r.stderr);
    assert_eq!(&std::fs::read(&png).unwrap()[..8], b"\x89PNG\r\n\x1a\n");
    std::fs::write(&trace, "{\"step\": 0}\n").unwrap();
    let r = warl(
        &args(&["plot", "--trace", &trace.display().to_string()]),
        tmp.path(),
        Duration::from_secs(30),
    );
    assert!(
        !r.status.success() && r.stderr.contains("--trace"),
        "{}",
        r.stderr
    );
    assert!(!r.stderr.contains("panicked"), "{}", r.stderr);

    let r = warl(&args(&["plot", &dir]), tmp.path(), Duration::from_secs(30));
    assert!(r.status.success(), "plot failed:\n{}", r.stderr);
    eprintln!("plot: {:?}", r.wall);
    for name in ["learning.png", "reward_terms.png", "success_alpha.png"] {
        let p = run_dir.join(name);
        let bytes = std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        assert!(bytes.len() > 1000, "{name}: only {} bytes", bytes.len());
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{name} is not a PNG");
    }
    let summary = read_json(&run_dir.join("summary.json"));
    let lines = metrics(&run_dir);
    assert_eq!(
        summary["iterations"].as_u64(),
        Some(lines.len() as u64),
        "{summary}"
    );
    let steps: u64 = lines.iter().map(|x| x["env_steps"].as_u64().unwrap()).sum();
    assert_eq!(summary["env_steps"].as_u64(), Some(steps), "{summary}");
    let rows = summary["phases"].as_array().expect("phases");
    let covered: u64 = rows.iter().map(|p| p["iterations"].as_u64().unwrap()).sum();
    assert_eq!(
        covered,
        lines.len() as u64,
        "every iteration in one phase row: {summary}"
    );
    assert_eq!(rows[0]["phase"], lines[0]["phase"], "{summary}");
    // A run without metrics is an error, not a panic or an empty figure.
    let empty = tmp.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let r = warl(
        &args(&["plot", &empty.display().to_string()]),
        tmp.path(),
        Duration::from_secs(20),
    );
    assert!(!r.status.success());
    assert!(!r.stderr.contains("panicked"), "{}", r.stderr);
    eprintln!("eval/plot test: {:?}", t0.elapsed());
}
