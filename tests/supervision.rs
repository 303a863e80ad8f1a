//! The launcher's supervision, with real processes: SIGTERM stops a run as
//! Ctrl-C does; a process stopped by a signal is restarted, not taken as
//! done; a crash-looping process is restarted with growing delays, not 20
//! times in a second; a hung process trips the watchdog, which names it.

mod common;
use common::*;
use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::{Mutex, mpsc};
use std::time::{Duration, Instant};

/// `hindsight launch` with its stderr lines delivered to a channel.
fn launch_watched(run_dir: &std::path::Path, sets: &[&str]) -> (Child, mpsc::Receiver<String>) {
    let mut cmd = Command::new(bin_dir().join("hindsight"));
    cmd.current_dir(repo_root())
        .args(["launch", "--preset", "bitflip15", "--quiet", "--run-dir"])
        .arg(run_dir)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    for s in sets {
        cmd.arg("--set").arg(s);
    }
    let mut child = cmd.spawn().expect("start the launcher");
    let err = child.stderr.take().unwrap();
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(err).lines().map_while(Result::ok) {
            eprintln!("launcher: {line}");
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    (child, rx)
}

/// One run of this file at a time: the timings below (restart delays, the
/// watchdog) are about the launcher, not about a machine shared four ways.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

fn signal(pid: i32, sig: i32) {
    // SAFETY: kill(2) on a process of this test's run.
    unsafe { libc::kill(pid, sig) };
}

#[test]
fn sigterm_stops_a_run_like_ctrl_c_and_writes_its_summary() {
    let _one = serial();
    let dir = TempDir::new("sigterm");
    let mut child = launch(&dir.0, "bitflip15", &["run.total_env_steps=100000000"]);
    assert!(wait_for_lines(&dir.0, 1, Duration::from_secs(300)));
    signal(child.id() as i32, libc::SIGTERM);
    let status = wait_timeout(&mut child, Duration::from_secs(20)).expect("launcher stopped");
    assert_eq!(
        status.code(),
        Some(130),
        "a stopped run is not a finished one"
    );
    assert_eq!(summary(&dir.0).outcome, Outcome::Interrupted);
    assert_clean(&dir.0);
}

#[test]
fn an_actor_stopped_by_sigterm_is_restarted_not_taken_as_done() {
    let _one = serial();
    let dir = TempDir::new("actor-sigterm");
    // Room for the restart: a fast host spends 60,000 env steps in about
    // 3 s, close to what a stop and a restart after its back-off take.
    let mut child = launch(&dir.0, "bitflip15", &["run.total_env_steps=200000"]);
    assert!(wait_for_lines(&dir.0, 1, Duration::from_secs(300)));
    let victim = pid_of(&dir.0, "actor-0");
    signal(victim, libc::SIGTERM);
    let t = Instant::now();
    while pid_of(&dir.0, "actor-0") == victim {
        assert!(
            t.elapsed() < Duration::from_secs(30),
            "actor-0 was not restarted"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let status = wait_timeout(&mut child, Duration::from_secs(300)).expect("run finished");
    assert!(status.success(), "launcher exit: {status}");
    let s = summary(&dir.0);
    assert_eq!(s.restarts.actor_restarts, 1, "{s:?}");
    assert_eq!(s.outcome, Outcome::Finished);
    assert!(final_success(&dir.0) >= 0.9, "{s:?}");
    assert_clean(&dir.0);
}

#[test]
fn a_crash_looping_process_is_restarted_with_growing_delays() {
    let _one = serial();
    let dir = TempDir::new("crashloop");
    let (mut child, lines) = launch_watched(&dir.0, &["run.total_env_steps=100000000"]);
    assert!(wait_for_lines(&dir.0, 1, Duration::from_secs(300)));
    // Every new actor now fails at once: its config no longer parses.
    let config = RunFolder(&dir.0).config();
    let good = std::fs::read_to_string(&config).unwrap();
    std::fs::write(&config, "not = [valid").unwrap();
    signal(pid_of(&dir.0, "actor-0"), libc::SIGKILL);
    let t = Instant::now();
    let mut delays = Vec::new();
    while t.elapsed() < Duration::from_secs(8) {
        if let Ok(l) = lines.recv_timeout(Duration::from_millis(100))
            && l.starts_with("actor-0 exited")
        {
            let d: f64 = l
                .split("restarting it in ")
                .nth(1)
                .and_then(|r| r.split(' ').next())
                .and_then(|v| v.parse().ok())
                .unwrap_or_else(|| panic!("no delay in {l:?}"));
            delays.push(d);
        }
    }
    signal(child.id() as i32, libc::SIGINT);
    wait_timeout(&mut child, Duration::from_secs(20)).expect("launcher stopped");
    std::fs::write(&config, good).unwrap();
    // 0.25, 0.5, 1, 2, 4 s: five tries in 8 s, each twice as patient.
    assert!(delays.len() >= 4 && delays.len() <= 6, "delays {delays:?}");
    for w in delays.windows(2) {
        assert!((w[1] / w[0] - 2.0).abs() < 1e-6, "delays {delays:?}");
    }
    assert_clean(&dir.0);
}

#[test]
fn a_hung_actor_trips_the_watchdog_which_names_it() {
    let _one = serial();
    let dir = TempDir::new("watchdog");
    let (mut child, lines) = launch_watched(
        &dir.0,
        &[
            "run.total_env_steps=100000000",
            "run.actors=1",
            "run.watchdog_s=8",
        ],
    );
    assert!(wait_for_lines(&dir.0, 1, Duration::from_secs(300)));
    // Frozen: alive, but neither stepping nor reporting.
    signal(pid_of(&dir.0, "actor-0"), libc::SIGSTOP);
    let status = wait_timeout(&mut child, Duration::from_secs(60)).expect("watchdog fired");
    assert_eq!(status.code(), Some(1), "a stalled run fails");
    let said: Vec<String> = lines.try_iter().collect();
    assert!(
        said.iter()
            .any(|l| l.starts_with("no env-step progress") && l.contains("actor-0")),
        "{said:?}"
    );
    assert_eq!(summary(&dir.0).outcome, Outcome::Failed);
    assert_clean(&dir.0);
}
