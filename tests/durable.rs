//! Durability at process level: a replay killed with SIGKILL mid-run comes
//! back from its last snapshot (losing at most one snapshot interval), the
//! run's counters stay truthful across the restart, and the run finishes.

mod common;
use common::*;
use protocol::tensorfile::TensorFile;
use std::time::{Duration, Instant, SystemTime};

const SNAPSHOT_EVERY_S: f64 = 2.0;

#[test]
fn a_replay_killed_mid_run_comes_back_from_its_snapshot() {
    let dir = TempDir::new("replay-kill");
    let every = format!("replay.snapshot_every_s={SNAPSHOT_EVERY_S}");
    let mut child = launch(
        &dir.0,
        "bitflip15",
        &["run.total_env_steps=150000", every.as_str()],
    );
    let snapshot = dir.0.join("checkpoints").join("replay.safetensors");
    let t = Instant::now();
    while !(snapshot.exists() && metrics(&dir.0).len() >= 6) {
        assert!(
            t.elapsed() < Duration::from_secs(300),
            "no snapshot written"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let before = metrics(&dir.0);
    let inserted_before = before.last().unwrap()["replay_inserted"].as_u64().unwrap();
    kill_and_await_restart(&dir.0, "replay");
    // The dead replay's last snapshot, which its successor reads (it writes
    // its own only an interval after it started).
    let age = SystemTime::now()
        .duration_since(std::fs::metadata(&snapshot).unwrap().modified().unwrap())
        .unwrap_or_default();
    let on_disk = TensorFile::open(&snapshot)
        .unwrap()
        .num("inserted_transitions")
        .unwrap();
    assert!(
        on_disk >= inserted_before,
        "the snapshot ({on_disk}) is older than a metrics line before the kill ({inserted_before})"
    );
    // Written every interval: the newest is at most about one old (a loaded
    // machine may take a while to write it).
    assert!(
        age.as_secs_f64() <= 3.0 * SNAPSHOT_EVERY_S,
        "the last snapshot was {age:?} old at the kill"
    );

    let status = wait_timeout(&mut child, Duration::from_secs(600)).expect("run finished in time");
    assert!(status.success(), "launcher exit: {status}");
    assert_clean(&dir.0);
    let log = std::fs::read_to_string(dir.0.join("logs").join("replay.log")).unwrap();
    assert!(
        log.contains("replay snapshot restored"),
        "replay log:\n{log}"
    );

    let lines = metrics(&dir.0);
    let last = lines.last().unwrap();
    assert_eq!(last["final"], true);
    assert_eq!(last["replay_restarts"], 1, "{last}");
    assert_eq!(
        last["actor_restarts"], 0,
        "a replay restart is no actor's: {last}"
    );
    assert_eq!(last["replay_restored"].as_u64(), Some(on_disk), "{last}");
    // Counters go on from the snapshot: the replay's inserted count never
    // drops below what the snapshot held, and what replay holds at the end
    // is what the live replay holds, at least the snapshot plus what came after.
    let after = &lines[before.len()..];
    assert!(!after.is_empty());
    for l in after {
        assert!(l["replay_inserted"].as_u64().unwrap() >= on_disk, "{l}");
    }
    assert!(last["replay_size"].as_u64().unwrap() > on_disk, "{last}");
    assert!(
        last["env_steps"].as_u64().unwrap() >= 150_000,
        "the run went on to its budget: {last}"
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.0.join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(summary["outcome"], "finished");
    assert_eq!(summary["replay_snapshot_failures"], 0, "{summary}");
    // Env steps the actors took are at least the replay's: the difference
    // is what died with the replay (and what was in flight at the end).
    assert!(
        summary["actor_env_steps"].as_u64().unwrap() >= summary["env_steps"].as_u64().unwrap(),
        "{summary}"
    );
    assert!(
        final_success(&dir.0) >= 0.9,
        "the run learned across the replay's restart: {summary}"
    );
}
