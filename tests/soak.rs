//! `hindsight soak` end to end: a bit-flipping run whose processes are
//! killed at random for a while still finishes its budget and learns, and
//! the report accounts for every kill.

mod common;
use common::*;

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
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("soak.json")).unwrap()).unwrap();
    assert_eq!(r["outcome"], "finished", "{r}");
    let kills: u64 = r["kills"]
        .as_object()
        .unwrap()
        .values()
        .map(|v| v.as_u64().unwrap())
        .sum();
    let restarts: u64 = r["restarts"]
        .as_object()
        .unwrap()
        .values()
        .map(|v| v.as_u64().unwrap())
        .sum();
    assert!(kills >= 4, "{r}");
    // Every kill before the budget was spent is a restart.
    assert!(restarts <= kills && restarts + 2 >= kills, "{r}");
    assert_eq!(r["rejected"], 0, "{r}");
    assert!(r["env_steps"].as_u64().unwrap() >= 500_000, "{r}");
    assert!(r["final_test_success"].as_f64().unwrap() >= 0.9, "{r}");
    for kind in ["replay", "learner", "actor", "evaluator"] {
        assert!(
            r["peak_rss_mib"][kind]["all"].as_f64().unwrap() > 0.0,
            "{kind}: {r}"
        );
    }
}
