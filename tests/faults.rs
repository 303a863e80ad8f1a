//! Faults and bad input at process level: an actor and then the learner
//! killed with SIGKILL are restarted while training goes on (the learner
//! from its saved training state); malformed messages from a foreign
//! process are rejected and counted; Ctrl-C stops everything; the pieces
//! start in any order.

mod common;
use common::*;
use protocol::transport::{self, Delivery, Domain};
use protocol::{ActorStats, Dims, EpisodeHeader, PROTOCOL_VERSION, PolicyHeader, Stats};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn send_until_taken(p: &transport::SlicePublisher<EpisodeHeader>, h: EpisodeHeader, data: &[f32]) {
    let t = Instant::now();
    while t.elapsed() < Duration::from_secs(30) {
        if let Delivery::Delivered(_) = transport::send_slice(p, h, data).unwrap() {
            return;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    panic!("replay never took the injected episode");
}

/// Episodes of the intruder's flood that reached replay's inbox.
static FLOODED: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
/// Batch requests and stats messages of its floods that were delivered.
static REQUESTS_FLOODED: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
static STATS_FLOODED: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// The intruder's ports: kept open until the run ends, since samples of a
/// publisher that has gone may never be read.
type Intruder = (
    transport::SlicePublisher<PolicyHeader>,
    transport::SlicePublisher<EpisodeHeader>,
    transport::Publisher<protocol::StatsMsg>,
    transport::SlicePublisher<protocol::BatchHeader>,
    transport::Publisher<protocol::BatchRequest>,
    Domain,
);

/// Six malformed episodes (one only absurd), a malformed and a forged policy snapshot, a
/// forged batch and one absurd stats message (finite, so only a range
/// check catches it), from outside.
fn inject_garbage(cfg: &protocol::RunConfig, run_dir: &std::path::Path) -> Intruder {
    let d = Dims {
        obs: 15,
        goal: 15,
        act: 1,
        max_steps: 15,
    };
    let domain = Domain::join(&cfg.domain(), cfg.run.run_id, "intruder").unwrap();
    // Posing as actor 1, on its inbox.
    let episodes = domain
        .episode_publisher(1, cfg.replay.inbox_episodes, 4096)
        .unwrap();
    let steps = 3;
    let len = protocol::episode_len(&d, steps);
    let good = EpisodeHeader {
        protocol_version: PROTOCOL_VERSION,
        run_id: cfg.run.run_id,
        steps: steps as u32,
        obs_dim: 15,
        goal_dim: 15,
        act_dim: 1,
        payload_len: len as u32,
        ..Default::default()
    };
    let zeros = vec![0.0f32; len];
    let mut nan = zeros.clone();
    nan[7] = f32::NAN;
    send_until_taken(
        &episodes,
        EpisodeHeader {
            protocol_version: 99,
            ..good
        },
        &zeros,
    );
    send_until_taken(
        &episodes,
        EpisodeHeader {
            run_id: cfg.run.run_id ^ 1,
            ..good
        },
        &zeros,
    );
    send_until_taken(
        &episodes,
        EpisodeHeader {
            obs_dim: 14,
            ..good
        },
        &zeros,
    );
    send_until_taken(&episodes, good, &zeros[..len - 2]);
    send_until_taken(&episodes, good, &nan);
    // Finite but absurd: bit flipping's observations are bits.
    let mut huge = zeros.clone();
    huge[2] = 1e30;
    send_until_taken(&episodes, good, &huge);
    // A flood of well-formed episodes of another run, as fast as the inbox
    // takes them for 3 s: replay drains a bounded number a poll and goes on
    // serving the learner.
    let t = Instant::now();
    let mut flood = 0u64;
    while t.elapsed() < Duration::from_secs(3) {
        let foreign = EpisodeHeader {
            run_id: cfg.run.run_id ^ 2,
            ..good
        };
        if let Delivery::Delivered(_) = transport::send_slice(&episodes, foreign, &zeros).unwrap() {
            flood += 1;
        }
    }
    FLOODED.store(flood, std::sync::atomic::Ordering::Relaxed);
    // Well-formed batch requests, as the run's learner would send them but
    // for its identity, for 3 s: replay serves none of them, so they take
    // nothing of the rate limiter's budget.
    let requests = domain.request_publisher().unwrap();
    let wake_replay = domain.notifier(transport::REPLAY_WAKE).unwrap();
    let t = Instant::now();
    let mut asked = 0u64;
    while t.elapsed() < Duration::from_secs(3) {
        let req = protocol::BatchRequest {
            protocol_version: PROTOCOL_VERSION,
            batch_size: 128,
            run_id: cfg.run.run_id,
            learner_id: cfg.run.learner_id ^ 1,
            seq: asked,
            sent_ns: protocol::now_ns(),
            tag: [0; 2],
        };
        if let Delivery::Delivered(_) = transport::send_value(&requests, req).unwrap() {
            asked += 1;
            let _ = wake_replay.notify();
        }
    }
    REQUESTS_FLOODED.store(asked, std::sync::atomic::Ordering::Relaxed);
    let sizes = [30, 256, 15];
    let n = algos::shared::n_weights(&sizes);
    let policy = domain
        .policy_publisher(protocol::policy_len(&d, n))
        .unwrap();
    let bad = PolicyHeader {
        protocol_version: PROTOCOL_VERSION,
        run_id: cfg.run.run_id,
        version: u64::MAX / 2,
        layout_hash: 1,
        obs_dim: 15,
        goal_dim: 15,
        n_weights: 4,
        payload_len: 64,
        ..Default::default()
    };
    transport::send_slice(&policy, bad, &[0.5; 64]).unwrap();
    // Well-formed for this run's DQN, flagged final, at a version no learner
    // reaches, but not from the run's learner: actors must not take it (had
    // they, they would ignore the real learner and stop at once).
    let forged = PolicyHeader {
        protocol_version: PROTOCOL_VERSION,
        flags: protocol::POLICY_FINAL,
        run_id: cfg.run.run_id,
        learner_id: cfg.run.learner_id ^ 1,
        version: u64::MAX,
        layout_hash: algos::shared::layout_hash("dqn", &sizes),
        obs_dim: 15,
        goal_dim: 15,
        n_weights: n as u32,
        payload_len: protocol::policy_len(&d, n) as u32,
        ..Default::default()
    };
    let mut payload = vec![0.0f32; protocol::policy_len(&d, n)];
    payload[30..60].fill(1.0);
    // Again and again: the real learner's snapshots displace it in the
    // actors' one-sample buffers, and every actor must meet it.
    for _ in 0..100 {
        transport::send_slice(&policy, forged, &payload).unwrap();
        std::thread::sleep(Duration::from_millis(5));
    }
    let stats = domain.stats_publisher().unwrap();
    let mut absurd = ActorStats::default().message(cfg.run.run_id, 9, 1);
    absurd.values[ActorStats::slot("env_steps").unwrap()] = -1e300;
    transport::send_value(&stats, absurd).unwrap();
    // Plausible stats posing as actor 0, from this process, which the
    // launcher did not start, for 3 s: counted, never an entry of the run.
    let plausible = ActorStats {
        env_steps: 1_000_000,
        ..Default::default()
    };
    let t = Instant::now();
    let mut told = 0u64;
    while t.elapsed() < Duration::from_secs(3) {
        let msg = plausible.message(cfg.run.run_id, 0, told);
        if let Delivery::Delivered(_) = transport::send_value(&stats, msg).unwrap() {
            told += 1;
        }
        // As fast as the launcher reads: its inbox overwrites the oldest,
        // and the run's own reports must still get through.
        if told.is_multiple_of(256) {
            std::thread::sleep(Duration::from_millis(100));
        }
    }
    STATS_FLOODED.store(told, std::sync::atomic::Ordering::Relaxed);
    // A well-formed batch claiming u64::MAX env steps: taken, it would tell
    // the learner the budget is spent and end the run at once.
    let batch = 128;
    let len = protocol::batch_len(&d, batch);
    let batches = domain.batch_publisher(len).unwrap();
    let mut payload = vec![0.0f32; len];
    payload[len - 60..].fill(1.0);
    let forged = protocol::BatchHeader {
        protocol_version: PROTOCOL_VERSION,
        batch_size: batch as u32,
        run_id: cfg.run.run_id,
        env_steps: u64::MAX,
        obs_dim: 15,
        goal_dim: 15,
        act_dim: 1,
        payload_len: len as u32,
        ..Default::default()
    };
    // A batch whose env steps are plausible but which holds a reward no
    // environment gives (and an action outside the action space).
    let mut implausible_payload = payload.clone();
    let [o, g, a, ..] = protocol::batch_columns(&d, batch);
    implausible_payload[o + g] = 99.0;
    implausible_payload[o + g + a] = 7.0;
    let implausible = protocol::BatchHeader {
        env_steps: 0,
        ..forged
    };
    // The learner's inbox overwrites its oldest batch when full, so a forged
    // one may be lost among replay's: send both kinds until the learner's
    // log shows it refused them (it logs the first of every reason).
    let log = RunFolder(run_dir).log("learner");
    let t = Instant::now();
    loop {
        transport::send_slice(&batches, forged, &payload).unwrap();
        transport::send_slice(&batches, implausible, &implausible_payload).unwrap();
        std::thread::sleep(Duration::from_millis(20));
        let text = std::fs::read_to_string(&log).unwrap_or_default();
        if text.matches("rejected batch").count() >= 2 {
            break;
        }
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "the learner never refused the forged batches:\n{text}"
        );
    }
    // Until its next stats message the count lives only in the learner,
    // which this test kills next.
    std::thread::sleep(Duration::from_millis(3 * cfg.run.stats_interval_ms));
    (policy, episodes, stats, batches, requests, domain)
}

#[test]
fn actor_and_learner_killed_mid_run_are_restarted_and_garbage_is_counted() {
    let dir = TempDir::new("faults");
    // Env steps come as fast as the learner trains, and a fast host spends
    // 200,000 of them in about 10 s, less than this test's own steps take
    // before the learner kill (its floods run for seconds): the budget must
    // outlast them with room, or the run ends first. Replay holds all of it,
    // so that an eviction could only mean lost data.
    let mut child = launch(
        &dir.0,
        "bitflip15",
        &["run.total_env_steps=1000000", "replay.capacity=1100000"],
    );
    assert!(
        wait_for_lines(&dir.0, 2, Duration::from_secs(300)),
        "run made no progress"
    );
    let cfg = config(&dir.0);
    let replay_pid = pid_of(&dir.0, "replay");
    let before = metrics(&dir.0).len();
    kill_and_await_restart(&dir.0, "actor-0");
    let intruder = inject_garbage(&cfg, &dir.0);
    assert!(alive(replay_pid), "replay survived the garbage");

    // Once the policy is good and a training state is saved, kill the
    // learner: its successor must go on from that state, not from scratch.
    let state = RunFolder(&dir.0).learner_state();
    let t = Instant::now();
    let good_at = loop {
        let lines = metrics(&dir.0);
        if state.exists() && best_success(&lines[before..]) >= 0.9 {
            break lines.len();
        }
        assert!(
            t.elapsed() < Duration::from_secs(300),
            "no good policy and saved state before the learner kill"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    let saved = learner::checkpoint::LearnerState::load(&state).unwrap();
    assert_eq!(saved.run_id, cfg.run.run_id);
    let learner_log = std::fs::read_to_string(RunFolder(&dir.0).log("learner")).unwrap();
    assert!(
        !learner_log.contains("budget spent"),
        "the run's budget ran out before the learner kill: raise it"
    );
    kill_and_await_restart(&dir.0, "learner");

    let status = wait_timeout(&mut child, Duration::from_secs(900)).expect("run finished in time");
    assert!(status.success(), "launcher exit: {status}");
    // The launcher already removed the domain's files; quiet the port teardown about it.
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    drop(intruder);
    assert_eq!(
        pid_of(&dir.0, "replay"),
        replay_pid,
        "replay was never restarted: it kept its data"
    );
    assert_clean(&dir.0);

    let lines = metrics(&dir.0);
    let last = lines.last().unwrap();
    assert!(last.is_final);
    assert!(last.restarts.actor_restarts >= 1);
    assert_eq!(last.restarts.learner_restarts, 1, "{last:?}");
    let log = std::fs::read_to_string(RunFolder(&dir.0).log("learner")).unwrap();
    assert!(
        log.contains("learner state restored"),
        "learner log:\n{log}"
    );
    // The successor's policy was as good as the one it replaced: every
    // evaluation after the kill (a fresh learner scores 0 for thousands of
    // steps), and the update count went on from the saved state.
    let after_kill = &lines[good_at..];
    assert!(!after_kill.is_empty());
    for l in after_kill {
        assert!(
            l.test_success >= 0.5,
            "restored learner's policy scored {l}"
        );
    }
    // A newer policy evaluated every epoch, across the kill too: a learner
    // started afresh publishes versions the evaluator ignores as older, and
    // no line comes until they pass the old ones (tens of epochs later).
    let evals: Vec<(u64, u64)> = lines[good_at - 1..]
        .iter()
        .map(|l| (l.env_steps, l.policy_version))
        .collect();
    assert!(
        evals
            .windows(2)
            .all(|w| w[0].1 < w[1].1 && w[1].0 - w[0].0 <= 2 * cfg.run.epoch_env_steps),
        "(env steps, policy version) after the kill: {evals:?}"
    );
    let updates: Vec<u64> = lines.iter().map(|l| l.updates).collect();
    assert!(
        updates
            .windows(2)
            .all(|w| w[1] + cfg.learner.checkpoint_every >= w[0]),
        "updates lost at most one checkpoint interval: {updates:?}"
    );
    assert!(*updates.last().unwrap() > saved.updates, "{updates:?}");
    let summary = summary(&dir.0);
    assert_eq!(summary.outcome, Outcome::Finished);
    let flooded = FLOODED.load(std::sync::atomic::Ordering::Relaxed);
    assert!(flooded >= 100, "the flood reached replay: {flooded}");
    // Requests wait in an inbox of 16 that overwrites the oldest, so some
    // of the flood's are never read; a good share of them is.
    let asked = REQUESTS_FLOODED.load(std::sync::atomic::Ordering::Relaxed);
    assert!(asked >= 1000, "the request flood reached replay: {asked}");
    assert!(
        summary.rejected_by.replay as f64 >= 6.0 + flooded as f64 + 100.0,
        "each bad episode counted, the {flooded} of the flood and the stranger's requests too: {summary}"
    );
    assert!(
        summary.rejected_by.actors as f64 >= 2.0,
        "bad and forged snapshots counted: {summary}"
    );
    let told = STATS_FLOODED.load(std::sync::atomic::Ordering::Relaxed);
    assert!(told >= 1000, "the stats flood reached the launcher: {told}");
    // Paced, most of them are read; a loaded machine may lose some.
    assert!(
        summary.rejected_by.launcher as f64 >= 1.0 + told as f64 / 4.0,
        "absurd stats counted, and the {told} of the flood: {summary}"
    );
    assert!(
        summary.rejected_by.learner as f64 >= 2.0,
        "forged and implausible batches counted: {summary}"
    );
    assert!(
        last.env_steps >= cfg.run.total_env_steps,
        "the run went on to its budget: {last}"
    );
    // The store only grew: nothing of what replay held was lost.
    let inserted: Vec<u64> = lines.iter().map(|l| l.replay_inserted).collect();
    assert!(inserted.windows(2).all(|w| w[0] <= w[1]), "{inserted:?}");
    assert_eq!(last.evicted_episodes, 0, "replay evicted nothing: {last}");
    assert!(last.replay_size >= 50_000, "replay holds the run: {last}");
    let after = best_success(&lines[before..]);
    assert!(
        after >= 0.9,
        "training went on after the kill: best {after}"
    );
}

#[test]
fn ctrl_c_stops_every_process_and_cleans_shared_memory() {
    let dir = TempDir::new("sigint");
    let mut child = launch(&dir.0, "bitflip15", &["run.total_env_steps=100000000"]);
    assert!(
        wait_for_lines(&dir.0, 1, Duration::from_secs(300)),
        "run made no progress"
    );
    // SAFETY: kill(2) on the launcher we started.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let status = wait_timeout(&mut child, Duration::from_secs(20)).expect("launcher stopped");
    assert_eq!(status.code(), Some(130));
    assert_clean(&dir.0);
}

#[test]
fn pieces_start_in_any_order_replay_last() {
    let dir = TempDir::new("order");
    let run_id = (protocol::now_ns() ^ std::process::id() as u64) & (i64::MAX as u64);
    let bin = bin_dir();
    let args = |extra: &[&str]| {
        let mut v: Vec<String> = [
            "--config",
            "bitflip15",
            "--run-id",
            &run_id.to_string(),
            "--set",
            "env.bits=8",
            "--set",
            "run.total_env_steps=6000",
            "--set",
            "replay.min_size=500",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        v.extend(extra.iter().map(|s| s.to_string()));
        v
    };
    let start = |exe: &str, extra: &[&str]| {
        Command::new(bin.join(exe))
            .current_dir(repo_root())
            .args(args(extra))
            .env("RAYON_NUM_THREADS", "1")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(
                std::fs::File::create(dir.0.join(format!("{exe}{}.log", extra.join("")))).unwrap(),
            )
            .spawn()
            .unwrap()
    };
    let mut learner = start("learner", &[]);
    let mut actor = start("actor", &["--id", "0"]);
    let mut evaluator = start("actor", &["--test"]);
    std::thread::sleep(Duration::from_secs(1));
    let mut replay = start("replay", &[]);
    for (name, c) in [
        ("learner", &mut learner),
        ("evaluator", &mut evaluator),
        ("actor", &mut actor),
    ] {
        let s = wait_timeout(c, Duration::from_secs(300))
            .unwrap_or_else(|| panic!("{name} did not finish"));
        assert!(s.success(), "{name}: {s}");
    }
    // SAFETY: kill(2) on the replay process we started.
    unsafe { libc::kill(replay.id() as i32, libc::SIGTERM) };
    let s = wait_timeout(&mut replay, Duration::from_secs(10)).expect("replay stops on SIGTERM");
    // Stopped, not done: 130, as for Ctrl-C (0 would tell a launcher its work was done).
    assert_eq!(s.code(), Some(130), "replay: {s}");
    let domain = format!("hs{run_id:016x}_");
    let left = protocol::transport::domain_shm_files(&domain);
    transport::remove_domain_files(&domain);
    assert!(
        left.is_empty(),
        "processes that exit normally leave nothing: {left:?}"
    );
}

#[test]
fn killing_the_launcher_takes_its_processes_and_the_next_launch_cleans_up() {
    let dir = TempDir::new("sigkill");
    let mut child = launch(&dir.0, "bitflip15", &["run.total_env_steps=100000000"]);
    assert!(
        wait_for_lines(&dir.0, 1, Duration::from_secs(300)),
        "run made no progress"
    );
    let domain = config(&dir.0).domain();
    child.kill().unwrap();
    child.wait().unwrap();
    let pids: Vec<i32> = std::fs::read_dir(RunFolder(&dir.0).pids())
        .unwrap()
        .flatten()
        .map(|e| {
            std::fs::read_to_string(e.path())
                .unwrap()
                .trim()
                .parse()
                .unwrap()
        })
        .collect();
    assert_all_exit(&pids);
    assert!(
        !transport::domain_shm_files(&domain).is_empty(),
        "a SIGKILLed run cannot clean up after itself"
    );
    // What the next launch does first. Every launch does it for every dead
    // run on the machine, so one started by a test running beside this one
    // may get there first (or be halfway through): then the files go anyway.
    let removed = transport::remove_stale_domains();
    let t = Instant::now();
    while !removed.contains(&domain) && !transport::domain_shm_files(&domain).is_empty() {
        assert!(
            t.elapsed() < Duration::from_secs(5),
            "the dead run's files stayed: {:?}, removed only {removed:?}",
            transport::domain_shm_files(&domain)
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    assert_clean(&dir.0);
}

/// A child process that a failed assertion does not leave behind.
struct KillOnDrop(std::process::Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Only as the child of the test below (it returns at once without
/// `HS_HOG_DOMAIN`): joins a run's domain, takes every free publisher of
/// actor 1's episode inbox, says how many, and goes on taking any that a
/// dead process frees until a signal stops it.
#[test]
#[ignore = "started by a_stranger_holding_every_spare_port_is_stopped_when_it_locks_a_restart_out"]
fn port_hog() {
    let Ok(domain_name) = std::env::var("HS_HOG_DOMAIN") else {
        return;
    };
    let var = |k: &str| std::env::var(k).unwrap().parse::<u64>().unwrap();
    let inbox = var("HS_HOG_INBOX") as usize;
    let domain = Domain::join(&domain_name, var("HS_HOG_RUN"), "hog").unwrap();
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Fatal);
    let mut held = Vec::new();
    let mut said = false;
    while domain.sleep(Duration::from_millis(5)) {
        // A killed process's ports go back to the service once its node is
        // cleaned up; whoever looks first gets them.
        let _ = domain.node().try_cleanup_dead_nodes();
        while let Ok(p) = domain.episode_publisher(1, inbox, 4096) {
            held.push(p);
        }
        if !said {
            println!("holding {}", held.len());
            said = true;
        }
    }
}

#[test]
fn a_stranger_holding_every_spare_port_is_stopped_when_it_locks_a_restart_out() {
    let dir = TempDir::new("hog");
    let mut child = launch(&dir.0, "bitflip15", &["run.total_env_steps=150000"]);
    assert!(
        wait_for_lines(&dir.0, 1, Duration::from_secs(300)),
        "run made no progress"
    );
    let cfg = config(&dir.0);
    let mut hog = KillOnDrop(
        Command::new(std::env::current_exe().unwrap())
            .args(["--exact", "port_hog", "--ignored", "--nocapture"])
            .env("HS_HOG_DOMAIN", cfg.domain())
            .env("HS_HOG_RUN", cfg.run.run_id.to_string())
            .env("HS_HOG_INBOX", cfg.replay.inbox_episodes.to_string())
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let out = hog.0.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        use std::io::BufRead;
        for line in std::io::BufReader::new(out).lines().map_while(Result::ok) {
            if line.starts_with("holding") {
                let _ = tx.send(line);
            }
        }
    });
    let said = rx
        .recv_timeout(Duration::from_secs(30))
        .expect("the hog joined the run's domain");
    // Four publishers per inbox: actor 1 holds one, the hog the other three.
    assert_eq!(said, "holding 3");
    let victim = pid_of(&dir.0, "actor-1");
    // SAFETY: kill(2) on a process of this test's run.
    unsafe { libc::kill(victim, libc::SIGKILL) };
    let stopped = wait_timeout(&mut hog.0, Duration::from_secs(60));
    assert!(
        stopped.is_some(),
        "the launcher did not stop the process holding actor 1's ports"
    );
    let status = wait_timeout(&mut child, Duration::from_secs(600)).expect("run finished in time");
    assert!(status.success(), "launcher exit: {status}");
    let log = std::fs::read_to_string(RunFolder(&dir.0).log("actor-1")).unwrap();
    assert!(
        log.contains("every port of the service is taken"),
        "actor 1 was locked out before the hog was stopped:\n{log}"
    );
    let last = metrics(&dir.0).pop().unwrap();
    assert!(last.is_final);
    assert!(last.env_steps >= 150_000, "{last:?}");
    assert_clean(&dir.0);
}
