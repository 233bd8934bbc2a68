//! Router, learner, curriculum and two actors as separate OS processes on loopback (issue 3,
//! "Tests"): one actor is killed (SIGKILL) mid-run and the learner goes on with the other.

mod common;

use std::time::{Duration, Instant};

use common::*;

fn wait_for(
    what: &str,
    timeout: Duration,
    procs: &mut [&mut Proc],
    mut pred: impl FnMut() -> bool,
) {
    let t = Instant::now();
    while t.elapsed() < timeout {
        if pred() {
            return;
        }
        let exited = procs
            .iter_mut()
            .find_map(|p| p.try_status().map(|s| (p.name.clone(), s)));
        if let Some((name, s)) = exited {
            let tails: Vec<String> = procs.iter().map(|p| p.log_tail(25)).collect();
            panic!(
                "{name} exited ({s}) while waiting for {what}\n{}",
                tails.join("\n")
            );
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let tails: Vec<String> = procs.iter().map(|p| p.log_tail(25)).collect();
    panic!(
        "timed out after {timeout:?} waiting for {what}\n{}",
        tails.join("\n")
    );
}

#[test]
fn five_processes_and_an_actor_killed_mid_run() {
    let t0 = Instant::now();
    let tmp = TempDir::new("multiprocess");
    let mut over = small_nets();
    // The learner waits this long for a missing actor's batch once the first one is in.
    over.push(("run.rollout_timeout_s", toml::Value::Float(3.0)));
    over.push(("run.checkpoint_every", toml::Value::Integer(5)));
    let cfg = train_config(tmp.path(), "train.toml", &over);
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let runs = tmp.join("runs");
    let run_dir = runs.join("mp");
    let role = |role: &str, extra: &[&str]| -> Vec<String> {
        let mut a = args(&[
            role,
            "--run",
            "mp",
            "--runs-dir",
            &runs.display().to_string(),
            "--task",
            "reach",
            "--robot",
            "go2",
            "--envs",
            "4",
            "--iterations",
            "500",
            "--config",
            &cfg.display().to_string(),
            "--connect",
            &endpoint,
        ]);
        a.extend(extra.iter().map(|s| s.to_string()));
        a
    };

    // Any start order: the clients come up before the router they connect to.
    let mut actor_a = Proc::spawn("actor-a", &role("actor", &["--id", "actor-a"]), tmp.path());
    let mut learner = Proc::spawn("learner", &role("learner", &[]), tmp.path());
    let mut curriculum = Proc::spawn("curriculum", &role("curriculum", &[]), tmp.path());
    std::thread::sleep(Duration::from_millis(500));
    let mut router = Proc::spawn(
        "router",
        &args(&["router", "--listen", &endpoint]),
        tmp.path(),
    );
    let mut actor_b = Proc::spawn("actor-b", &role("actor", &["--id", "actor-b"]), tmp.path());

    let both = vec!["actor-a".to_string(), "actor-b".to_string()];
    wait_for(
        "an iteration with both actors",
        Duration::from_secs(30),
        &mut [
            &mut router,
            &mut learner,
            &mut curriculum,
            &mut actor_a,
            &mut actor_b,
        ],
        || metrics(&run_dir).iter().any(|m| actors_of(m) == both),
    );
    let with_both = metrics(&run_dir).len();
    eprintln!(
        "both actors in by iteration {} ({:?})",
        with_both - 1,
        t0.elapsed()
    );

    // A crash: SIGKILL, no clean liveliness undeclare.
    actor_b.kill();
    let killed_at = metrics(&run_dir).len();
    let t_kill = Instant::now();
    wait_for(
        "three iterations with only actor-a after the kill",
        Duration::from_secs(30),
        &mut [&mut router, &mut learner, &mut curriculum, &mut actor_a],
        || {
            metrics(&run_dir)[killed_at..]
                .iter()
                .filter(|m| actors_of(m) == ["actor-a"])
                .count()
                >= 3
        },
    );
    eprintln!(
        "three survivor-only iterations {:?} after the kill",
        t_kill.elapsed()
    );
    let m = metrics(&run_dir);
    // At most the iteration in flight when actor-b died still holds its batch.
    let after: Vec<Vec<String>> = m[killed_at..].iter().map(actors_of).collect();
    let with_b = after
        .iter()
        .filter(|a| a.contains(&"actor-b".into()))
        .count();
    assert!(
        with_b <= 1,
        "actor-b's batches after it was killed: {after:?}"
    );
    if with_b == 1 {
        assert_eq!(
            after[0], both,
            "only the first iteration after the kill may hold actor-b"
        );
    }
    for (i, x) in m.iter().enumerate() {
        assert_eq!(
            x["iteration"].as_u64(),
            Some(i as u64),
            "iterations in order: {x}"
        );
        assert!(x["env_steps"].as_u64().unwrap() > 0);
    }
    let last = m.last().unwrap();
    assert_eq!(actors_of(last), ["actor-a"]);
    assert_eq!(
        last["env_steps"].as_u64(),
        Some(4 * 48),
        "one shard of 4 envs x 48 steps"
    );
    assert_eq!(
        m.iter().find(|x| actors_of(x) == both).unwrap()["env_steps"].as_u64(),
        Some(2 * 4 * 48)
    );

    // Clean shutdown of every role on SIGTERM.
    for p in [&mut actor_a, &mut learner, &mut curriculum] {
        p.sigterm();
    }
    for p in [&mut actor_a, &mut learner, &mut curriculum] {
        let tail = p.log_tail(30);
        let st = p
            .wait_timeout(Duration::from_secs(20))
            .unwrap_or_else(|| panic!("{} did not stop on SIGTERM\n{tail}", p.name));
        assert!(st.success(), "{} exited with {st}\n{tail}", p.name);
    }
    router.sigterm();
    let st = router
        .wait_timeout(Duration::from_secs(10))
        .expect("router did not stop on SIGTERM");
    assert!(st.success(), "router exited with {st}");

    // The learner's exit checkpoint covers every iteration it logged.
    let n = metrics(&run_dir).len() as u64;
    let latest = read_json(&run_dir.join("checkpoints/latest.json"));
    assert_eq!(latest["iteration"].as_u64(), Some(n), "{latest}");
    assert!(run_dir.join("config.toml").exists());
    let cur = read_json(&run_dir.join("curriculum.json"));
    assert!(cur["iteration"].as_u64().unwrap() >= n - 1, "{cur}");
    eprintln!("{n} iterations, total {:?}", t0.elapsed());
}
