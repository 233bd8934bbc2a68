//! Configuration and CLI errors name the offending key or flag, exit non-zero, never panic.

mod common;

use std::time::Duration;

use common::*;

fn expect_error(tmp: &TempDir, argv: &[String], needle: &str) {
    let r = warl(argv, tmp.path(), Duration::from_secs(20));
    let cmd = argv.join(" ");
    assert!(
        !r.status.success(),
        "`warl {cmd}` should fail\n{}",
        r.stderr
    );
    assert!(
        r.status.code().is_some_and(|c| c != 0),
        "`warl {cmd}`: exit {} (killed by a signal?)",
        r.status
    );
    assert!(
        !r.stderr.contains("panicked"),
        "`warl {cmd}` panicked:\n{}",
        r.stderr
    );
    assert!(
        r.stderr.contains(needle),
        "`warl {cmd}`: stderr does not name `{needle}`:\n{}",
        r.stderr
    );
}

fn train_with(tmp: &TempDir, cfg: &std::path::Path, extra: &[&str]) -> Vec<String> {
    let mut a = args(&[
        "train",
        "--runs-dir",
        &tmp.join("runs").display().to_string(),
        "--config",
        &cfg.display().to_string(),
        "--iterations",
        "1",
        "--envs",
        "2",
        "--actors",
        "1",
        "--no-progress",
    ]);
    a.extend(args(extra));
    a
}

#[test]
fn train_config_errors_name_the_key() {
    let tmp = TempDir::new("cli-config");
    let cases: Vec<(&str, (&str, toml::Value), &str)> = vec![
        (
            "unknown-run-key",
            ("run.frobnicate", toml::Value::Integer(1)),
            "frobnicate",
        ),
        (
            "unknown-ppo-key",
            ("ppo.wobble_factor", toml::Value::Float(0.5)),
            "wobble_factor",
        ),
        (
            "unknown-section",
            ("bogus_section.x", toml::Value::Integer(1)),
            "bogus_section",
        ),
        (
            "clip-negative",
            ("ppo.clip_param", toml::Value::Integer(-1)),
            "clip_param",
        ),
        (
            "clip-negative-float",
            ("ppo.clip_param", toml::Value::Float(-1.0)),
            "clip_param",
        ),
        (
            "envs-zero",
            ("run.envs_per_actor", toml::Value::Integer(0)),
            "envs_per_actor",
        ),
        ("lam-range", ("ppo.lam", toml::Value::Float(1.5)), "lam"),
        (
            "timeout-zero",
            ("run.rollout_timeout_s", toml::Value::Float(0.0)),
            "rollout_timeout_s",
        ),
        (
            // TOML's inf, and a finite wait beyond what a Duration holds: errors, not panics.
            "timeout-inf",
            ("run.rollout_timeout_s", toml::Value::Float(f64::INFINITY)),
            "rollout_timeout_s",
        ),
        (
            "curriculum-wait-huge",
            ("run.curriculum_wait_s", toml::Value::Float(1e20)),
            "curriculum_wait_s",
        ),
        (
            "republish-zero",
            ("run.republish_after_s", toml::Value::Float(0.0)),
            "republish_after_s",
        ),
        (
            "hidden-zero",
            (
                "policy.actor_hidden",
                toml::Value::Array(vec![toml::Value::Integer(0)]),
            ),
            "actor_hidden",
        ),
        (
            "odometry-source",
            ("distill.odometry", toml::Value::String("gps".into())),
            "odometry",
        ),
        (
            "curriculum-mode",
            ("curriculum.mode", toml::Value::String("nope".into())),
            "mode",
        ),
        (
            "wrong-type",
            ("run.seed", toml::Value::String("one".into())),
            "seed",
        ),
    ];
    for (name, (key, val), needle) in cases {
        let cfg = train_config(tmp.path(), &format!("{name}.toml"), &[(key, val)]);
        expect_error(&tmp, &train_with(&tmp, &cfg, &[]), needle);
    }
    // A config file that does not exist names its path.
    let missing = tmp.join("missing.toml");
    expect_error(&tmp, &train_with(&tmp, &missing, &[]), "missing.toml");
    // Nothing was trained.
    assert!(!tmp.join("runs/default/metrics.jsonl").exists());
}

#[test]
fn cli_errors_name_the_flag_or_value() {
    let tmp = TempDir::new("cli-flags");
    let cfg = train_config(tmp.path(), "ok.toml", &[]);
    let t = |extra: &[&str]| train_with(&tmp, &cfg, extra);
    expect_error(&tmp, &t(&["--robot", "nosuchbot"]), "nosuchbot");
    expect_error(&tmp, &t(&["--robot", "nosuchbot"]), "robot");
    expect_error(&tmp, &t(&["--task", "nosuchtask"]), "nosuchtask");
    expect_error(&tmp, &t(&["--task", "nosuchtask"]), "task");
    expect_error(&tmp, &t(&["--mode", "bogus"]), "--mode");
    expect_error(&tmp, &t(&["--envs", "0"]), "--envs");
    expect_error(&tmp, &t(&["--actors", "0"]), "--actors");
    expect_error(&tmp, &t(&["--run", "bad/name"]), "--run");
    expect_error(&tmp, &t(&["--iterations", "many"]), "--iterations");

    // The separate roles take the same run flags; `--mode` is the curriculum mode there too,
    // the Zenoh mode is `--zenoh-mode`.
    let runs = tmp.join("runs").display().to_string();
    let connect = format!("tcp/127.0.0.1:{}", free_port());
    for role in ["learner", "curriculum", "actor"] {
        let base = |extra: &[&str]| {
            let mut a = args(&[role, "--runs-dir", &runs, "--connect", &connect]);
            a.extend(args(extra));
            a
        };
        expect_error(&tmp, &base(&["--mode", "bogus"]), "--mode");
        expect_error(&tmp, &base(&["--mode", "client"]), "--mode");
        expect_error(&tmp, &base(&["--task", "nosuchtask"]), "nosuchtask");
        expect_error(&tmp, &base(&["--robot", "nosuchbot"]), "nosuchbot");
        expect_error(&tmp, &base(&["--zenoh-mode", "bogus"]), "--zenoh-mode");
        expect_error(&tmp, &base(&["--connect", "not an endpoint"]), "connect");
    }
    // A role started without --resume on a run that has saved state refuses, and the state
    // stays as it was (a fresh curriculum would save over alpha, the phase and W_saved).
    let run_dir = tmp.join("runs/default");
    std::fs::create_dir_all(run_dir.join("checkpoints")).unwrap();
    std::fs::write(run_dir.join("curriculum.json"), "{\"saved\": true}").unwrap();
    std::fs::write(run_dir.join("checkpoints/latest.json"), "{}").unwrap();
    for role in ["curriculum", "learner"] {
        let a = args(&[role, "--runs-dir", &runs, "--connect", &connect]);
        expect_error(&tmp, &a, "pass --resume");
    }
    let read = |f: &str| std::fs::read_to_string(run_dir.join(f)).unwrap();
    assert_eq!(read("curriculum.json"), "{\"saved\": true}");
    assert_eq!(read("checkpoints/latest.json"), "{}");
    std::fs::remove_dir_all(&run_dir).unwrap();
    expect_error(
        &tmp,
        &args(&["actor", "--runs-dir", &runs, "--id", "a/b"]),
        "--id",
    );
    expect_error(
        &tmp,
        &args(&["router", "--zenoh-mode", "bogus"]),
        "--zenoh-mode",
    );
    expect_error(&tmp, &args(&["router", "--listen", "nonsense"]), "listen");
}
