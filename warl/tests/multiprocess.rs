//! Router, learner, curriculum and two actors as separate OS processes on loopback (issue 3,
//! "Tests"): one actor is killed (SIGKILL) mid-run and the learner goes on with the other;
//! the learner is stopped and resumed under running actors; a hung actor (SIGSTOP) holds an
//! iteration back at most `rollout_timeout_s`; an actor sending finite but absurd rollouts
//! (`--test-scale-rewards 1e30`) is quarantined and the run goes on with the other.

mod common;

use std::path::PathBuf;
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
        std::thread::sleep(Duration::from_millis(50));
    }
    let tails: Vec<String> = procs.iter().map(|p| p.log_tail(25)).collect();
    panic!(
        "timed out after {timeout:?} waiting for {what}\n{}",
        tails.join("\n")
    );
}

/// The command lines of one run's roles, all clients of one router endpoint.
struct Roles {
    tmp: TempDir,
    endpoint: String,
    runs: PathBuf,
    run_dir: PathBuf,
    cfg: PathBuf,
    /// A Zenoh config file every role (router included) is started with.
    zenoh_config: Option<PathBuf>,
}

impl Roles {
    fn new(tag: &str, rollout_timeout_s: f64) -> Roles {
        let tmp = TempDir::new(tag);
        let mut over = small_nets();
        // The learner waits this long for a missing actor's batch once the first one is in.
        over.push((
            "run.rollout_timeout_s",
            toml::Value::Float(rollout_timeout_s),
        ));
        over.push(("run.checkpoint_every", toml::Value::Integer(5)));
        let cfg = train_config(tmp.path(), "train.toml", &over);
        let runs = tmp.join("runs");
        Roles {
            endpoint: format!("tcp/127.0.0.1:{}", free_port()),
            run_dir: runs.join("mp"),
            runs,
            cfg,
            tmp,
            zenoh_config: None,
        }
    }
    /// Every role announces a link lease of `lease_ms` (Zenoh's default: 10 s).
    fn with_lease(mut self, lease_ms: u64) -> Roles {
        let path = self.tmp.join("zenoh.json5");
        let text = format!(
            "{{ transport: {{ link: {{ tx: {{ lease: {lease_ms}, queue: {{ congestion_control: \
             {{ block: {{ wait_before_close: {} }} }} }} }} }} }} }}",
            warl_bus::config::BLOCK_WAIT_BEFORE_CLOSE_US
        );
        std::fs::write(&path, text).unwrap();
        self.zenoh_config = Some(path);
        self
    }
    fn zenoh_args(&self) -> Vec<String> {
        match &self.zenoh_config {
            Some(p) => args(&["--zenoh-config", &p.display().to_string()]),
            None => vec![],
        }
    }
    fn spawn(&self, name: &str, role: &str, extra: &[&str]) -> Proc {
        let mut a = args(&[
            role,
            "--run",
            "mp",
            "--runs-dir",
            &self.runs.display().to_string(),
            "--task",
            "reach",
            "--robot",
            "go2",
            "--envs",
            "4",
            "--iterations",
            "500",
            "--config",
            &self.cfg.display().to_string(),
            "--connect",
            &self.endpoint,
        ]);
        a.extend(args(extra));
        a.extend(self.zenoh_args());
        Proc::spawn(name, &a, self.tmp.path())
    }
    fn router(&self) -> Proc {
        let mut a = args(&["router", "--listen", &self.endpoint]);
        a.extend(self.zenoh_args());
        Proc::spawn("router", &a, self.tmp.path())
    }
    fn metrics(&self) -> Vec<serde_json::Value> {
        metrics(&self.run_dir)
    }
}

fn stop_cleanly(procs: &mut [&mut Proc]) {
    for p in procs.iter() {
        p.sigterm();
    }
    for p in procs.iter_mut() {
        let st = p.wait_timeout(Duration::from_secs(20));
        let tail = p.log_tail(30);
        let st = st.unwrap_or_else(|| panic!("{} did not stop on SIGTERM\n{tail}", p.name));
        assert!(st.success(), "{} exited with {st}\n{tail}", p.name);
    }
}

fn signal(p: &Proc, sig: &str) {
    let st = std::process::Command::new("kill")
        .arg(sig)
        .arg(p.pid().to_string())
        .status()
        .unwrap();
    assert!(st.success(), "kill {sig} {}", p.name);
}

fn assert_in_order(m: &[serde_json::Value]) {
    for (i, x) in m.iter().enumerate() {
        assert_eq!(
            x["iteration"].as_u64(),
            Some(i as u64),
            "iterations in order, no repeats: {x}"
        );
        assert!(x["env_steps"].as_u64().unwrap() > 0);
        assert!(
            x["policy_lag_max"].as_u64().unwrap() <= 1,
            "max_policy_lag is 1: {x}"
        );
    }
}

#[test]
fn five_processes_an_actor_killed_and_the_learner_resumed() {
    let t0 = Instant::now();
    let r = Roles::new("multiprocess", 3.0);
    let both = vec!["actor-a".to_string(), "actor-b".to_string()];

    // Any start order: the clients come up before the router they connect to.
    let mut actor_a = r.spawn("actor-a", "actor", &["--id", "actor-a"]);
    let mut learner = r.spawn("learner", "learner", &[]);
    let mut curriculum = r.spawn("curriculum", "curriculum", &[]);
    std::thread::sleep(Duration::from_millis(500));
    let mut router = r.router();
    let mut actor_b = r.spawn("actor-b", "actor", &["--id", "actor-b"]);

    wait_for(
        "two iterations with both actors",
        Duration::from_secs(30),
        &mut [
            &mut router,
            &mut learner,
            &mut curriculum,
            &mut actor_a,
            &mut actor_b,
        ],
        || r.metrics().iter().filter(|m| actors_of(m) == both).count() >= 2,
    );
    eprintln!(
        "two iterations with both actors by iteration {} ({:?})",
        r.metrics().len() - 1,
        t0.elapsed()
    );

    // A crash: SIGKILL, no clean liveliness undeclare.
    actor_b.kill();
    let killed_at = r.metrics().len();
    let t_kill = Instant::now();
    wait_for(
        "three iterations with only actor-a after the kill",
        Duration::from_secs(30),
        &mut [&mut router, &mut learner, &mut curriculum, &mut actor_a],
        || {
            r.metrics()[killed_at..]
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
    let m = r.metrics();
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
    assert_in_order(&m);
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

    // Stop the learner (SIGTERM: exit checkpoint), restart it with --resume under the
    // running actor and curriculum: it continues at the next iteration.
    stop_cleanly(&mut [&mut learner]);
    let n1 = r.metrics().len();
    let latest = read_json(&r.run_dir.join("checkpoints/latest.json"));
    assert_eq!(
        latest["iteration"].as_u64(),
        Some(n1 as u64),
        "exit checkpoint: {latest}"
    );
    std::thread::sleep(Duration::from_millis(1000)); // the actor finishes its batch meanwhile
    let mut learner = r.spawn("learner-resumed", "learner", &["--resume"]);
    wait_for(
        "three iterations of the resumed learner",
        Duration::from_secs(30),
        &mut [&mut router, &mut learner, &mut curriculum, &mut actor_a],
        || r.metrics().len() >= n1 + 3,
    );
    let m = r.metrics();
    assert_in_order(&m);
    assert!(m[n1..].iter().all(|x| actors_of(x) == ["actor-a"]));
    assert!(
        m[n1]["wall_time_s"].as_f64().unwrap() >= m[n1 - 1]["wall_time_s"].as_f64().unwrap(),
        "wall time continues across the restart"
    );

    // Clean shutdown of every role on SIGTERM.
    stop_cleanly(&mut [&mut actor_a, &mut learner, &mut curriculum]);
    stop_cleanly(&mut [&mut router]);

    // The learner's exit checkpoint covers every iteration it logged.
    let n = r.metrics().len() as u64;
    let latest = read_json(&r.run_dir.join("checkpoints/latest.json"));
    assert_eq!(latest["iteration"].as_u64(), Some(n), "{latest}");
    assert!(r.run_dir.join("config.toml").exists());
    let cur = read_json(&r.run_dir.join("curriculum.json"));
    assert!(cur["iteration"].as_u64().unwrap() >= n - 1, "{cur}");
    eprintln!("{n} iterations, total {:?}", t0.elapsed());
}

#[test]
fn a_hung_actor_delays_iterations_by_at_most_the_rollout_timeout() {
    let t0 = Instant::now();
    let timeout_s = 1.5;
    // A 60 s lease keeps "the learner waited for the lease" and "it waited for the rollout
    // timeout" (1.5 s) far apart, so a loaded machine cannot blur them.
    let lease_s = 60;
    let r = Roles::new("multiprocess-hung", timeout_s).with_lease(lease_s * 1000);
    let both = vec!["actor-a".to_string(), "actor-b".to_string()];
    let mut router = r.router();
    let mut curriculum = r.spawn("curriculum", "curriculum", &[]);
    let mut learner = r.spawn("learner", "learner", &[]);
    let mut actor_a = r.spawn("actor-a", "actor", &["--id", "actor-a"]);
    let mut actor_b = r.spawn("actor-b", "actor", &["--id", "actor-b"]);
    wait_for(
        "two iterations with both actors",
        Duration::from_secs(30),
        &mut [
            &mut router,
            &mut learner,
            &mut curriculum,
            &mut actor_a,
            &mut actor_b,
        ],
        || r.metrics().iter().filter(|m| actors_of(m) == both).count() >= 2,
    );

    // Frozen, not dead: its session and liveliness token stay up (for the link lease), so
    // the learner keeps waiting for it, but never longer than the timeout.
    signal(&actor_b, "-STOP");
    let stopped_at = r.metrics().len();
    let t_stop = Instant::now();
    wait_for(
        "two iterations while actor-b is frozen",
        Duration::from_secs(lease_s / 2),
        &mut [&mut router, &mut learner, &mut curriculum, &mut actor_a],
        || {
            r.metrics()[stopped_at..]
                .iter()
                .filter(|m| actors_of(m) == ["actor-a"])
                .count()
                >= 2
        },
    );
    let frozen_for = t_stop.elapsed();
    signal(&actor_b, "-CONT");
    eprintln!("two iterations without the frozen actor in {frozen_for:?}");
    assert!(
        frozen_for < Duration::from_secs(lease_s / 2),
        "iterations must not wait for the lease"
    );
    let m = r.metrics();
    let solo: Vec<&serde_json::Value> = m[stopped_at..]
        .iter()
        .filter(|x| actors_of(x) == ["actor-a"])
        .collect();
    for x in &solo {
        let c = x["collect_time_s"].as_f64().unwrap();
        assert!(
            c <= timeout_s + 5.0,
            "collect waited {c} s with rollout_timeout_s {timeout_s}: {x}"
        );
    }
    assert!(
        solo.iter()
            .any(|x| x["collect_time_s"].as_f64().unwrap() >= timeout_s * 0.9),
        "the learner waited for the live but frozen actor: {solo:?}"
    );

    // Thawed, it rejoins: later iterations hold both actors again, never a batch older than
    // max_policy_lag (stale ones are dropped and counted instead).
    let thawed_at = r.metrics().len();
    wait_for(
        "actor-b back in an iteration",
        Duration::from_secs(20),
        &mut [
            &mut router,
            &mut learner,
            &mut curriculum,
            &mut actor_a,
            &mut actor_b,
        ],
        || {
            r.metrics()[thawed_at..]
                .iter()
                .any(|m| actors_of(m) == both)
        },
    );
    let m = r.metrics();
    assert_in_order(&m);
    let dropped: Vec<u64> = m
        .iter()
        .map(|x| x["dropped_batches"].as_u64().unwrap())
        .collect();
    assert!(
        dropped.windows(2).all(|w| w[0] <= w[1]),
        "dropped_batches is a running count: {dropped:?}"
    );
    eprintln!("dropped batches: {}", dropped.last().unwrap());

    stop_cleanly(&mut [&mut actor_a, &mut actor_b, &mut learner, &mut curriculum]);
    stop_cleanly(&mut [&mut router]);
    eprintln!("hung-actor test: {:?}", t0.elapsed());
}

#[test]
fn an_actor_sending_absurd_rollouts_is_quarantined_and_the_run_goes_on() {
    let t0 = Instant::now();
    let r = Roles::new("multiprocess-quarantine", 5.0);
    let mut router = r.router();
    let mut curriculum = r.spawn("curriculum", "curriculum", &[]);
    let mut learner = r.spawn("learner", "learner", &[]);
    let mut good = r.spawn("actor-good", "actor", &["--id", "actor-good"]);
    // The bad host joins a run the good one already feeds: were its batch the only one of a
    // version (the good actor still starting, on a loaded machine), the failure would have no
    // healthy batch to tell it apart from the model's, and three of those stop the run by design.
    wait_for(
        "a first iteration from the good actor",
        Duration::from_secs(90),
        &mut [&mut router, &mut learner, &mut curriculum, &mut good],
        || {
            r.metrics()
                .iter()
                .any(|m| actors_of(m).contains(&"actor-good".to_string()))
        },
    );
    // Finite rewards of 1e30: every decoder accepts them, the update overflows on them.
    let mut bad = r.spawn(
        "actor-bad",
        "actor",
        &["--id", "actor-bad", "--test-scale-rewards", "1e30"],
    );
    // Past the failure: iterations with the good actor alone, the bad one named as
    // quarantined (the learner would have stopped after 3 failed updates before).
    wait_for(
        "four iterations after the quarantine",
        Duration::from_secs(90),
        &mut [
            &mut router,
            &mut learner,
            &mut curriculum,
            &mut good,
            &mut bad,
        ],
        || {
            r.metrics()
                .iter()
                .filter(|m| m["quarantined_actors"] == serde_json::json!(["actor-bad"]))
                .count()
                >= 4
        },
    );
    let m = r.metrics();
    assert_in_order(&m);
    for x in &m {
        assert!(
            !actors_of(x).contains(&"actor-bad".to_string()),
            "no update used the bad actor's batches: {x}"
        );
    }
    let learner_log = learner.stderr_text() + &learner.stdout_text();
    assert!(
        learner_log.contains("quarantined"),
        "the learner logs the quarantine:\n{}",
        learner.log_tail(30)
    );
    stop_cleanly(&mut [
        &mut good,
        &mut bad,
        &mut learner,
        &mut curriculum,
        &mut router,
    ]);
    eprintln!("quarantine test: {:?}", t0.elapsed());
}

/// SIGTERM while a role starts up: the clients wait in `open` for a router that is not there,
/// the router is stopped as it opens its session. Each exits with status 0 (no default
/// signal death: the handlers are in place before the session is opened).
#[test]
fn roles_signalled_while_they_open_their_session_exit_cleanly() {
    let r = Roles::new("multiprocess-early-stop", 5.0);
    let mut learner = r.spawn("learner", "learner", &[]);
    let mut curriculum = r.spawn("curriculum", "curriculum", &[]);
    let mut actor = r.spawn("actor-x", "actor", &["--id", "actor-x"]);
    // The router listens on another port: nobody here reaches it.
    let mut a = args(&["router", "--listen"]);
    a.push(format!("tcp/127.0.0.1:{}", free_port()));
    let mut router = Proc::spawn("router", &a, r.tmp.path());
    // Read from the log files by name: `wait_for` holds the processes themselves.
    let opening = |name: &str| {
        std::fs::read_to_string(r.tmp.join(format!("{name}.err")))
            .is_ok_and(|t| t.contains("opening zenoh session"))
    };
    wait_for(
        "every role to begin opening its session",
        Duration::from_secs(60),
        &mut [&mut learner, &mut curriculum, &mut actor, &mut router],
        || {
            ["learner", "curriculum", "actor-x", "router"]
                .into_iter()
                .all(opening)
        },
    );
    // The clients have been waiting for their router a while; the router may still be opening.
    std::thread::sleep(Duration::from_millis(500));
    stop_cleanly(&mut [&mut router, &mut learner, &mut curriculum, &mut actor]);
    assert!(
        metrics(&r.run_dir).is_empty(),
        "no iteration ran without a router"
    );
}

#[test]
fn probe_finds_a_live_role_and_fails_for_a_missing_one() {
    let r = Roles::new("multiprocess-probe", 5.0);
    let mut router = r.router();
    let mut curriculum = r.spawn("curriculum", "curriculum", &[]);
    let mut actor = r.spawn("actor-x", "actor", &["--id", "actor-x"]);
    let probe = |extra: &[&str]| {
        let mut a = vec!["probe", "--run", "mp", "--connect", &r.endpoint];
        a.extend_from_slice(extra);
        warl(&args(&a), r.tmp.path(), Duration::from_secs(30))
    };
    let ok = probe(&["--role", "curriculum", "--id", "0", "--timeout-s", "15"]);
    assert!(ok.status.success(), "{}\n{}", ok.stdout, ok.stderr);
    let j: serde_json::Value = serde_json::from_str(ok.stdout.trim()).unwrap();
    assert_eq!(j["alive"], true, "{j}");
    let ok = probe(&["--role", "actor", "--id", "actor-x", "--timeout-s", "15"]);
    assert!(ok.status.success(), "{}", ok.stderr);
    // No learner was started: the probe says so, within its timeout, with a non-zero exit.
    let t = Instant::now();
    let missing = probe(&["--role", "learner", "--id", "0", "--timeout-s", "1"]);
    assert!(!missing.status.success());
    assert!(
        missing.stderr.contains("no live learner"),
        "{}",
        missing.stderr
    );
    assert!(t.elapsed() < Duration::from_secs(20));
    let bad = probe(&["--role", "router"]);
    assert!(
        !bad.status.success() && bad.stderr.contains("--role"),
        "{}",
        bad.stderr
    );
    stop_cleanly(&mut [&mut actor, &mut curriculum, &mut router]);
}
