//! `warl eval --save-wrench` / `--replay-wrench` on the committed HurdleJump run: a W_saved
//! built from an eval's successful wrench-policy episodes (the curriculum's median and blend),
//! replayed open loop and with the frozen pi_w's closed-loop share (`--replay-feedback`); and
//! the errors for a missing alpha, a file that is no wrench and a share outside [0, 1].

mod common;

use std::path::{Path, PathBuf};
use std::time::Duration;

use common::*;

fn hurdle() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../results/hurdle-jump-go2-s4")
}

fn eval(tmp: &TempDir, extra: &[&str]) -> Run {
    let run = hurdle().display().to_string();
    let task = hurdle().join("task.toml").display().to_string();
    let mut a = vec![
        "eval",
        "--checkpoint",
        &run,
        "--task",
        &task,
        "--robot",
        "go2",
        "--episodes",
        "30",
        "--envs",
        "30",
        "--json",
    ];
    a.extend_from_slice(extra);
    warl(&args(&a), tmp.path(), Duration::from_secs(120))
}

#[test]
fn a_saved_wrench_file_is_written_and_replayed() {
    let tmp = TempDir::new("eval-wrench");
    let file = tmp.join("w.json");
    let f = file.display().to_string();
    let r = eval(&tmp, &["--alpha", "0.41", "--save-wrench", &f]);
    assert!(r.status.success(), "{}", r.stderr);
    let j: serde_json::Value = serde_json::from_str(r.stdout.trim()).unwrap();
    assert!(j["success_rate"].as_f64().unwrap() > 0.0, "{j}");
    let w = read_json(&file);
    let steps = w["steps"].as_array().unwrap();
    assert!(
        !steps.is_empty() && steps.len() <= 200,
        "{} steps",
        steps.len()
    );
    assert!(w["version"].as_u64().unwrap() >= 1, "{w}");
    // The applied wrench is bounded by alpha f_max per axis (eq. 6; Go2 f_max 1000 N).
    for s in steps {
        let s: Vec<f64> = s
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        assert_eq!(s.len(), 6);
        assert!(s[..3].iter().all(|x| x.abs() <= 410.0 + 1e-3), "{s:?}");
    }
    let r = eval(&tmp, &["--replay", "1.0", "--replay-wrench", &f]);
    assert!(r.status.success(), "{}", r.stderr);
    let j: serde_json::Value = serde_json::from_str(r.stdout.trim()).unwrap();
    assert_eq!(j["replay_scale"].as_f64(), Some(1.0), "{j}");
    assert_eq!(j["episodes"].as_u64(), Some(30), "{j}");
    // With the frozen pi_w's closed-loop share (replay_feedback), recorded in the JSON.
    let r = eval(
        &tmp,
        &[
            "--replay",
            "1.0",
            "--replay-wrench",
            &f,
            "--replay-feedback",
            "0.5",
        ],
    );
    assert!(r.status.success(), "{}", r.stderr);
    let j: serde_json::Value = serde_json::from_str(r.stdout.trim()).unwrap();
    assert_eq!(j["replay_feedback"].as_f64(), Some(0.5), "{j}");

    // Errors name the flag and the reason; nothing is written without a wrench policy.
    let other = tmp.join("none.json").display().to_string();
    let bad = tmp.join("bad.json");
    std::fs::write(&bad, r#"{"steps": 3}"#).unwrap();
    let bad = bad.display().to_string();
    for (extra, want) in [
        (
            vec!["--save-wrench", other.as_str()],
            "--save-wrench: needs --alpha",
        ),
        (
            vec!["--replay", "1.0", "--replay-wrench", bad.as_str()],
            "--replay-wrench",
        ),
        (vec!["--replay-wrench", f.as_str()], "--replay"),
        (vec!["--replay-feedback", "0.5"], "--replay"),
        (
            vec!["--replay", "1.0", "--replay-feedback", "1.5"],
            "--replay-feedback: must be in [0, 1]",
        ),
    ] {
        let r = eval(&tmp, &extra);
        assert!(!r.status.success(), "{extra:?} should fail");
        assert!(
            r.stderr.contains(want),
            "{extra:?}: `{want}` not in {}",
            r.stderr
        );
        assert!(!r.stderr.contains("panicked"), "{}", r.stderr);
    }
    assert!(!tmp.join("none.json").exists());
}
