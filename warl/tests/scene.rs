//! `warl scene --open-loop`: the JSON a second simulator rebuilds a task from (sim2sim), read
//! with warl's own parsers, and rapier's base heights under the open-loop scripts.

mod common;

use std::time::Duration;

use common::*;

#[test]
fn the_scene_has_the_terrain_the_start_and_the_open_loop_heights() {
    let tmp = TempDir::new("scene");
    let r = warl(
        &args(&[
            "scene",
            "--task",
            "ledge-jump",
            "--robot",
            "go2",
            "--open-loop",
        ]),
        tmp.path(),
        Duration::from_secs(60),
    );
    assert!(r.status.success(), "{}", r.stderr);
    let s: serde_json::Value = serde_json::from_str(r.stdout.trim()).unwrap();
    assert_eq!(s["format"], "warl-scene-v1");
    assert_eq!(s["task"]["name"], "ledge-jump");
    assert_eq!(s["robot"]["joints"].as_array().unwrap().len(), 12);
    assert!(s["robot"]["mjcf_text"]
        .as_str()
        .unwrap()
        .contains("<mujoco"));
    // The ledge: some box's top is 0.5 m high (configs/tasks/ledge-jump.toml).
    let tops: Vec<f64> = s["terrain_boxes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|b| b["max"][2].as_f64().unwrap())
        .collect();
    assert!(tops.iter().any(|z| (z - 0.5).abs() < 1e-6), "{tops:?}");
    // Settled near z* (0.30 m on the Go2).
    let z0 = s["start_rapier"]["base_pos"][2].as_f64().unwrap();
    assert!((z0 - 0.30).abs() < 0.03, "settled base {z0}");
    let scripts = s["open_loop"].as_array().unwrap();
    assert_eq!(scripts.len(), 4);
    let q_hi: Vec<f64> = s["robot"]["q_hi"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    for o in scripts {
        let h: Vec<f64> = o["base_height"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        assert_eq!(h.len(), 50, "1 s at 50 Hz");
        assert_eq!(o["q_ref"].as_array().unwrap().len(), 50);
        let peak = h.iter().cloned().fold(f64::MIN, f64::max);
        match o["name"].as_str().unwrap() {
            // Standing keeps the settled height.
            "stand" => assert!(h.iter().all(|z| (z - z0).abs() < 0.02), "{h:?}"),
            // The extension after the crouch leaves the ground.
            "crouch_jump" => assert!(peak > z0 + 0.1, "peak {peak}"),
            // The calves (every third joint) come near their upper stops (under load they stop
            // short of them); reported, not asserted.
            "stop_slam" => {
                let q = o["q"].as_array().unwrap();
                let at_stop = |j: usize| {
                    q.iter()
                        .any(|row| (row[j].as_f64().unwrap() - q_hi[j]).abs() < 0.1)
                };
                assert!(
                    (2..12).step_by(3).all(at_stop),
                    "calves never near the stop"
                );
                assert_eq!(o["asserted"], false);
            }
            // The targets flip about the stand every step; the legs barely follow at 25 Hz
            // but the base rocks (its angular velocity, one row per step, is in the script).
            "dither" => {
                let r = o["q_ref"].as_array().unwrap();
                let thigh = |k: usize| r[k][1].as_f64().unwrap();
                assert!(
                    (thigh(0) - thigh(1)).abs() > 0.25,
                    "targets do not alternate"
                );
                assert!((thigh(0) - thigh(2)).abs() < 1e-6, "period 2");
                assert!(h.iter().all(|z| (z - z0).abs() < 0.03), "{h:?}");
                let w = o["omega"].as_array().unwrap();
                assert_eq!(w.len(), 50);
                let roll_rms = (w
                    .iter()
                    .map(|x| x[0].as_f64().unwrap().powi(2))
                    .sum::<f64>()
                    / 50.0)
                    .sqrt();
                assert!(roll_rms > 0.5, "the base does not rock: {roll_rms}");
                assert_eq!(o["asserted"], false);
            }
            n => panic!("unknown script {n}"),
        }
    }
}
