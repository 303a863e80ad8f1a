//! `hindsight soak` end to end: a bit-flipping run whose processes are
//! killed at random for a while still finishes its budget and learns, and
//! the report accounts for every kill.

mod common;
use common::*;
use std::time::Duration;

#[test]
fn a_soaked_run_finishes_learned_and_its_report_counts_the_kills() {
    let dir = TempDir::new("soak");
    let run_dir = dir.0.join("run");
    let out = std::process::Command::new(bin_dir().join("hindsight"))
        .current_dir(repo_root())
        .args([
            "soak",
            "--minutes",
            "0.6",
            "--kill-every-s",
            "3",
            "--finish-minutes",
            "5",
        ])
        .args([
            "--set",
            "run.total_env_steps=500000",
            "--set",
            "replay.snapshot_every_s=2",
        ])
        .arg("--run-dir")
        .arg(&run_dir)
        .stdin(std::process::Stdio::null())
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "soak failed: {said}");
    assert_clean(&run_dir);
    let r: hindsight::outputs::SoakReport =
        hindsight::outputs::read_json(&RunFolder(&run_dir).soak()).unwrap();
    assert_eq!(r.outcome, Some(Outcome::Finished), "{r:?}");
    let kills: u64 = r.kills.values().sum();
    let restarts = r.restarts.total();
    assert!(kills >= 4, "{r:?}");
    // Every kill before the budget was spent is a restart.
    assert!(restarts <= kills && restarts + 2 >= kills, "{r:?}");
    assert_eq!(r.rejected, 0, "{r:?}");
    assert!(r.env_steps >= 500_000, "{r:?}");
    assert!(r.final_test_success.is_some_and(|s| s >= 0.9), "{r:?}");
    for kind in ["replay", "learner", "actor", "evaluator"] {
        assert!(
            r.peak_rss_mib.get(kind).is_some_and(|p| p.all > 0.0),
            "{kind}: {r:?}"
        );
    }
}

#[test]
fn stopping_a_soak_stops_its_run() {
    let dir = TempDir::new("soak-stop");
    let run_dir = dir.0.join("run");
    let mut soak = std::process::Command::new(bin_dir().join("hindsight"))
        .current_dir(repo_root())
        .args(["soak", "--minutes", "5", "--kill-every-s", "60"])
        .args(["--set", "run.total_env_steps=50000000"])
        .arg("--run-dir")
        .arg(&run_dir)
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    assert!(
        wait_for_lines(&run_dir, 1, Duration::from_secs(300)),
        "the soak's run never reported an epoch"
    );
    // SAFETY: kill(2) on a child this test started.
    unsafe { libc::kill(soak.id() as i32, libc::SIGTERM) };
    wait_timeout(&mut soak, Duration::from_secs(10)).expect("the soak did not stop");
    // The launcher is told by the kernel that its parent is gone and stops
    // the run as on Ctrl-C.
    let t = std::time::Instant::now();
    while !processes_naming(&run_dir).is_empty() && t.elapsed() < Duration::from_secs(40) {
        std::thread::sleep(Duration::from_millis(200));
    }
    assert_eq!(
        processes_naming(&run_dir),
        Vec::<String>::new(),
        "outlived the soak"
    );
    assert_eq!(summary(&run_dir).outcome, Outcome::Interrupted);
    assert_clean(&run_dir);
}

/// The command lines of the live processes that name `dir`.
fn processes_naming(dir: &std::path::Path) -> Vec<String> {
    let dir = dir.to_string_lossy().to_string();
    std::fs::read_dir("/proc")
        .unwrap()
        .flatten()
        .filter(|e| {
            e.file_name()
                .to_string_lossy()
                .parse::<i32>()
                .is_ok_and(alive)
        })
        .filter_map(|e| std::fs::read(e.path().join("cmdline")).ok())
        .map(|c| String::from_utf8_lossy(&c).replace('\0', " "))
        .filter(|c| c.contains(&dir))
        .collect()
}
