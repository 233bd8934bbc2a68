//! Helpers shared by the process-level tests: temp dirs, child processes that cannot leak,
//! small training configs, metrics.jsonl reading.
#![allow(dead_code)]

use std::fs::{self, File, OpenOptions};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

pub const WARL: &str = env!("CARGO_BIN_EXE_warl");

/// A directory under cargo's target tmp dir, removed on drop unless the test failed
/// (then it is kept, and its path printed, for the logs).
pub struct TempDir(PathBuf);

impl TempDir {
    pub fn new(tag: &str) -> Self {
        static N: AtomicUsize = AtomicUsize::new(0);
        let p = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!(
            "{tag}-{}-{}",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        ));
        let _ = fs::remove_dir_all(&p);
        fs::create_dir_all(&p).unwrap();
        TempDir(p)
    }
    pub fn path(&self) -> &Path {
        &self.0
    }
    pub fn join(&self, p: impl AsRef<Path>) -> PathBuf {
        self.0.join(p)
    }
    pub fn s(&self) -> String {
        self.0.display().to_string()
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        if std::thread::panicking() {
            eprintln!("kept {} for inspection", self.0.display());
        } else {
            let _ = fs::remove_dir_all(&self.0);
        }
    }
}

/// A child `warl` process with stdout and stderr in log files; killed (SIGKILL) and reaped
/// on drop, so nothing leaks even when an assertion fails.
pub struct Proc {
    pub name: String,
    child: Option<Child>,
    pub stdout: PathBuf,
    pub stderr: PathBuf,
}

fn log_file(p: &Path) -> File {
    OpenOptions::new()
        .create(true)
        .append(true)
        .open(p)
        .unwrap()
}

impl Proc {
    pub fn spawn(name: &str, args: &[String], logs: &Path) -> Proc {
        let stdout = logs.join(format!("{name}.out"));
        let stderr = logs.join(format!("{name}.err"));
        let child = Command::new(WARL)
            .args(args)
            .current_dir(logs)
            .env("RUST_BACKTRACE", "0")
            .env("NO_COLOR", "1")
            .stdin(Stdio::null())
            .stdout(log_file(&stdout))
            .stderr(log_file(&stderr))
            .spawn()
            .unwrap_or_else(|e| panic!("spawning {WARL} ({name}): {e}"));
        Proc {
            name: name.to_string(),
            child: Some(child),
            stdout,
            stderr,
        }
    }
    pub fn pid(&self) -> u32 {
        self.child.as_ref().expect("reaped").id()
    }
    /// `kill -TERM pid`, the way an operator stops a role.
    pub fn sigterm(&self) {
        if let Some(c) = &self.child {
            let st = Command::new("kill")
                .arg("-TERM")
                .arg(c.id().to_string())
                .status()
                .expect("running kill");
            assert!(st.success(), "kill -TERM {} ({}) failed", c.id(), self.name);
        }
    }
    /// SIGKILL (a crash) and reap.
    pub fn kill(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
    pub fn try_status(&mut self) -> Option<ExitStatus> {
        let c = self.child.as_mut()?;
        c.try_wait().expect("try_wait")
    }
    /// Waits up to `d` for the process to exit; `None` if it is still running.
    pub fn wait_timeout(&mut self, d: Duration) -> Option<ExitStatus> {
        let t = Instant::now();
        loop {
            if let Some(s) = self.try_status() {
                self.child = None;
                return Some(s);
            }
            if t.elapsed() >= d {
                return None;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }
    pub fn stdout_text(&self) -> String {
        fs::read_to_string(&self.stdout).unwrap_or_default()
    }
    pub fn stderr_text(&self) -> String {
        fs::read_to_string(&self.stderr).unwrap_or_default()
    }
    /// The last `n` log lines worth reading (debug PROFILE lines filtered out).
    pub fn log_tail(&self, n: usize) -> String {
        let text = self.stderr_text();
        let lines: Vec<&str> = text.lines().filter(|l| !l.starts_with("PROFILE")).collect();
        let start = lines.len().saturating_sub(n);
        format!(
            "--- {} (stderr, last {} lines) ---\n{}\n--- {} stdout ---\n{}",
            self.name,
            lines.len() - start,
            lines[start..].join("\n"),
            self.name,
            self.stdout_text()
        )
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.kill();
    }
}

/// Result of a `warl` command run to completion.
pub struct Run {
    pub status: ExitStatus,
    pub stdout: String,
    pub stderr: String,
    pub wall: Duration,
}

/// Runs `warl args...` to completion (killed after `timeout`, which fails the test).
pub fn warl(args: &[String], dir: &Path, timeout: Duration) -> Run {
    static N: AtomicUsize = AtomicUsize::new(0);
    let name = format!("cmd{}", N.fetch_add(1, Ordering::Relaxed));
    let t = Instant::now();
    let mut p = Proc::spawn(&name, args, dir);
    let status = match p.wait_timeout(timeout) {
        Some(s) => s,
        None => {
            let tail = p.log_tail(40);
            p.kill();
            panic!(
                "`warl {}` did not finish within {timeout:?}\n{tail}",
                args.join(" ")
            );
        }
    };
    let r = Run {
        status,
        stdout: p.stdout_text(),
        stderr: p.stderr_text(),
        wall: t.elapsed(),
    };
    let _ = fs::remove_file(&p.stdout);
    let _ = fs::remove_file(&p.stderr);
    r
}

pub fn args(a: &[&str]) -> Vec<String> {
    a.iter().map(|s| s.to_string()).collect()
}

/// A free loopback TCP port (bound to :0, then released).
pub fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    l.local_addr().unwrap().port()
}

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

/// configs/train/default.toml with `overrides` applied (`"section.key"` -> value; a key not
/// in the file is added, which is how the unknown-key tests are built). Written to `dir`.
pub fn train_config(dir: &Path, name: &str, overrides: &[(&str, toml::Value)]) -> PathBuf {
    let text = fs::read_to_string(repo_root().join("configs/train/default.toml")).unwrap();
    let mut v: toml::Table = toml::from_str(&text).unwrap();
    for (path, val) in overrides {
        let (section, key) = path.split_once('.').expect("section.key");
        let t = v
            .entry(section.to_string())
            .or_insert_with(|| toml::Value::Table(Default::default()))
            .as_table_mut()
            .unwrap();
        t.insert(key.to_string(), val.clone());
    }
    let p = dir.join(name);
    fs::write(&p, toml::to_string(&v).unwrap()).unwrap();
    p
}

/// Small networks so that the learner's updates take milliseconds.
pub fn small_nets() -> Vec<(&'static str, toml::Value)> {
    let w = || toml::Value::Array(vec![toml::Value::Integer(64), toml::Value::Integer(64)]);
    vec![("policy.actor_hidden", w()), ("policy.critic_hidden", w())]
}

/// Trains `iterations` iterations of `task` on the Go2 (one actor, 4 robots, [`small_nets`])
/// as run `run` under `tmp/runs`, and returns the run directory.
pub fn train_small(tmp: &TempDir, run: &str, task: &str, iterations: u32) -> PathBuf {
    let cfg = train_config(tmp.path(), &format!("train-{run}.toml"), &small_nets());
    let runs = tmp.join("runs");
    let r = warl(
        &args(&[
            "train",
            "--run",
            run,
            "--runs-dir",
            &runs.display().to_string(),
            "--config",
            &cfg.display().to_string(),
            "--task",
            task,
            "--robot",
            "go2",
            "--iterations",
            &iterations.to_string(),
            "--envs",
            "4",
            "--actors",
            "1",
            "--no-progress",
        ]),
        tmp.path(),
        Duration::from_secs(90),
    );
    assert!(r.status.success(), "train {task}: {}", r.stderr);
    runs.join(run)
}

/// Complete lines of metrics.jsonl (a line still being written is skipped).
pub fn metrics(run_dir: &Path) -> Vec<serde_json::Value> {
    let Ok(text) = fs::read_to_string(run_dir.join("metrics.jsonl")) else {
        return Vec::new();
    };
    let complete = match text.rfind('\n') {
        Some(i) => &text[..=i],
        None => "",
    };
    complete
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("bad metrics line {l}: {e}")))
        .collect()
}

/// Every line of a JSON-lines file (distill.jsonl, an eval trace).
pub fn read_jsonl(p: &Path) -> Vec<serde_json::Value> {
    fs::read_to_string(p)
        .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{}: {l}: {e}", p.display())))
        .collect()
}

pub fn read_json(p: &Path) -> serde_json::Value {
    serde_json::from_slice(&fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display())))
        .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

pub fn actors_of(m: &serde_json::Value) -> Vec<String> {
    let mut a: Vec<String> = m["actors"]
        .as_array()
        .expect("actors")
        .iter()
        .map(|x| x.as_str().unwrap().to_string())
        .collect();
    a.sort();
    a
}
