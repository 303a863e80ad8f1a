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
    let snapshot = RunFolder(&dir.0).replay_snapshot();
    let t = Instant::now();
    while !(snapshot.exists() && metrics(&dir.0).len() >= 6) {
        assert!(
            t.elapsed() < Duration::from_secs(300),
            "no snapshot written"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let before = metrics(&dir.0);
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
    assert!(on_disk > 0, "the snapshot holds the run's episodes");
    // Written every interval: the newest is at most about one old (a loaded
    // machine may take a while to write it).
    assert!(
        age.as_secs_f64() <= 3.0 * SNAPSHOT_EVERY_S,
        "the last snapshot was {age:?} old at the kill"
    );

    let status = wait_timeout(&mut child, Duration::from_secs(600)).expect("run finished in time");
    assert!(status.success(), "launcher exit: {status}");
    assert_clean(&dir.0);
    let log = std::fs::read_to_string(RunFolder(&dir.0).log("replay")).unwrap();
    assert!(
        log.contains("replay snapshot restored"),
        "replay log:\n{log}"
    );

    let lines = metrics(&dir.0);
    let last = lines.last().unwrap();
    assert!(last.is_final);
    assert_one_line_per_epoch(&lines);
    assert_eq!(last.restarts.replay_restarts, 1, "{last:?}");
    assert_eq!(
        last.restarts.actor_restarts, 0,
        "a replay restart is no actor's: {last}"
    );
    assert_eq!(Some(last.replay_restored), Some(on_disk), "{last:?}");
    // Counters go on from the snapshot: the replay's inserted count never
    // drops below what the snapshot held, and what replay holds at the end
    // is what the live replay holds, at least the snapshot plus what came after.
    // Only lines with the successor's counters: a line written while the
    // kill was under way still carries the dead replay's last report, which
    // may predate the snapshot it wrote after it.
    let after: Vec<_> = lines[before.len()..]
        .iter()
        .filter(|l| l.replay_restored > 0)
        .collect();
    assert!(!after.is_empty());
    for l in after {
        assert!(l.replay_inserted >= on_disk, "{l:?}");
    }
    assert!(last.replay_size > on_disk, "{last:?}");
    assert!(
        last.env_steps >= 150_000,
        "the run went on to its budget: {last}"
    );
    let summary = summary(&dir.0);
    assert_eq!(summary.outcome, Outcome::Finished);
    assert_eq!(summary.replay_snapshot_failures, 0, "{summary:?}");
    // Env steps the actors took are at least the replay's: the difference
    // is what died with the replay (and what was in flight at the end).
    assert!(summary.actor_env_steps >= summary.env_steps, "{summary:?}");
    assert!(
        final_success(&dir.0) >= 0.9,
        "the run learned across the replay's restart: {summary}"
    );
}

#[test]
fn a_run_whose_launcher_was_killed_goes_on_with_resume() {
    let dir = TempDir::new("resume");
    // Room for the kill: a fast host spends 120,000 env steps in about 6 s.
    let budget = 300_000u64;
    interrupted_run(&dir.0, budget, SNAPSHOT_EVERY_S, 8);
    let run_id = config(&dir.0).run.run_id;
    let before = metrics(&dir.0);
    let good_before = before.last().unwrap().test_success;
    let bytes_before = std::fs::read(RunFolder(&dir.0).metrics()).unwrap();
    let launches_before = std::fs::read(RunFolder(&dir.0).launches()).unwrap();
    // A cut line, as a kill in the middle of a write leaves.
    use std::io::Write;
    std::fs::OpenOptions::new()
        .append(true)
        .open(RunFolder(&dir.0).metrics())
        .unwrap()
        .write_all(b"{\"epoch\": 9")
        .unwrap();

    let run_dir = dir.0.display().to_string();
    let out = hindsight(&["launch", "--resume", &run_dir, "--quiet"])
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "resume failed: {said}");
    assert!(said.contains("cut short"), "{said}");
    assert_clean(&dir.0);
    assert_eq!(config(&dir.0).run.run_id, run_id, "the same run");

    // Appended to, never rewritten: the first launch's bytes stand as
    // they were, less the cut line.
    let bytes_after = std::fs::read(RunFolder(&dir.0).metrics()).unwrap();
    assert!(
        bytes_after.starts_with(&bytes_before),
        "metrics.jsonl was rewritten"
    );
    let launches_after = std::fs::read(RunFolder(&dir.0).launches()).unwrap();
    assert!(
        launches_after.starts_with(&launches_before),
        "launches.jsonl was rewritten"
    );
    let lines = metrics(&dir.0);
    let last = lines.last().unwrap();
    assert!(last.is_final);
    assert!(last.env_steps >= budget, "{last:?}");
    // One curve across both launches: epochs never repeat, wall clock and
    // env steps go on from where the first launch stopped.
    for w in lines.windows(2) {
        assert!(w[0].epoch < w[1].epoch, "{} then {}", w[0], w[1]);
        assert!(w[0].wall_s <= w[1].wall_s, "{} then {}", w[0], w[1]);
        assert!(w[0].env_steps <= w[1].env_steps);
    }
    let after = &lines[before.len()..];
    assert!(!after.is_empty());
    // (The first line after the resume may come before the new replay's
    // first stats message; the last has them.)
    assert!(
        last.replay_restored > 0,
        "the replay came back from its snapshot: {last}"
    );
    for l in after {
        assert!(
            l.test_success >= good_before.min(0.9) - 0.2,
            "the resumed learner went on from its state: {l}"
        );
    }
    let learner_log = std::fs::read_to_string(RunFolder(&dir.0).log("learner")).unwrap();
    assert!(
        learner_log.contains("learner state restored"),
        "{learner_log}"
    );
    let launches = std::fs::read_to_string(RunFolder(&dir.0).launches()).unwrap();
    assert_eq!(launches.lines().count(), 2, "{launches}");
    let summary = summary(&dir.0);
    assert_eq!(summary.outcome, Outcome::Finished);
    assert!(summary.epochs == lines.len(), "{summary:?}");
    assert!(final_success(&dir.0) >= 0.9, "{summary:?}");

    // A finished run is not resumed, nor one asked to change its settings.
    let out = hindsight(&["launch", "--resume", &run_dir, "--quiet"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("finished its budget"));
    let out = hindsight(&["launch", "--resume", &run_dir, "--set", "learner.lr=0.1"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("learner.lr"));
}

/// A small tmpfs as the run folder; None (with the reason printed) where
/// this machine cannot mount one (not root).
struct SmallDisk(std::path::PathBuf);

impl SmallDisk {
    fn new(dir: &std::path::Path, size: &str) -> Option<SmallDisk> {
        std::fs::create_dir_all(dir).unwrap();
        let ok = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(dir)
            .stderr(std::process::Stdio::piped())
            .output()
            .map(|o| {
                if !o.status.success() {
                    eprintln!(
                        "skipped: cannot mount a tmpfs ({})",
                        String::from_utf8_lossy(&o.stderr).trim()
                    );
                }
                o.status.success()
            })
            .unwrap_or(false);
        ok.then(|| SmallDisk(dir.to_path_buf()))
    }
}

impl Drop for SmallDisk {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount").arg(&self.0).status();
    }
}

#[test]
fn a_full_disk_is_said_and_leaves_the_last_snapshot_and_state_loadable() {
    let dir = TempDir::new("fulldisk");
    let Some(disk) = SmallDisk::new(&dir.0.join("disk"), "4m") else {
        return;
    };
    let run_dir = disk.0.join("run");
    let mut child = launch(
        &run_dir,
        "bitflip15",
        &["run.total_env_steps=300000", "replay.snapshot_every_s=1"],
    );
    let status = wait_timeout(&mut child, Duration::from_secs(600)).expect("run ended in time");
    assert_clean(&run_dir);
    let log = std::fs::read_to_string(RunFolder(&run_dir).log("replay")).unwrap();
    assert!(
        log.contains("No space left on device"),
        "replay log:\n{log}"
    );
    // Whatever the run's end, what is on disk is whole: the snapshot and
    // the state written before the disk filled, no half-written files.
    let ck = RunFolder(&run_dir).checkpoints();
    let snap = TensorFile::open(&ck.join("replay.safetensors")).unwrap();
    assert!(snap.num("inserted_transitions").unwrap() > 0);
    learner::checkpoint::LearnerState::load(&ck.join("learner-state.safetensors")).unwrap();
    for e in std::fs::read_dir(&ck).unwrap().flatten() {
        assert!(
            !e.file_name().to_string_lossy().ends_with(".tmp"),
            "a temporary file stayed: {:?}",
            e.file_name()
        );
    }
    if RunFolder(&run_dir).summary().exists() {
        let summary = summary(&run_dir);
        assert!(
            summary.replay_snapshot_failures > 0,
            "{status}: {summary:?}"
        );
    }
}
