//! `warl export` end to end: the committed HurdleJump student and joint policy written as ONNX,
//! loaded by tract (a real ONNX runtime, not warl's code), and run on 1000 random raw inputs
//! against warl's own forward (`--samples`); the metadata a robot-side runner needs; and the
//! errors for a file that is not a policy and a student without its normaliser.

mod common;

use std::path::{Path, PathBuf};
use std::time::Duration;

use common::*;
use tract_onnx::prelude::*;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn hurdle() -> PathBuf {
    repo().join("results/hurdle-jump-go2-s4")
}

fn student() -> PathBuf {
    hurdle().join("student")
}

/// `warl export` of `checkpoint` with 1000 samples; the .onnx path and the samples JSON.
fn export(tmp: &TempDir, checkpoint: &Path, name: &str) -> (PathBuf, serde_json::Value) {
    let out = tmp.join(format!("{name}.onnx"));
    let samples = tmp.join(format!("{name}-samples.json"));
    let task = hurdle().join("task.toml");
    let r = warl(
        &args(&[
            "export",
            "--checkpoint",
            &checkpoint.display().to_string(),
            "--task",
            &task.display().to_string(),
            "--out",
            &out.display().to_string(),
            "--samples",
            "1000",
            "--samples-out",
            &samples.display().to_string(),
        ]),
        tmp.path(),
        Duration::from_secs(120),
    );
    assert!(
        r.status.success(),
        "export failed: {}\n{}",
        r.stdout,
        r.stderr
    );
    (out, read_json(&samples))
}

fn floats(v: &serde_json::Value) -> Vec<f32> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap() as f32)
        .collect()
}

/// Tolerance on the raw actions, relative to max(1, |a|). Two f32 runtimes sum a 512-wide
/// layer in different orders, so they part by a few float epsilons of the largest partial sum;
/// the samples reach 3 std on every input at once and give actions up to ~40 (a deployed
/// policy's are within a few units). Measured on the s4 student: tract 1.16e-5, onnxruntime
/// 8.4e-6.
const ACTION_RTOL: f32 = 2e-5;
/// Tolerance on q_ref, the joint targets a robot is sent, absolute (the 1e-5): the
/// scaling by lambda_joint and the clip shrink the actions' rounding.
const Q_REF_ATOL: f32 = 1e-5;

/// Runs the file in tract on the samples' inputs; max |diff| of actions (relative to
/// max(1, |a|), see [`ACTION_RTOL`]) and of q_ref (absolute).
fn tract_vs_warl(onnx: &Path, s: &serde_json::Value) -> (f32, f32) {
    let names: Vec<String> = s["input_names"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_str().unwrap().to_string())
        .collect();
    let shapes: Vec<Vec<usize>> = s["input_shapes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| {
            v.as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_u64().unwrap() as usize)
                .collect()
        })
        .collect();
    let mut model = tract_onnx::onnx().model_for_path(onnx).unwrap();
    let mut inputs = TVec::new();
    for (i, (name, shape)) in names.iter().zip(&shapes).enumerate() {
        model = model
            .with_input_fact(i, f32::fact(shape.as_slice()).into())
            .unwrap();
        let data = floats(&s["inputs"][i]);
        let t = Tensor::from_shape(shape, &data).unwrap();
        inputs.push(t.into_tvalue());
        assert_eq!(
            model.input_outlets().unwrap().len(),
            names.len(),
            "inputs of the graph: {name}"
        );
    }
    let plan = model.into_optimized().unwrap().into_runnable().unwrap();
    let out = plan.run(inputs).unwrap();
    let actions = out[0].to_plain_array_view::<f32>().unwrap();
    let q_ref = out[1].to_plain_array_view::<f32>().unwrap();
    let (want_a, want_q) = (floats(&s["actions"]), floats(&s["q_ref"]));
    let n = s["n"].as_u64().unwrap() as usize;
    let nj = s["num_joints"].as_u64().unwrap() as usize;
    assert_eq!(actions.shape(), &[n, nj]);
    assert_eq!(q_ref.shape(), &[n, nj]);
    let da = actions
        .iter()
        .zip(&want_a)
        .map(|(a, b)| (a - b).abs() / b.abs().max(1.0))
        .fold(0.0f32, f32::max);
    let dq = q_ref
        .iter()
        .zip(&want_q)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    (da, dq)
}

/// A 2-iteration `warl distill` of the committed teacher with the default config plus
/// `overrides` (small nets, 8 robots, history 3), then a 2-episode `warl eval` of the student;
/// the student's directory.
fn distill_and_eval(tmp: &TempDir, overrides: &[(&str, toml::Value)]) -> PathBuf {
    let int = |v: i64| toml::Value::Integer(v);
    let mut all = vec![
        ("distill.hidden", toml::Value::Array(vec![int(32)])),
        ("distill.envs", int(8)),
        ("distill.steps_per_iteration", int(8)),
        ("distill.history", int(3)),
    ];
    all.extend(overrides.iter().cloned());
    let cfg = train_config(tmp.path(), "distill.toml", &all);
    let out = tmp.join("student");
    let task = hurdle().join("task.toml").display().to_string();
    let r = warl(
        &args(&[
            "distill",
            "--teacher",
            &hurdle().display().to_string(),
            "--task",
            &task,
            "--config",
            &cfg.display().to_string(),
            "--out",
            &out.display().to_string(),
            "--iterations",
            "2",
            "--no-progress",
        ]),
        tmp.path(),
        Duration::from_secs(120),
    );
    assert!(r.status.success(), "distill failed:\n{}", r.stderr);
    let r = warl(
        &args(&[
            "eval",
            "--checkpoint",
            &out.display().to_string(),
            "--task",
            &task,
            "--robot",
            "go2",
            "--episodes",
            "2",
            "--envs",
            "2",
            "--json",
        ]),
        tmp.path(),
        Duration::from_secs(120),
    );
    assert!(r.status.success(), "eval failed:\n{}", r.stderr);
    out
}

#[test]
fn the_student_runs_in_tract_as_in_warl() {
    let tmp = TempDir::new("export-student");
    let (onnx, s) = export(&tmp, &student(), "student");
    assert_eq!(s["n"], 1000);
    assert_eq!(
        s["input_names"],
        serde_json::json!(["o_prop_history", "command"])
    );
    let (da, dq) = tract_vs_warl(&onnx, &s);
    eprintln!("student: max relative |diff| actions {da:e}, max |diff| q_ref {dq:e}");
    assert!(da <= ACTION_RTOL, "actions differ by {da}");
    assert!(dq <= Q_REF_ATOL, "q_ref differs by {dq}");
}

#[test]
fn a_student_with_an_estimator_runs_in_tract_as_in_warl() {
    // A short `warl distill` of the committed teacher with `[distill] estimator = true`: the
    // file then holds the estimator's MLP on the history and the concatenation feeding its
    // estimate to the policy; tract must reproduce warl's forward through both. With
    // `odometry = "measured"` too: distilled, evaluated and exported with it, the file's
    // metadata says what its `command` input holds.
    let tmp = TempDir::new("export-estimator");
    let out = distill_and_eval(
        &tmp,
        &[
            ("distill.estimator", toml::Value::Boolean(true)),
            (
                "distill.estimator_hidden",
                toml::Value::Array(vec![toml::Value::Integer(16)]),
            ),
            ("distill.odometry", toml::Value::String("measured".into())),
        ],
    );
    let meta = read_json(&out.join("student.json"));
    assert_eq!(meta["dims"]["estimate_dim"], 3, "{meta}");
    assert_eq!(meta["config"]["odometry"], "measured", "{meta}");
    let log = std::fs::read_to_string(out.join("distill.jsonl")).unwrap();
    let first: serde_json::Value = serde_json::from_str(log.lines().next().unwrap()).unwrap();
    assert!(
        first["estimate_loss_new"].as_f64().unwrap() > 0.0,
        "{first}"
    );
    let (onnx, s) = export(&tmp, &out, "estimator");
    assert_eq!(
        s["input_names"],
        serde_json::json!(["o_prop_history", "command"]),
        "the estimator adds no input"
    );
    use onnx_protobuf::Message;
    let m = onnx_protobuf::ModelProto::parse_from_bytes(&std::fs::read(&onnx).unwrap()).unwrap();
    let odometry = (m.metadata_props.iter())
        .find(|e| e.key == "odometry")
        .map(|e| e.value.clone());
    assert!(
        odometry
            .as_deref()
            .is_some_and(|v| v.starts_with("measured:")),
        "{odometry:?}"
    );
    let (da, dq) = tract_vs_warl(&onnx, &s);
    eprintln!("estimator student: max relative |diff| actions {da:e}, max |diff| q_ref {dq:e}");
    assert!(da <= ACTION_RTOL, "actions differ by {da}");
    assert!(dq <= Q_REF_ATOL, "q_ref differs by {dq}");
}

#[test]
fn a_pose_odometry_student_reads_six_command_entries_in_tract_as_in_warl() {
    // `odometry = "pose"`: the command slot holds the offset and then the attitude error;
    // distilled, evaluated and exported, its `command` input has 6 entries, and tract feeds
    // them to the policy as warl does.
    let tmp = TempDir::new("export-pose");
    let out = distill_and_eval(
        &tmp,
        &[("distill.odometry", toml::Value::String("pose".into()))],
    );
    let meta = read_json(&out.join("student.json"));
    assert_eq!(meta["dims"]["command_dim"], 6, "{meta}");
    assert_eq!(meta["config"]["odometry"], "pose", "{meta}");
    let (onnx, s) = export(&tmp, &out, "pose");
    assert_eq!(
        s["input_names"],
        serde_json::json!(["o_prop_history", "command"])
    );
    use onnx_protobuf::Message;
    let m = onnx_protobuf::ModelProto::parse_from_bytes(&std::fs::read(&onnx).unwrap()).unwrap();
    let odometry = (m.metadata_props.iter())
        .find(|e| e.key == "odometry")
        .map(|e| e.value.clone());
    assert!(
        odometry.as_deref().is_some_and(|v| v.starts_with("pose:")),
        "{odometry:?}"
    );
    let (da, dq) = tract_vs_warl(&onnx, &s);
    assert!(da <= ACTION_RTOL, "actions differ by {da}");
    assert!(dq <= Q_REF_ATOL, "q_ref differs by {dq}");
}

#[test]
fn a_student_with_a_measured_velocity_runs_in_tract_as_in_warl() {
    // `[distill] measured_velocity = true`: the student reads the body-frame base velocity
    // after its command; distilled, evaluated, and exported with a third input that tract
    // must feed to the policy as warl does.
    let tmp = TempDir::new("export-velocity");
    let out = distill_and_eval(
        &tmp,
        &[
            ("distill.measured_velocity", toml::Value::Boolean(true)),
            ("distill.observation_noise", toml::Value::Float(1.0)),
        ],
    );
    let meta = read_json(&out.join("student.json"));
    assert_eq!(meta["dims"]["velocity_dim"], 3, "{meta}");
    assert_eq!(meta["dims"]["estimate_dim"], 0, "{meta}");
    let (onnx, s) = export(&tmp, &out, "velocity");
    assert_eq!(
        s["input_names"],
        serde_json::json!(["o_prop_history", "command", "base_velocity"])
    );
    let (da, dq) = tract_vs_warl(&onnx, &s);
    eprintln!("velocity student: max relative |diff| actions {da:e}, max |diff| q_ref {dq:e}");
    assert!(da <= ACTION_RTOL, "actions differ by {da}");
    assert!(dq <= Q_REF_ATOL, "q_ref differs by {dq}");
}

#[test]
fn the_joint_policy_runs_in_tract_as_in_warl_and_carries_its_metadata() {
    let tmp = TempDir::new("export-teacher");
    let (onnx, s) = export(&tmp, &hurdle(), "teacher");
    assert_eq!(s["input_names"], serde_json::json!(["obs"]));
    let (da, dq) = tract_vs_warl(&onnx, &s);
    eprintln!("joint policy: max relative |diff| actions {da:e}, max |diff| q_ref {dq:e}");
    assert!(da <= ACTION_RTOL, "actions differ by {da}");
    assert!(dq <= Q_REF_ATOL, "q_ref differs by {dq}");

    // The metadata, read back with the protobuf messages the file was written with.
    use onnx_protobuf::Message;
    let m = onnx_protobuf::ModelProto::parse_from_bytes(&std::fs::read(&onnx).unwrap()).unwrap();
    assert!(m
        .opset_import
        .iter()
        .any(|o| o.domain.is_empty() && o.version >= 13));
    let meta: std::collections::HashMap<_, _> = m
        .metadata_props
        .iter()
        .map(|e| (e.key.as_str(), e.value.as_str()))
        .collect();
    for k in [
        "warl.format",
        "warl.version",
        "policy",
        "robot",
        "task",
        "obs_layout",
        "joint_names",
        "q_def",
        "q_range",
        "lambda_joint",
        "kp",
        "kd",
        "dt",
        "decimation",
        "torque_limits",
    ] {
        assert!(meta.contains_key(k), "metadata lacks {k}: {meta:?}");
    }
    assert_eq!(meta["robot"], "go2");
    assert_eq!(meta["policy"], "joint_policy");
    let layout: Vec<serde_json::Value> = serde_json::from_str(meta["obs_layout"]).unwrap();
    let total: u64 = layout.iter().map(|s| s["size"].as_u64().unwrap()).sum();
    assert_eq!(total, 227, "obs_layout adds up to the observation");
    let q_def: Vec<f32> = serde_json::from_str(meta["q_def"]).unwrap();
    assert_eq!(q_def.len(), 12);
}

#[test]
fn export_refuses_what_is_not_a_policy_and_a_student_without_normaliser() {
    let tmp = TempDir::new("export-errors");
    let out = tmp.join("x.onnx");
    let run = |checkpoint: &Path| {
        warl(
            &args(&[
                "export",
                "--checkpoint",
                &checkpoint.display().to_string(),
                "--out",
                &out.display().to_string(),
                "--task",
                "hurdle-jump",
                "--robot",
                "go2",
            ]),
            tmp.path(),
            Duration::from_secs(60),
        )
    };
    // A TOML file is no checkpoint.
    let r = run(&hurdle().join("config.toml"));
    assert!(!r.status.success());
    assert!(r.stderr.contains("--checkpoint"), "{}", r.stderr);
    assert!(r.stderr.contains("not a warl checkpoint"), "{}", r.stderr);
    // A student whose student.json lost its normaliser.
    let broken = tmp.join("student");
    std::fs::create_dir_all(&broken).unwrap();
    let mut meta = read_json(&student().join("student.json"));
    meta.as_object_mut().unwrap().remove("normalizer");
    std::fs::write(broken.join("student.json"), meta.to_string()).unwrap();
    std::fs::copy(
        student().join("student.safetensors"),
        broken.join("student.safetensors"),
    )
    .unwrap();
    let r = run(&broken);
    assert!(!r.status.success());
    assert!(r.stderr.contains("normalizer"), "{}", r.stderr);
    assert!(!out.exists(), "nothing written on an error");
}
