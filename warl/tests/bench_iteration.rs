//! `warl bench iteration` end to end: real roles over Zenoh, the breakdown and the bound in
//! one JSON line; `--from` resumes a copy of a run (here a 3-iteration `warl train`) and
//! leaves the original untouched.

mod common;

use std::time::Duration;

use common::*;

fn num(v: &serde_json::Value, path: &str) -> f64 {
    let mut x = v;
    for k in path.split('.') {
        x = &x[k];
    }
    x.as_f64()
        .unwrap_or_else(|| panic!("{path} is not a number in {v}"))
}

#[test]
fn bench_iteration_reports_the_breakdown_and_the_bound() {
    let tmp = TempDir::new("bench-iteration");
    let cfg = train_config(tmp.path(), "train.toml", &small_nets());
    let cfg = cfg.display().to_string();
    let bench = |extra: &[&str]| {
        let mut a = vec![
            "bench",
            "iteration",
            "--config",
            &cfg,
            "--task",
            "reach",
            "--envs",
            "4",
            "--actors",
            "2",
            "--iterations",
            "2",
            "--warmup",
            "1",
            "--sim-seconds",
            "0.3",
            "--json",
        ];
        a.extend_from_slice(extra);
        let r = warl(&args(&a), tmp.path(), Duration::from_secs(90));
        assert!(r.status.success(), "bench iteration failed:\n{}", r.stderr);
        let line = r.stdout.lines().last().expect("a JSON line").to_string();
        serde_json::from_str::<serde_json::Value>(&line).expect("JSON")
    };

    let v = bench(&[]);
    assert_eq!(v["env_steps_per_iteration"], 48 * 4 * 2);
    let p = &v["phases"]["joint_wrench"];
    assert_eq!(p["iterations"], 2, "{v}");
    for path in [
        "collect_s",
        "learn_s",
        "collect.actor.physics_s",
        "collect.actor.policy_forward_s",
        "learn.forward_backward_s",
        "bound.collect_s",
        "bound.learn_s",
        "ratio.total",
    ] {
        let x = num(p, path);
        assert!(x.is_finite() && x > 0.0, "{path} = {x}");
    }
    assert!(num(p, "collect.actor.env_step_s") <= num(p, "collect.actor.collect_s"));
    assert!((num(p, "total_s") - num(p, "collect_s") - num(p, "learn_s")).abs() < 1e-9);
    assert!((num(p, "ratio.learn") - num(p, "learn_s") / num(p, "bound.learn_s")).abs() < 1e-9);

    // --from: a copy of a trained run resumes at its iteration.
    let runs = tmp.join("runs");
    let r = warl(
        &args(&[
            "train",
            "--run",
            "src",
            "--runs-dir",
            &runs.display().to_string(),
            "--config",
            &cfg,
            "--task",
            "reach",
            "--iterations",
            "3",
            "--envs",
            "4",
            "--actors",
            "1",
            "--no-progress",
        ]),
        tmp.path(),
        Duration::from_secs(60),
    );
    assert!(r.status.success(), "train failed:\n{}", r.stderr);
    let src = runs.join("src");
    let before = std::fs::read(src.join("metrics.jsonl")).unwrap();
    let v = bench(&["--from", &src.display().to_string()]);
    assert_eq!(v["start_iteration"], 3, "{v}");
    assert_eq!(v["phases"]["joint_wrench"]["iterations"], 2, "{v}");
    assert_eq!(
        std::fs::read(src.join("metrics.jsonl")).unwrap(),
        before,
        "the original run is not touched"
    );

    // Bad input names the flag.
    let r = warl(
        &args(&[
            "bench",
            "iteration",
            "--from",
            &tmp.join("nothing").display().to_string(),
        ]),
        tmp.path(),
        Duration::from_secs(30),
    );
    assert!(!r.status.success());
    assert!(r.stderr.contains("--from"), "{}", r.stderr);
}
