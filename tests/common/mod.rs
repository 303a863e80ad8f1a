//! Helpers for the process-level tests: they start the real binaries.
// Each test binary uses its own part of these.
#![allow(dead_code, unused_imports)]

pub use actor::evaluate::Evaluation;
pub use hindsight::outputs::{MetricsLine, Outcome, Summary};
pub use protocol::run_folder::RunFolder;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// target/release, where `cargo build --release --workspace` put the binaries.
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test binary path");
    let dir = exe
        .parent()
        .and_then(|d| d.parent())
        .expect("target/<profile>")
        .to_path_buf();
    for b in ["hindsight", "replay", "learner", "actor"] {
        assert!(
            dir.join(b).is_file(),
            "{} is missing: run `cargo build --release --workspace` before the tests (deploy/test.sh does)",
            dir.join(b).display()
        );
    }
    dir
}

pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A fresh run folder under the system's temp dir, removed on drop.
pub struct TempDir(pub PathBuf);

impl TempDir {
    pub fn new(tag: &str) -> Self {
        let p = std::env::temp_dir().join(format!(
            "hindsight-test-{tag}-{}-{}",
            std::process::id(),
            protocol::now_ns()
        ));
        std::fs::create_dir_all(&p).unwrap();
        TempDir(p)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        // HINDSIGHT_KEEP_TEST_DIRS=1 keeps run folders (logs) for a look.
        if std::env::var_os("HINDSIGHT_KEEP_TEST_DIRS").is_some() {
            eprintln!("kept {}", self.0.display());
            return;
        }
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Starts `hindsight launch` on a preset with overrides.
pub fn launch(run_dir: &Path, preset: &str, sets: &[&str]) -> Child {
    let mut cmd = Command::new(bin_dir().join("hindsight"));
    cmd.current_dir(repo_root())
        .arg("launch")
        .arg("--preset")
        .arg(preset)
        .arg("--run-dir")
        .arg(run_dir)
        .arg("--quiet")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::inherit());
    for s in sets {
        cmd.arg("--set").arg(s);
    }
    cmd.spawn().expect("start the launcher")
}

pub fn wait_timeout(child: &mut Child, limit: Duration) -> Option<std::process::ExitStatus> {
    let t = Instant::now();
    while t.elapsed() < limit {
        if let Some(s) = child.try_wait().unwrap() {
            return Some(s);
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = child.kill();
    let _ = child.wait();
    None
}

/// The run's metrics lines so far (none before the first).
pub fn metrics(run_dir: &Path) -> Vec<MetricsLine> {
    let path = RunFolder(run_dir).metrics();
    if !path.exists() {
        return Vec::new();
    }
    hindsight::outputs::read_metrics(&path).expect("metrics lines")
}

/// A run writes each epoch once, in order: a final report never repeats
/// the last epoch's line.
pub fn assert_one_line_per_epoch(lines: &[MetricsLine]) {
    let epochs: Vec<u64> = lines.iter().map(|l| l.epoch).collect();
    assert!(
        epochs.windows(2).all(|w| w[0] < w[1]),
        "epochs not strictly increasing: {epochs:?}"
    );
    let finals = lines.iter().filter(|l| l.is_final).count();
    assert_eq!(finals, 1, "one final line, the last: {epochs:?}");
}

pub fn config(run_dir: &Path) -> protocol::RunConfig {
    let text =
        std::fs::read_to_string(RunFolder(run_dir).config()).expect("run folder has config.toml");
    protocol::RunConfig::from_toml_str(&text, &[]).expect("resolved config is valid")
}

pub fn pid_of(run_dir: &Path, role: &str) -> i32 {
    std::fs::read_to_string(RunFolder(run_dir).pid(role))
        .expect("pid file")
        .trim()
        .parse()
        .unwrap()
}

pub fn alive(pid: i32) -> bool {
    // A zombie still answers kill(0); read its state instead.
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(s) => !s
            .rsplit(')')
            .next()
            .unwrap_or("")
            .trim_start()
            .starts_with('Z'),
        Err(_) => false,
    }
}

/// Every process the run started is gone, and its domain left nothing in /dev/shm.
pub fn assert_clean(run_dir: &Path) {
    for e in std::fs::read_dir(RunFolder(run_dir).pids())
        .unwrap()
        .flatten()
    {
        let pid: i32 = std::fs::read_to_string(e.path())
            .unwrap()
            .trim()
            .parse()
            .unwrap();
        assert!(
            !alive(pid),
            "{:?} (pid {pid}) outlived the run",
            e.file_name()
        );
    }
    let domain = config(run_dir).domain();
    let left = protocol::transport::domain_shm_files(&domain);
    assert!(left.is_empty(), "left in /dev/shm: {left:?}");
}

pub fn wait_for_lines(run_dir: &Path, n: usize, limit: Duration) -> bool {
    let t = Instant::now();
    while t.elapsed() < limit {
        if metrics(run_dir).len() >= n {
            return true;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    false
}

/// A finished run's headline figure: mean test success of its last epochs.
pub fn final_success(run_dir: &Path) -> f64 {
    let s = summary(run_dir);
    s.final_test_success
        .unwrap_or_else(|| panic!("summary has no final_test_success: {s:?}"))
}

pub fn best_success(lines: &[MetricsLine]) -> f64 {
    lines.iter().map(|l| l.test_success).fold(0.0, f64::max)
}

/// Where a run solved its task as every table counts it (the first epoch
/// whose 5-epoch moving mean of test success is ≥ 0.9), asserted to be
/// within `budget` env steps (one epoch's rounding allowed).
pub fn assert_solved_within(
    run_dir: &Path,
    lines: &[MetricsLine],
    budget: u64,
) -> hindsight::outputs::Evaluation {
    let summary = summary(run_dir);
    let solved = summary.solved_at.unwrap_or_else(|| {
        panic!(
            "no 5 epochs in a row averaged 0.9 within {budget} steps (best epoch {}): {summary:?}",
            best_success(lines)
        )
    });
    assert!(solved.env_steps <= budget + 100, "{solved:?}");
    solved
}

/// SIGKILLs the run's process `role` and waits for the launcher to start
/// its successor; returns the successor's pid.
pub fn kill_and_await_restart(run_dir: &Path, role: &str) -> i32 {
    let victim = pid_of(run_dir, role);
    // SAFETY: kill(2) on a process of this test's run.
    unsafe { libc::kill(victim, libc::SIGKILL) };
    let t = Instant::now();
    while pid_of(run_dir, role) == victim {
        assert!(
            t.elapsed() < Duration::from_secs(30),
            "{role} was not restarted"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let pid = pid_of(run_dir, role);
    assert!(alive(pid), "restarted {role} runs");
    pid
}

/// `hindsight evaluate` on the run's final policy, or on `checkpoint`.
pub fn evaluate(
    run_dir: &std::path::Path,
    episodes: usize,
    checkpoint: Option<&std::path::Path>,
) -> Evaluation {
    let mut cmd = std::process::Command::new(bin_dir().join("hindsight"));
    cmd.args(["evaluate", "--episodes", &episodes.to_string(), "--run-dir"])
        .arg(run_dir);
    if let Some(c) = checkpoint {
        cmd.arg("--checkpoint").arg(c);
    }
    let out = cmd.output().expect("hindsight evaluate runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON report")
}

/// `hindsight ARGS…` from the repository root, without input.
pub fn hindsight(args: &[&str]) -> Command {
    let mut cmd = Command::new(bin_dir().join("hindsight"));
    cmd.current_dir(repo_root()).args(args).stdin(Stdio::null());
    cmd
}

/// A bit-flipping run of `budget` env steps started in `run_dir` and its
/// launcher killed (the machine going down, as far as the run can tell)
/// once it has saved a replay snapshot, a learner state and `lines`
/// metrics lines; returns when every process of it is gone.
pub fn interrupted_run(run_dir: &Path, budget: u64, snapshot_every_s: f64, lines: usize) {
    interrupted_run_holding(run_dir, budget, snapshot_every_s, lines, &[]);
}

/// As [`interrupted_run`], killed only once `checkpoints/` also holds each
/// of `files` (for example the kept copy before the newest snapshot, which
/// a slow machine may not have written by the time the first one is there).
pub fn interrupted_run_holding(
    run_dir: &Path,
    budget: u64,
    snapshot_every_s: f64,
    lines: usize,
    files: &[&str],
) {
    let total = format!("run.total_env_steps={budget}");
    let every = format!("replay.snapshot_every_s={snapshot_every_s}");
    let mut child = launch(run_dir, "bitflip15", &[total.as_str(), every.as_str()]);
    let checkpoints = RunFolder(run_dir).checkpoints();
    let saved = |name: &str| checkpoints.join(name).exists();
    let t = Instant::now();
    while !(saved("replay.safetensors")
        && saved("learner-state.safetensors")
        && files.iter().all(|f| saved(f))
        && metrics(run_dir).len() >= lines)
    {
        assert!(t.elapsed() < Duration::from_secs(300), "no state saved");
        assert!(
            child.try_wait().unwrap().is_none(),
            "the run ended before it could be interrupted"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let pids: Vec<i32> = ["replay", "learner", "actor-0", "evaluator"]
        .iter()
        .map(|r| pid_of(run_dir, r))
        .collect();
    child.kill().unwrap();
    child.wait().unwrap();
    assert_all_exit(&pids);
    assert!(
        metrics(run_dir).last().unwrap().env_steps < budget,
        "killed before the end"
    );
}

/// Ends the run at once, as a forged FINAL snapshot would, unless refused:
/// well-formed for this run's DQN, bearing the run's learner id (read from
/// `config.toml`, as any process of the user can), flagged final, at the
/// version the real learner would send next.
pub fn forged_final_snapshot(
    cfg: &protocol::RunConfig,
    version: u64,
) -> (protocol::PolicyHeader, Vec<f32>) {
    let d = cfg.shape().dims;
    let mut sizes = vec![d.obs + d.goal];
    sizes.extend(&cfg.learner.hidden);
    sizes.push(cfg.env.bits);
    let n = algos::shared::n_weights(&sizes);
    let header = protocol::PolicyHeader {
        flags: protocol::POLICY_FINAL,
        version,
        layout_hash: algos::shared::layout_hash("dqn", &sizes),
        env_steps: cfg.run.total_env_steps,
        ..protocol::PolicyHeader::new(&d, cfg.run.run_id, cfg.run.learner_id, n)
    };
    let mut payload = vec![0.0f32; protocol::policy_len(&d, n)];
    // Standard deviations of 1.
    payload[d.obs..2 * d.obs].fill(1.0);
    payload[2 * d.obs + d.goal..2 * (d.obs + d.goal)].fill(1.0);
    (header, payload)
}

/// Waits until every process of `pids` is gone: at most 10 s, as a run's
/// processes take after their launcher's death.
pub fn assert_all_exit(pids: &[i32]) {
    let t = Instant::now();
    while pids.iter().any(|&p| alive(p)) {
        assert!(
            t.elapsed() < Duration::from_secs(10),
            "processes outlived their launcher"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A finished (or stopped) run's `summary.json`.
pub fn summary(run_dir: &Path) -> Summary {
    hindsight::outputs::read_json(&RunFolder(run_dir).summary()).expect("summary.json")
}

/// An actor host's `summary.json` (`hindsight join`).
pub fn host_summary(run_dir: &Path) -> hindsight::outputs::HostSummary {
    hindsight::outputs::read_json(&RunFolder(run_dir).summary()).expect("summary.json")
}

/// The test virtual environment's Python (TensorBoard, Gymnasium,
/// Gymnasium-Robotics with MuJoCo, and this repository's package):
/// `deploy/test.sh` makes it and sets it.
pub fn test_python() -> Option<String> {
    let p = std::env::var("HINDSIGHT_TEST_PYTHON").ok();
    if let Ok(why) = std::env::var("HINDSIGHT_TEST_PYTHON_SKIPPED") {
        eprintln!("skipped: no test Python ({why})");
        return None;
    }
    if p.is_none() {
        // CI runs deploy/test.sh, which always sets it: there, a missing
        // reader is a failure, not a skip.
        assert!(
            std::env::var_os("CI").is_none(),
            "HINDSIGHT_TEST_PYTHON is not set: run the tests with deploy/test.sh"
        );
        eprintln!("skipped: HINDSIGHT_TEST_PYTHON is not set (deploy/test.sh sets it)");
    }
    p
}
