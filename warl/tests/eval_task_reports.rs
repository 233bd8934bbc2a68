//! What `warl eval` adds per task (issue 16): Backflip's achieved rotation (`rotation_deg`) and
//! IslandTraverse's foothold use (`footholds`), and every goal task's distance from p* at the
//! end (`final_position_error_m`), on short real training runs of each task.

mod common;

use std::time::Duration;

use common::*;

fn train_and_eval(tmp: &TempDir, task: &str) -> serde_json::Value {
    let run_dir = train_small(tmp, task, task, 2);
    let r = warl(
        &args(&[
            "eval",
            "--checkpoint",
            &run_dir.display().to_string(),
            "--task",
            task,
            "--robot",
            "go2",
            "--episodes",
            "20",
            "--envs",
            "20",
            "--json",
        ]),
        tmp.path(),
        Duration::from_secs(90),
    );
    assert!(r.status.success(), "eval {task}: {}", r.stderr);
    serde_json::from_str(r.stdout.trim()).unwrap()
}

#[test]
fn backflip_reports_the_rotation_and_island_traverse_the_footholds() {
    let tmp = TempDir::new("eval-task-reports");
    let j = train_and_eval(&tmp, "backflip");
    let rot = &j["rotation_deg"];
    assert!(rot.is_object(), "{j}");
    // An untrained policy does not flip: every goal episode fails, with a finite rotation.
    let fail = &rot["goal_failure"];
    for k in ["min", "mean", "max"] {
        assert!(fail[k].as_f64().unwrap().is_finite(), "{rot}");
    }
    assert!(
        j.get("footholds").is_none(),
        "no footholds on the backflip floor: {j}"
    );
    assert!(j.get("final_orientation_error_deg").is_none(), "{j}");
    assert!(j["goal_failure_reasons"]["rotation"].is_u64(), "{j}");

    // How the joints moved: an untrained policy's targets move, and its joints with them.
    let m = &j["motion"];
    assert!(
        m["target_change_rad2_per_step"].as_f64().unwrap() > 0.0,
        "{m}"
    );
    let peak = m["peak_joint_speed_rad_s"]["max"].as_f64().unwrap();
    assert!(peak > 0.0 && peak.is_finite(), "{m}");

    let j = train_and_eval(&tmp, "island-traverse");
    let f = &j["footholds"];
    assert!(f.is_object(), "{j}");
    let share = f["episodes_touching"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&share), "{f}");
    assert!(f["touchdowns_per_episode"].as_f64().unwrap() >= 0.0, "{f}");
    assert!(j.get("rotation_deg").is_none(), "{j}");

    // The goal is 2.4 m ahead and an untrained policy gets nowhere near it: measured from p*
    // (not from the start), every goal failure ends well outside the 0.2 m tolerance.
    let err = &j["final_position_error_m"]["goal_failure"];
    assert!(err["min"].as_f64().unwrap() > 0.5, "{j}");
    let mean = j["mean_final_position_error_m"].as_f64().unwrap();
    assert!(mean.is_finite() && mean > 0.0, "{j}");

    // Every goal failure is counted under one reason, and one that ended 0.5 m off is never
    // an orientation-only failure.
    let reasons = j["goal_failure_reasons"].as_object().unwrap();
    let keys: Vec<_> = reasons.keys().map(String::as_str).collect();
    assert_eq!(
        keys,
        [
            "fell",
            "non_finite",
            "orientation",
            "position",
            "position_and_orientation"
        ],
        "{j}"
    );
    let failed: u64 = reasons.values().map(|v| v.as_u64().unwrap()).sum();
    let goals = j["goal_episodes"].as_f64().unwrap();
    let expected = (goals * (1.0 - j["goal_success_rate"].as_f64().unwrap())).round() as u64;
    assert_eq!(failed, expected, "{j}");
    assert_eq!(reasons["orientation"], 0, "{j}");
    // The stay episodes' failures, under the same keys, add up to theirs.
    let stay = j["stay_failure_reasons"].as_object().unwrap();
    assert_eq!(
        stay.keys().collect::<Vec<_>>(),
        reasons.keys().collect::<Vec<_>>(),
        "{j}"
    );
    let stay_failed: u64 = stay.values().map(|v| v.as_u64().unwrap()).sum();
    let stays = j["stay_episodes"].as_f64().unwrap();
    let expected = (stays * (1.0 - j["stay_success_rate"].as_f64().unwrap())).round() as u64;
    assert_eq!(stay_failed, expected, "{j}");
    assert!(j["final_orientation_error_deg"].is_object(), "{j}");
}
