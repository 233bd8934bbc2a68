//! `warl distill` end to end: a short `warl train` gives a teacher, DAgger fits a student
//! pi_s(a | o_prop history) to it, and `warl eval` runs the student; bad inputs are errors
//! naming what is wrong.

mod common;

use std::time::{Duration, Instant};

use common::*;

#[test]
fn distill_a_student_from_a_trained_teacher_and_evaluate_it() {
    let t0 = Instant::now();
    let tmp = TempDir::new("distill");
    let mut over = small_nets();
    let int = |v: i64| toml::Value::Integer(v);
    over.push(("distill.hidden", toml::Value::Array(vec![int(64), int(64)])));
    over.push(("distill.envs", int(16)));
    over.push(("distill.steps_per_iteration", int(24)));
    over.push(("distill.minibatch", int(128)));
    over.push(("distill.epochs", int(4)));
    over.push(("distill.history", int(3)));
    over.push(("distill.beta_iterations", int(2)));
    let cfg = train_config(tmp.path(), "train.toml", &over)
        .display()
        .to_string();
    let runs = tmp.join("runs");
    let r = warl(
        &args(&[
            "train",
            "--run",
            "t",
            "--runs-dir",
            &runs.display().to_string(),
            "--config",
            &cfg,
            "--task",
            "reach",
            "--iterations",
            "2",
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
    let teacher = runs.join("t").display().to_string();
    let out = tmp.join("student");
    let distill_on = |task: &str, extra: &[&str]| {
        let mut a = args(&[
            "distill",
            "--teacher",
            &teacher,
            "--task",
            task,
            "--config",
            &cfg,
            "--out",
            &out.display().to_string(),
            "--no-progress",
        ]);
        a.extend(args(extra));
        warl(&a, tmp.path(), Duration::from_secs(60))
    };
    let distill = |extra: &[&str]| distill_on("reach", extra);

    let r = distill(&["--iterations", "6"]);
    assert!(r.status.success(), "distill failed:\n{}", r.stderr);
    let lines = read_jsonl(&out.join("distill.jsonl"));
    assert_eq!(lines.len(), 6);
    let loss = |i: usize| lines[i]["loss_new"].as_f64().unwrap();
    eprintln!(
        "loss on new states: {:?}",
        (0..6).map(loss).collect::<Vec<_>>()
    );
    // The untrained student's error on the teacher's labels, against its error on fresh
    // states after five iterations of regression (while it acts itself: beta 0 from 2).
    assert!(
        loss(5) < 0.5 * loss(0),
        "DAgger must fit the teacher: {} -> {}",
        loss(0),
        loss(5)
    );
    assert_eq!(lines[0]["beta"].as_f64(), Some(1.0));
    assert_eq!(lines[2]["beta"].as_f64(), Some(0.0));
    let meta = read_json(&out.join("student.json"));
    assert_eq!(meta["format"], "warl-student-v1", "{meta}");
    // reach on the Go2: o_prop = omega, g, e_dof, qdot, phi = 3 + 3 + 12 + 12 + 1.
    assert_eq!(meta["dims"]["prop_dim"].as_u64(), Some(31), "{meta}");
    assert_eq!(meta["dims"]["history"].as_u64(), Some(3), "{meta}");
    // ... and the command (goal offset), as a real robot is given it.
    assert_eq!(meta["dims"]["command_dim"].as_u64(), Some(3), "{meta}");
    assert_eq!(meta["normalizer"]["mean"].as_array().unwrap().len(), 31);
    assert_eq!(meta["iterations"].as_u64(), Some(6));
    assert_eq!(
        (meta["task"].as_str(), meta["robot"].as_str()),
        (Some("reach"), Some("go2"))
    );
    // Without --task / --robot the teacher run's (run.json) are used.
    let out2 = tmp.join("student2").display().to_string();
    let r = warl(
        &args(&[
            "distill",
            "--teacher",
            &teacher,
            "--config",
            &cfg,
            "--out",
            &out2,
            "--iterations",
            "1",
            "--solver-iterations",
            "3",
            "--no-progress",
        ]),
        tmp.path(),
        Duration::from_secs(30),
    );
    assert!(r.status.success(), "distill without --task:\n{}", r.stderr);
    let meta2 = read_json(&tmp.join("student2/student.json"));
    assert_eq!(meta2["task"], "reach", "{meta2}");
    // --solver-iterations is recorded, and the teacher's (configs/sim.toml's 4) otherwise.
    assert_eq!(meta2["solver_iterations"].as_u64(), Some(3), "{meta2}");
    assert_eq!(meta["solver_iterations"].as_u64(), Some(4), "{meta}");

    let eval = |checkpoint: &str, extra: &[&str]| {
        let mut a = args(&[
            "eval",
            "--checkpoint",
            checkpoint,
            "--task",
            "reach",
            "--episodes",
            "8",
            "--envs",
            "8",
            "--json",
        ]);
        a.extend(args(extra));
        warl(&a, tmp.path(), Duration::from_secs(30))
    };
    let student = out.display().to_string();
    let r = eval(&student, &[]);
    assert!(
        r.status.success(),
        "eval of the student failed:\n{}",
        r.stderr
    );
    let rep: serde_json::Value = serde_json::from_str(r.stdout.trim().lines().last().unwrap())
        .unwrap_or_else(|e| panic!("eval JSON: {e}: {}", r.stdout));
    assert_eq!(rep["episodes"].as_u64(), Some(8), "{rep}");
    assert_eq!(rep["alpha"].as_f64(), Some(0.0), "{rep}");
    assert_eq!(rep["distill_iterations"].as_u64(), Some(6), "{rep}");
    assert_eq!(
        rep["checkpoint_iteration"].as_u64(),
        Some(2),
        "the teacher's: {rep}"
    );
    // The solver the student was distilled at: the teacher's, or its own --solver-iterations.
    assert_eq!(rep["solver_iterations"].as_u64(), Some(4), "{rep}");
    let r = eval(&out2, &[]);
    assert!(r.status.success(), "eval of student2:\n{}", r.stderr);
    let rep2: serde_json::Value =
        serde_json::from_str(r.stdout.trim().lines().last().unwrap()).unwrap();
    assert_eq!(rep2["solver_iterations"].as_u64(), Some(3), "{rep2}");

    // --teacher: the student's imitation error on its own states, in windows of 25 steps
    // (reach episodes are 4 s = 200 steps: at most eight windows), the DAgger loss's units.
    let r = eval(&student, &["--teacher", &teacher]);
    assert!(r.status.success(), "eval --teacher:\n{}", r.stderr);
    let rep: serde_json::Value =
        serde_json::from_str(r.stdout.trim().lines().last().unwrap()).unwrap();
    let im = &rep["imitation"];
    let mse = im["mse"].as_f64().unwrap();
    assert!(mse.is_finite() && mse > 0.0, "{rep}");
    assert_eq!(im["window_steps"].as_u64(), Some(25), "{rep}");
    let windows = im["window_mse"].as_array().unwrap();
    assert!(!windows.is_empty() && windows.len() <= 8, "{rep}");
    assert!(im["steps"].as_u64().unwrap() >= 8, "{rep}");

    // A student's episode traces too (no wrench; the o_prop it read, for sim2sim's --trace).
    let trace = tmp.path().join("student-trace.jsonl");
    let r = eval(&student, &["--trace", &trace.display().to_string()]);
    assert!(
        r.status.success(),
        "eval --trace of the student:\n{}",
        r.stderr
    );
    let lines = read_jsonl(&trace);
    assert!(
        !lines.is_empty() && lines.len() <= 200,
        "{} lines",
        lines.len()
    );
    for l in &lines {
        assert_eq!(l["wrench_source"], "none", "{l}");
        assert_eq!(l["o_prop"].as_array().unwrap().len(), 31, "{l}");
        // Its command slot: with o_prop, all it read.
        assert_eq!(l["command"].as_array().unwrap().len(), 3, "{l}");
        assert!(l.get("teacher_actions").is_none(), "{l}");
    }
    // Beside its teacher, the teacher acting: each row holds the teacher's label, and the
    // targets stepped are the teacher's (its actions through eq. (2)), not the student's.
    let r = eval(
        &student,
        &[
            "--trace",
            &trace.display().to_string(),
            "--teacher",
            &teacher,
            "--teacher-acts",
        ],
    );
    assert!(
        r.status.success(),
        "eval --trace --teacher-acts:\n{}",
        r.stderr
    );
    let lines = read_jsonl(&trace);
    let floats = |v: &serde_json::Value| -> Vec<f64> {
        v.as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect()
    };
    for l in &lines {
        let (own, label) = (floats(&l["joint_actions"]), floats(&l["teacher_actions"]));
        assert_eq!((own.len(), label.len()), (12, 12), "{l}");
        assert_ne!(own, label, "the student's actions and the teacher's: {l}");
    }

    // --init: go on from the student for two more iterations, beta already 0.
    let more = tmp.join("student-more");
    let distill_to = |dir: &std::path::Path, extra: &[&str]| {
        let mut a = args(&[
            "distill",
            "--teacher",
            &teacher,
            "--task",
            "reach",
            "--config",
            &cfg,
            "--out",
            &dir.display().to_string(),
            "--no-progress",
        ]);
        a.extend(args(extra));
        warl(&a, tmp.path(), Duration::from_secs(60))
    };
    let r = distill_to(&more, &["--init", &student, "--iterations", "2"]);
    assert!(r.status.success(), "distill --init:\n{}", r.stderr);
    let lines = read_jsonl(&more.join("distill.jsonl"));
    let its: Vec<u64> = lines
        .iter()
        .map(|l| l["iteration"].as_u64().unwrap())
        .collect();
    assert_eq!(its, [6, 7], "{lines:?}");
    assert!(
        lines.iter().all(|l| l["beta"].as_f64() == Some(0.0)),
        "{lines:?}"
    );
    // It starts where the student was: its error on the first new states is the student's
    // own level, not an untrained network's (loss(0) above).
    let first_loss = lines[0]["loss_new"].as_f64().unwrap();
    assert!(
        first_loss < 0.5 * loss(0),
        "{first_loss} against {}",
        loss(0)
    );
    let meta_more = read_json(&more.join("student.json"));
    assert_eq!(meta_more["iterations"].as_u64(), Some(8), "{meta_more}");
    // --init goes on at the solver iterations the student was distilled at (student2's 3),
    // not at the teacher's 4.
    let r = distill_to(
        &tmp.join("student2-more"),
        &["--init", &out2, "--iterations", "1"],
    );
    assert!(r.status.success(), "distill --init student2:\n{}", r.stderr);
    let meta2_more = read_json(&tmp.join("student2-more/student.json"));
    assert_eq!(
        meta2_more["solver_iterations"].as_u64(),
        Some(3),
        "{meta2_more}"
    );
    for (what, r, want) in [
        (
            "--init of another shape",
            distill_to(
                &tmp.join("student-h2"),
                &["--init", &student, "--history", "2", "--iterations", "1"],
            ),
            "warm start",
        ),
        (
            "--init that is not a student",
            distill_to(
                &tmp.join("student-x"),
                &["--init", &teacher, "--iterations", "1"],
            ),
            "--init ",
        ),
    ] {
        assert!(!r.status.success(), "{what}: must fail");
        assert!(
            r.stderr.contains(want),
            "{what}: want {want:?} in:\n{}",
            r.stderr
        );
        assert!(
            !r.stderr.contains("panicked"),
            "{what}: panicked:\n{}",
            r.stderr
        );
    }

    // --ensemble: students acting as one, their joint actions averaged. The student with itself
    // is the student alone, to the bit; with another student (student-more), the first step's
    // actions (both start from the same settled state) are the mean of each one's own.
    let report = |r: &Run| -> serde_json::Value {
        assert!(r.status.success(), "eval:\n{}", r.stderr);
        serde_json::from_str(r.stdout.trim().lines().last().unwrap()).unwrap()
    };
    let alone = report(&eval(&student, &[]));
    let twice = report(&eval(&student, &["--ensemble", &student]));
    for k in ["success_rate", "mean_return", "mean_final_position_error_m"] {
        assert_eq!(alone[k], twice[k], "{k}: {alone} against {twice}");
    }
    assert_eq!(
        twice["ensemble"].as_array().map(Vec::len),
        Some(1),
        "{twice}"
    );
    assert!(alone.get("ensemble").is_none(), "{alone}");
    let more_s = more.display().to_string();
    let first_actions = |checkpoint: &str, extra: &[&str]| -> Vec<f64> {
        let path = tmp.path().join("first.jsonl");
        let mut a = vec!["--trace", path.to_str().unwrap()];
        a.extend_from_slice(extra);
        report(&eval(checkpoint, &a));
        floats(&read_jsonl(&path)[0]["joint_actions"])
    };
    let (a, b) = (first_actions(&student, &[]), first_actions(&more_s, &[]));
    let both = first_actions(&student, &["--ensemble", &more_s]);
    assert_ne!(a, b, "two different students");
    for ((x, y), m) in a.iter().zip(&b).zip(&both) {
        assert!(((x + y) / 2.0 - m).abs() < 1e-5, "{a:?} {b:?} {both:?}");
    }

    // Bad input: named, no panic, nothing saved lost.
    let before = std::fs::read(out.join("student.safetensors")).unwrap();
    for (what, r, want) in [
        (
            "student with --alpha",
            eval(&student, &["--alpha", "0.5"]),
            "student has no wrench",
        ),
        (
            "--teacher on a joint policy",
            eval(&teacher, &["--teacher", &teacher]),
            "--teacher: the checkpoint is a joint policy",
        ),
        (
            "--teacher that is a student",
            eval(&student, &["--teacher", &student]),
            "is a student; give the run directory of its teacher",
        ),
        (
            "--ensemble on a joint policy",
            eval(&teacher, &["--ensemble", &student]),
            "an ensemble is of `warl distill` students",
        ),
        (
            "--ensemble member that is a joint policy",
            eval(&student, &["--ensemble", &teacher]),
            "not a `warl distill` student",
        ),
        (
            "--history 0",
            distill(&["--history", "0"]),
            "distill.history",
        ),
        (
            "teacher on another task",
            distill_on("backflip", &[]),
            "the policy expects obs",
        ),
        (
            "a teacher that does not exist",
            warl(
                &args(&[
                    "distill",
                    "--teacher",
                    &tmp.join("no-such-run").display().to_string(),
                    "--out",
                    &tmp.join("student3").display().to_string(),
                    "--no-progress",
                ]),
                tmp.path(),
                Duration::from_secs(30),
            ),
            "--teacher: ",
        ),
        (
            "an --out that holds a student",
            distill(&["--iterations", "1"]),
            "already holds a student",
        ),
        (
            "a corrupt student",
            {
                let bad = tmp.join("bad-student");
                std::fs::create_dir_all(&bad).unwrap();
                std::fs::copy(out.join("student.json"), bad.join("student.json")).unwrap();
                std::fs::write(bad.join("student.safetensors"), &before[..100]).unwrap();
                eval(&bad.display().to_string(), &[])
            },
            "student.safetensors",
        ),
    ] {
        assert!(!r.status.success(), "{what} must fail");
        assert!(r.stderr.contains(want), "{what}: {}", r.stderr);
        assert!(!r.stderr.contains("panicked"), "{what}: {}", r.stderr);
        assert!(
            !what.starts_with("a teacher") || !r.stderr.contains("--checkpoint"),
            "{what}: the error names the flag the user gave: {}",
            r.stderr
        );
    }
    assert_eq!(
        std::fs::read(out.join("student.safetensors")).unwrap(),
        before,
        "a refused distill leaves the saved student as it was"
    );
    eprintln!("distill test: {:?}", t0.elapsed());
}
