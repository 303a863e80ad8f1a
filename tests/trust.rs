//! The trust boundaries at process level, each case as a user's mistake or
//! a damaged disk would make it: a new run aimed at a folder that holds an
//! interrupted one, and a resume from a damaged or forged snapshot or
//! learner state. Each fails safe within seconds, names the file and the
//! ways on, and leaves the run it refused as it was.

mod common;
use common::*;
use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant};

const BUDGET: u64 = 300_000;

/// Every file of a run folder (but the logs and pids, which a refused
/// command must not touch either) with its bytes.
fn contents(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    fn walk(root: &Path, dir: &Path, out: &mut BTreeMap<String, Vec<u8>>) {
        for e in std::fs::read_dir(dir).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(root, &p, out);
            } else {
                let name = p.strip_prefix(root).unwrap().display().to_string();
                out.insert(name, std::fs::read(&p).unwrap());
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(dir, dir, &mut out);
    out
}

/// `hindsight ARGS…`, which must fail within a few seconds having started
/// no process: returns what it said.
fn refused(args: &[&str], run_dir: &Path) -> String {
    let t = Instant::now();
    let out = hindsight(args).output().unwrap();
    let said = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!out.status.success(), "{args:?} was not refused: {said}");
    assert!(
        t.elapsed() < Duration::from_secs(10),
        "refused only after {:?}",
        t.elapsed()
    );
    let domain = config(run_dir).domain();
    assert!(
        protocol::transport::domain_shm_files(&domain).is_empty(),
        "a refused launch started processes"
    );
    said
}

fn resume_to_the_end(run_dir: &Path) {
    let out = hindsight(&[
        "launch",
        "--resume",
        &run_dir.display().to_string(),
        "--quiet",
    ])
    .output()
    .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_clean(run_dir);
    let last = metrics(run_dir).last().cloned().unwrap();
    assert!(last.is_final, "{last:?}");
    assert!(last.env_steps >= BUDGET, "{last:?}");
}

#[test]
fn a_new_run_into_a_folder_that_holds_one_is_refused_and_touches_nothing() {
    let dir = TempDir::new("occupied");
    interrupted_run(&dir.0, BUDGET, 2.0, 4);
    let before = contents(&dir.0);
    let run_dir = dir.0.display().to_string();
    let said = refused(
        &[
            "launch",
            "--preset",
            "bitflip15",
            "--run-dir",
            &run_dir,
            "--quiet",
        ],
        &dir.0,
    );
    assert!(said.contains("holds a run that did not end"), "{said}");
    assert!(
        said.contains(&format!("hindsight launch --resume {run_dir}")),
        "{said}"
    );
    assert!(said.contains("another --run-dir"), "{said}");
    assert_eq!(
        contents(&dir.0),
        before,
        "the refused launch changed the folder"
    );
    // The run it held still goes on.
    resume_to_the_end(&dir.0);
    let said = refused(
        &["launch", "--preset", "reach", "--run-dir", &run_dir],
        &dir.0,
    );
    assert!(said.contains("holds a finished run"), "{said}");
}

#[test]
fn a_truncated_replay_snapshot_stops_the_resume_at_once_by_name() {
    let dir = TempDir::new("cutsnapshot");
    interrupted_run_holding(&dir.0, BUDGET, 0.5, 4, &["replay.prev.safetensors"]);
    let snapshot = RunFolder(&dir.0).replay_snapshot();
    let bytes = std::fs::read(&snapshot).unwrap();
    std::fs::write(&snapshot, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let before = contents(&dir.0);
    let run_dir = dir.0.display().to_string();
    let said = refused(&["launch", "--resume", &run_dir], &dir.0);
    assert!(said.contains("the replay snapshot is damaged"), "{said}");
    assert!(said.contains(&snapshot.display().to_string()), "{said}");
    assert!(said.contains("no process was started"), "{said}");
    // The one before was kept, whole.
    let prev = RunFolder(&dir.0)
        .checkpoints()
        .join("replay.prev.safetensors");
    assert!(
        said.contains(&format!("mv {} {}", prev.display(), snapshot.display())),
        "{said}"
    );
    assert!(said.contains("without the replay's contents"), "{said}");
    assert_eq!(
        contents(&dir.0),
        before,
        "the refused resume changed the folder"
    );
    // The first way on, taken.
    std::fs::rename(&prev, &snapshot).unwrap();
    resume_to_the_end(&dir.0);
}

#[test]
fn forged_counters_in_the_snapshot_or_learner_state_stop_the_resume() {
    let dir = TempDir::new("forged");
    interrupted_run(&dir.0, BUDGET, 2.0, 4);
    let checkpoints = RunFolder(&dir.0).checkpoints();
    let run_dir = dir.0.display().to_string();
    let forge = |name: &str, edit: &dyn Fn(&mut std::collections::HashMap<String, String>)| {
        let path = checkpoints.join(name);
        let good = std::fs::read(&path).unwrap();
        let forged = protocol::tensorfile::rewrite_meta(&good, |m| edit(m)).unwrap();
        std::fs::write(&path, forged).unwrap();
        (path, good)
    };
    // 10^14 inserted transitions, a checksum to match, counters consistent
    // with each other: only the run's own counts can tell.
    let (path, good) = forge("replay.safetensors", &|m| {
        m.insert("inserted_transitions".into(), "100000000000000".into());
        m.insert("inserted_episodes".into(), "10000000000000".into());
        m.insert("limiter_inserted".into(), "100000000000000".into());
    });
    let said = refused(&["launch", "--resume", &run_dir], &dir.0);
    assert!(said.contains("100000000000000"), "{said}");
    assert!(said.contains("forged or damaged counter"), "{said}");
    assert!(said.contains(&path.display().to_string()), "{said}");
    std::fs::write(&path, good).unwrap();

    let (path, good) = forge("learner-state.safetensors", &|m| {
        let steps: u64 = m["env_steps"].parse().unwrap();
        m.insert("env_steps".into(), (steps + 10_000_000).to_string());
    });
    let said = refused(&["launch", "--resume", &run_dir], &dir.0);
    assert!(
        said.contains("the learner state is damaged or implausible"),
        "{said}"
    );
    assert!(said.contains("forged or damaged counter"), "{said}");
    std::fs::write(&path, good).unwrap();

    // Within what the budget allows, but far past what the actors had
    // taken at the last metrics line.
    let took = metrics(&dir.0).last().unwrap().actor_env_steps;
    assert!(took + 100_000 < BUDGET, "room below the budget");
    let (path, good) = forge("replay.safetensors", &|m| {
        let (steps, episodes) = (took + 100_000, (took + 100_000) / 15 + 1);
        m.insert("inserted_transitions".into(), steps.to_string());
        m.insert("inserted_episodes".into(), episodes.to_string());
    });
    let said = refused(&["launch", "--resume", &run_dir], &dir.0);
    assert!(said.contains("at its last metrics line"), "{said}");
    assert!(said.contains(&path.display().to_string()), "{said}");
    std::fs::write(&path, good).unwrap();

    // A flipped bit in the learner's weights: the checksum's case.
    let path = checkpoints.join("learner-state.safetensors");
    let mut bytes = std::fs::read(&path).unwrap();
    let n = bytes.len();
    bytes[n - 5] ^= 0x40;
    std::fs::write(&path, &bytes).unwrap();
    let said = refused(&["launch", "--resume", &run_dir], &dir.0);
    assert!(said.contains("its checksum"), "{said}");
    bytes[n - 5] ^= 0x40;
    std::fs::write(&path, &bytes).unwrap();

    // Put back whole, the run goes on, and counts what its actors took.
    resume_to_the_end(&dir.0);
    let last = metrics(&dir.0).last().cloned().unwrap();
    assert!(last.env_steps < 2 * BUDGET, "{last:?}");
}

#[test]
fn batches_answering_none_of_the_learners_requests_are_all_refused() {
    let dir = TempDir::new("unrequested");
    let budget = 400_000u64;
    let mut child = launch(
        &dir.0,
        "bitflip15",
        &[&format!("run.total_env_steps={budget}")],
    );
    assert!(
        wait_for_lines(&dir.0, 1, Duration::from_secs(300)),
        "run made no progress"
    );
    let cfg = config(&dir.0);
    let d = cfg.shape().dims;
    let domain =
        protocol::transport::Domain::join(&cfg.domain(), cfg.run.run_id, "intruder").unwrap();
    let b = cfg.learner.batch_size;
    let len = protocol::batch_len(&d, b);
    let batches = domain.batch_publisher(len).unwrap();
    // The learner's wake-up, as the replay rings it for each batch.
    let wake = domain.notifier(protocol::transport::LEARNER_WAKE).unwrap();
    // Plausible in every field a batch is checked for: this run, its dims,
    // rewards and actions in range, env steps no more than replay can have
    // stored; only no request of the learner asked for it.
    let mut payload = vec![0.0f32; len];
    let [o, g, a, r, ..] = protocol::batch_columns(&d, b);
    payload[o + g + a..o + g + a + r].fill(-1.0);
    // The normaliser's statistics: means 0, standard deviations 1.
    let norm = len - 2 * (d.obs + d.goal);
    payload[norm + d.obs..norm + 2 * d.obs].fill(1.0);
    payload[norm + 2 * d.obs + d.goal..].fill(1.0);
    let mut sent = 0u64;
    for i in 0..3_700u64 {
        let header = protocol::BatchHeader {
            env_steps: (i * 50).min(budget / 2),
            seq: u64::MAX - i,
            ..protocol::BatchHeader::answering(
                &protocol::BatchRequest::new(cfg.run.run_id, cfg.run.learner_id, b, 0),
                &d,
            )
        };
        if let Ok(protocol::transport::Delivery::Delivered(_)) =
            protocol::transport::send_slice(&batches, header, &payload)
        {
            sent += 1;
            let _ = wake.notify();
        }
        // Paced so that the learner reads nearly all of them (its inbox
        // holds 8 per publisher, the oldest overwritten).
        std::thread::sleep(Duration::from_millis(1));
    }
    assert!(sent >= 3_000, "the flood was delivered: {sent}");
    let status = wait_timeout(&mut child, Duration::from_secs(600)).expect("the run ended");
    assert!(status.success());
    drop((batches, wake, domain));
    assert_clean(&dir.0);
    let summary = summary(&dir.0);
    let refused = summary.rejected_by.learner as f64;
    // Those the learner read (its inbox keeps 8 per publisher and drops
    // the oldest, so not every one) were refused, and none trained on:
    // every update took a batch the replay served.
    assert!(
        refused >= 200.0,
        "{refused} of the {sent} forged batches refused: {summary}"
    );
    let served = summary.sampled_transitions / b as u64;
    assert!(
        summary.updates <= served,
        "an update trained on a batch the replay never served: {summary}"
    );
    // The run went to its whole budget, counted by what the actors took
    // (whose last report may trail the replay's count by the episodes of
    // its final moments: 1 % of the budget allows for them, far below what
    // a forged count would claim).
    let last = metrics(&dir.0).last().cloned().unwrap();
    assert!(last.env_steps >= budget, "{last:?}");
    assert!(
        last.env_steps <= last.actor_env_steps + budget / 100,
        "{last:?}"
    );
}

#[test]
fn forged_evaluations_episodes_and_a_forged_final_snapshot_are_refused() {
    let dir = TempDir::new("forgedcontrol");
    let budget = 400_000u64;
    let mut child = launch(
        &dir.0,
        "bitflip15",
        &[&format!("run.total_env_steps={budget}")],
    );
    assert!(
        wait_for_lines(&dir.0, 2, Duration::from_secs(300)),
        "run made no progress"
    );
    let cfg = config(&dir.0);
    let domain =
        protocol::transport::Domain::join(&cfg.domain(), cfg.run.run_id, "intruder").unwrap();
    // Evaluations under the evaluator's pid (readable in pids/evaluator):
    // epoch 1,000,001, every test episode a success.
    let stats = domain.stats_publisher().unwrap();
    let pid = pid_of(&dir.0, "evaluator") as u32;
    let forged = |epoch: u64, seq: u64| {
        use protocol::Stats;
        let report = protocol::EvalStats {
            epoch,
            env_steps: budget / 2,
            success_rate: protocol::Fraction(1.0),
            policy_version: 1,
            episodes: 10,
            ..Default::default()
        };
        let mut m = report.message(cfg.run.run_id, 0, seq);
        m.pid = pid;
        m
    };
    for i in 0..5u64 {
        protocol::transport::send_value(&stats, forged(1_000_001 + i, u64::MAX - 10 + i)).unwrap();
        std::thread::sleep(Duration::from_millis(300));
    }
    // Plausible episodes in actor 0's inbox, which only actor 0's channel
    // key could have tagged.
    let protocol::RunShape { dims, .. } = cfg.shape();
    let episodes = domain
        .episode_publisher(0, cfg.replay.inbox_episodes, 4096)
        .unwrap();
    let steps = 3;
    let data = vec![0.0f32; protocol::episode_len(&dims, steps)];
    let mut sent = 0;
    for i in 0..200u64 {
        let h = protocol::EpisodeHeader {
            episode_id: 1_000_000 + i,
            ..protocol::EpisodeHeader::new(&dims, cfg.run.run_id, steps)
        };
        if let Ok(protocol::transport::Delivery::Delivered(_)) =
            protocol::transport::send_slice(&episodes, h, &data)
        {
            sent += 1;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    assert!(sent >= 20, "the inbox took only {sent} episodes");
    // Then a flood: 100,000 more as fast as they go. The launcher reads a
    // bounded number per turn and writes nothing for any of them.
    let flood = 100_000u64;
    for i in 0..flood {
        let _ =
            protocol::transport::send_value(&stats, forged(2_000_000 + i, u64::MAX - flood + i));
    }
    // A FINAL snapshot with the run's learner id, again and again, so that
    // every actor and the evaluator meet it between the learner's.
    let version = metrics(&dir.0).last().unwrap().policy_version;
    let (header, payload) = forged_final_snapshot(&cfg, version);
    let policy = domain.policy_publisher(payload.len()).unwrap();
    // Versions ahead of what the receivers hold by now, as close as the
    // learner's next ones (the last line's may lag by an epoch).
    for i in 0..50 {
        let h = protocol::PolicyHeader {
            version: version + 20 + 5 * i,
            ..header
        };
        protocol::transport::send_slice(&policy, h, &payload).unwrap();
        std::thread::sleep(Duration::from_millis(20));
    }
    let status = wait_timeout(&mut child, Duration::from_secs(600)).expect("the run ended");
    assert!(status.success());
    drop((stats, policy, episodes, domain));
    assert_clean(&dir.0);
    let lines = metrics(&dir.0);
    assert_one_line_per_epoch(&lines);
    let last = lines.last().unwrap();
    assert!(
        lines.iter().all(|l| l.epoch < 1_000_000),
        "a forged evaluation was written"
    );
    // The run went to its budget: no actor or evaluator took the FINAL.
    assert!(last.env_steps >= budget, "{last:?}");
    let summary = summary(&dir.0);
    assert!(
        summary.rejected_by.launcher as f64 >= 5.0,
        "the forged evaluations were refused and counted: {summary}"
    );
    assert!(
        summary.rejected_by.replay as f64 >= sent as f64,
        "the {sent} untagged episodes were refused and counted: {summary}"
    );
    assert!(
        summary.rejected_by.actors as f64 + summary.rejected_by.evaluator as f64 >= 1.0,
        "the forged snapshot was refused and counted: {summary}"
    );
    let log = std::fs::read_to_string(RunFolder(&dir.0).log("evaluator")).unwrap();
    assert!(log.contains("not signed or tagged"), "{log}");
    // What the flood left: one metrics line per epoch (above), lines of
    // their usual size, and logs that did not grow with it.
    let bytes = std::fs::metadata(RunFolder(&dir.0).metrics())
        .unwrap()
        .len();
    assert!(
        bytes < lines.len() as u64 * 4096,
        "metrics.jsonl holds {bytes} bytes for {} lines",
        lines.len()
    );
    for e in std::fs::read_dir(RunFolder(&dir.0).logs())
        .unwrap()
        .flatten()
    {
        let size = e.metadata().unwrap().len();
        assert!(size < 1 << 20, "{:?} grew to {size} bytes", e.file_name());
    }
}

/// Runs `cmd` as user `uid` (a uid with no account: a second user needs
/// none), with none of this process's groups.
fn as_user(uid: u32, cmd: &Path) -> std::process::Command {
    let mut c = std::process::Command::new("setpriv");
    let id = uid.to_string();
    c.args(["--reuid", &id, "--regid", &id, "--clear-groups", "--"])
        .arg(cmd)
        .env_remove(protocol::transport::IPC_DIR_ENV)
        .stdin(std::process::Stdio::null());
    c
}

/// `sh -c SCRIPT` as user `uid`: whether it succeeded, and what it said.
fn shell_as(uid: u32, script: &str) -> (bool, String) {
    let out = as_user(uid, Path::new("/bin/sh"))
        .args(["-c", script])
        .output()
        .unwrap();
    let said =
        String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    (out.status.success(), said)
}

/// A second user of the machine can neither read a run's messages, nor
/// inject into it, nor keep its user from starting one: the run's
/// iceoryx2 folder is its user's alone (0700), its shared memory 0600, and
/// a folder another user took first is passed over, not used. Switching
/// users needs root (CI has it); elsewhere the test says so and passes.
#[test]
fn another_user_can_neither_read_nor_inject_into_nor_block_a_run() {
    // SAFETY: geteuid cannot fail.
    if unsafe { libc::geteuid() } != 0 || !Path::new("/usr/bin/setpriv").exists() {
        eprintln!("skipped: switching users needs root and setpriv");
        return;
    }
    let (first, second) = (61_001u32, 61_002u32);
    // What `transport::default_ipc_dir` is for the first user.
    let squatted = format!("/tmp/hindsight-{first}");
    let _ = std::fs::remove_dir_all(&squatted);
    let dir = TempDir::new("users");
    // What the first user runs, where it may read it.
    let bins = dir.0.join("bin");
    std::fs::create_dir_all(&bins).unwrap();
    for b in ["hindsight", "replay", "learner", "actor"] {
        std::fs::copy(bin_dir().join(b), bins.join(b)).unwrap();
    }
    let preset = dir.0.join("bitflip15.toml");
    std::fs::copy(repo_root().join("deploy/presets/bitflip15.toml"), &preset).unwrap();
    let run = dir.0.join("run");
    std::fs::create_dir_all(&run).unwrap();
    std::os::unix::fs::chown(&run, Some(first), Some(first)).unwrap();

    // The second user takes the first one's default folder before any run.
    let (ok, said) = shell_as(second, &format!("mkdir -m 0777 {squatted}"));
    assert!(ok, "{said}");

    let log = dir.0.join("launcher.log");
    let mut launcher = as_user(first, &bins.join("hindsight"))
        .args(["launch", "--preset", &preset.display().to_string()])
        .args(["--run-dir", &run.display().to_string(), "--quiet"])
        .args(["--set", "run.total_env_steps=150000"])
        .current_dir(&dir.0)
        .stdout(std::process::Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    assert!(
        wait_for_lines(&run, 1, Duration::from_secs(120)),
        "the first user's run did not start: {}",
        std::fs::read_to_string(&log).unwrap_or_default()
    );
    let said = std::fs::read_to_string(&log).unwrap();
    assert!(
        said.contains(&format!("{squatted} belongs to user id {second}")),
        "{said}"
    );
    let ipc = said
        .split("keeps its iceoryx2 files in ")
        .nth(1)
        .and_then(|s| s.split_whitespace().next())
        .unwrap_or_else(|| panic!("no folder of its own named: {said}"))
        .to_string();
    let domain = config(&run).domain();
    let shm = protocol::transport::domain_shm_files(&domain);
    assert!(!shm.is_empty());

    // Nothing of the run can the second user list, read or write.
    let (ok, said) = shell_as(second, &format!("ls {ipc}"));
    assert!(
        !ok,
        "the second user listed the run's iceoryx2 folder: {said}"
    );
    let mut script = String::from("n=0\n");
    for f in &shm {
        script += &format!(
            "(: < /dev/shm/{f}) 2>/dev/null && n=$((n+1))\n(: >> /dev/shm/{f}) 2>/dev/null && n=$((n+1))\n"
        );
    }
    script += "echo $n";
    let (_, opened) = shell_as(second, &script);
    assert_eq!(
        opened.trim(),
        "0",
        "the second user opened files of the run ({} files)",
        shm.len()
    );
    // An actor of the second user aimed at the run's folder is refused by
    // name; one on its own folder opens services of its own, not the run's.
    let out = as_user(second, &bins.join("actor"))
        .args(["--config", &RunFolder(&run).config().display().to_string()])
        .args(["--id", "0"])
        .env(protocol::transport::IPC_DIR_ENV, &ipc)
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{said}");
    assert!(
        said.contains(&format!("belongs to user id {first}")),
        "{said}"
    );

    let status = wait_timeout(&mut launcher, Duration::from_secs(300)).expect("the run ends");
    assert!(
        status.success(),
        "{}",
        std::fs::read_to_string(&log).unwrap_or_default()
    );
    let last = metrics(&run).last().cloned().unwrap();
    assert!(last.is_final, "{last:?}");
    assert_clean(&run);
    assert!(
        !Path::new(&ipc).exists(),
        "the folder made for the run outlived it"
    );
    // The second user's folder is left as it was: not ours to remove.
    let squat = std::fs::symlink_metadata(&squatted).unwrap();
    assert_eq!(std::os::unix::fs::MetadataExt::uid(&squat), second);
    let _ = std::fs::remove_dir_all(&squatted);
    let _ = std::fs::remove_dir_all(format!("/tmp/hindsight-{second}"));
}
