//! A run across two hosts: the head (replay, learner, evaluator, no actor
//! of its own) in one network namespace, an actor host with every training
//! actor in another, with a /dev/shm of its own; they share nothing but the
//! zenoh link over QUIC (TLS 1.3) on a veth pair (`deploy/netns.sh`). Mid-run the link
//! goes down and comes back; two more hosts try to join, one with another
//! certificate's fingerprint, one with another token, and are refused.
//! Needs root for the namespaces; skipped, with the reason printed, where
//! they cannot be made.

mod common;
use common::*;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const HEAD: &str = "quic/10.201.0.1:7447";
const TOKEN: &str = "0123456789abcdef0123456789abcdef";
/// More than bit flipping n = 15 needs (about 30,000), so that the run is
/// still going when the link comes back.
const BUDGET: u64 = 300_000;

fn netns(args: &[&str]) -> std::io::Result<std::process::ExitStatus> {
    Command::new(repo_root().join("deploy/netns.sh"))
        .args(args)
        .stdin(Stdio::null())
        .status()
}

/// The two namespaces, removed (with whatever runs in them) on drop. One
/// pair at a time: every pair has the same addresses.
struct Hosts(
    String,
    #[allow(dead_code)] std::sync::MutexGuard<'static, ()>,
);

static ONE_PAIR: std::sync::Mutex<()> = std::sync::Mutex::new(());

impl Hosts {
    fn up() -> Result<Self, String> {
        let guard = ONE_PAIR.lock().unwrap_or_else(|e| e.into_inner());
        let name = format!("hs{}", std::process::id() % 100_000);
        let _ = netns(&["down", &name]);
        match netns(&["up", &name]) {
            Ok(s) if s.success() => Ok(Hosts(name, guard)),
            Ok(s) => {
                let _ = netns(&["down", &name]);
                Err(format!(
                    "deploy/netns.sh up failed ({s}): no root, or no iproute2"
                ))
            }
            Err(e) => Err(format!("cannot run deploy/netns.sh: {e}")),
        }
    }

    /// `hindsight ARGS…` on one side (`head`, or `host`: an actor host of
    /// its own, with a /dev/shm of its own), its output passed through.
    fn command(&self, side: &str, args: &[&str]) -> Command {
        let mut cmd = Command::new(repo_root().join("deploy/netns.sh"));
        cmd.arg(side)
            .arg(&self.0)
            .arg(bin_dir().join("hindsight"))
            .args(args)
            .current_dir(repo_root())
            .stdin(Stdio::null())
            .stdout(Stdio::inherit())
            .stderr(Stdio::inherit());
        cmd
    }

    fn spawn(&self, side: &str, args: &[&str], env: &[(&str, String)]) -> Child {
        let mut cmd = self.command(side, args);
        for (k, v) in env {
            cmd.env(k, v);
        }
        cmd.spawn().expect("start a host")
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        let _ = netns(&["down", &self.0]);
    }
}

#[test]
fn bitflip15_learns_with_every_actor_on_another_host_and_outlives_a_cut_link() {
    let hosts = match Hosts::up() {
        Ok(h) => h,
        Err(why) => {
            eprintln!("skipped: {why}");
            return;
        }
    };
    assert!(bin_dir().join("link").is_file(), "the link binary is built");
    let (head_dir, host_dir) = (TempDir::new("head"), TempDir::new("actor-host"));
    let report = host_dir.0.join("shm-left.txt");
    let budget = format!("run.total_env_steps={BUDGET}");
    let run_dir = host_dir.0.join("run");
    // The head first: the join command carries its certificate's fingerprint.
    let (mut head, pin) = start_head(&hosts, &head_dir.0, "0", &[&budget]);
    let join = |pin: &str, token: &str, dir: &std::path::Path| -> Vec<String> {
        [
            "join",
            "--head",
            HEAD,
            "--token",
            token,
            "--cert-sha256",
            pin,
            "--first-actor",
            "0",
            "--actors",
            "2",
            "--run-dir",
            dir.to_str().unwrap(),
        ]
        .map(String::from)
        .to_vec()
    };
    let args = join(&pin, TOKEN, &run_dir);
    let mut host = hosts.spawn(
        "host",
        &args.iter().map(String::as_str).collect::<Vec<_>>(),
        &[("HS_SHM_REPORT", report.display().to_string())],
    );
    assert!(
        wait_for_lines(&head_dir.0, 2, Duration::from_secs(300)),
        "the head reports two epochs with its actors remote"
    );
    // Malformed episodes from the actor host's side, on actor 1's inbox.
    let intruder = Command::new(repo_root().join("deploy/netns.sh"))
        .args(["beside", &hosts.0])
        .arg(std::env::current_exe().unwrap())
        .args(["--ignored", "--exact", "remote_intruder", "--nocapture"])
        .env("HS_INTRUDER_CONFIG", RunFolder(&run_dir).config())
        .stdin(Stdio::null())
        .status()
        .unwrap();
    assert!(intruder.success(), "the intruder sent its episodes");
    // Two more hosts: one given another certificate's fingerprint (a head
    // posing as this one, as that host sees it) is refused at once, by
    // name; one with another token is refused by the head, and gets no
    // configuration in the 12 s it tries.
    let wrong_pin = host_dir.0.join("wrong-pin");
    let args = join(&"0".repeat(64), TOKEN, &wrong_pin);
    let pinned = hosts
        .command("host", &args.iter().map(String::as_str).collect::<Vec<_>>())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let wrong_token = host_dir.0.join("wrong-token");
    let mut args = vec!["-s".to_string(), "TERM".into(), "12".into()];
    args.push(bin_dir().join("hindsight").display().to_string());
    args.extend(join(&pin, &"f".repeat(32), &wrong_token));
    let mut tokened = Command::new(repo_root().join("deploy/netns.sh"))
        .args(["host", &hosts.0, "timeout"])
        .args(&args)
        .stdin(Stdio::null())
        .spawn()
        .unwrap();
    // A third, with the token and the pin, for actor ids the first host runs.
    let overlap = host_dir.0.join("overlap");
    let args = join(&pin, TOKEN, &overlap);
    let overlapping = hosts
        .command("host", &args.iter().map(String::as_str).collect::<Vec<_>>())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let out = overlapping.wait_with_output().unwrap();
    let said = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success(),
        "a host for ids held already joined: {said}"
    );
    assert!(
        said.contains("the head refused this host: actor 0 already runs on another actor host"),
        "{said}"
    );
    let out = pinned.wait_with_output().unwrap();
    let said = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success(),
        "a wrong fingerprint was accepted: {said}"
    );
    assert!(
        said.contains("refused the head") && said.contains(&pin),
        "the refusal names the head's certificate: {said}"
    );
    assert!(!RunFolder(&wrong_pin).config().exists());
    let status = wait_timeout(&mut tokened, Duration::from_secs(60)).expect("timeout stops it");
    assert!(
        !status.success(),
        "a wrong token's host ended well: {status}"
    );
    assert!(
        !RunFolder(&wrong_token).config().exists(),
        "a host with another token got the run's configuration"
    );
    // Then the link goes down for longer than zenoh's lease (the session is
    // lost, not just delayed), and comes back.
    let before = metrics(&head_dir.0).last().cloned().unwrap();
    assert!(netns(&["cut", &hosts.0]).unwrap().success());
    std::thread::sleep(Duration::from_secs(15));
    assert!(netns(&["restore", &hosts.0]).unwrap().success());
    let t = Instant::now();
    let head_status = wait_timeout(&mut head, Duration::from_secs(600)).expect("head finished");
    let host_status = wait_timeout(&mut host, Duration::from_secs(60)).expect("actor host ended");
    assert!(head_status.success(), "head launcher exit: {head_status}");
    assert!(host_status.success(), "actor host exit: {host_status}");
    eprintln!(
        "the run went on for {:.0} s after the link came back",
        t.elapsed().as_secs_f64()
    );

    let lines = metrics(&head_dir.0);
    let last = lines.last().unwrap();
    assert!(last.is_final);
    assert!(last.env_steps >= BUDGET);
    assert!(
        lines
            .iter()
            .any(|l| l.remote.is_some_and(|r| r.remote_actors == 2)),
        "the head saw both remote actors: {last:?}"
    );
    assert!(
        remote_published(last) > remote_published(&before),
        "episodes came after the link was back"
    );
    let head_summary = summary(&head_dir.0);
    assert_eq!(
        head_summary.rejected_by.replay, 3,
        "the replay rejected the intruder's episodes, and nothing else: {head_summary:?}"
    );

    let success = final_success(&head_dir.0);
    assert!(
        success >= 0.9,
        "DQN + HER with both actors on the other host: final test success {success}"
    );
    let summary = host_summary(&run_dir);
    eprintln!("actor host: {summary:?}");
    eprintln!("head's last line: {last:?}");
    assert_eq!(summary.outcome, Outcome::Finished);
    // The forged FINAL snapshot: refused by the actors beside it (the
    // run went to its budget, above, so none took it at the head either);
    // and the 20 forged acknowledgements, each refused by actor 1.
    assert!(
        summary.rejected > 20,
        "the actors refused the forged snapshot and acknowledgements: {summary:?}"
    );
    // Every episode the actor host published reached the replay, but for
    // those still in flight when the run ended: unacknowledged, or taken
    // from the inbox and waiting for the rate limiter (two inboxes' worth
    // per actor at most).
    let published = summary.published_episodes;
    let inserted = head_summary.episodes;
    let in_flight = summary.unacked_episodes + 2 * 2 * 16;
    assert!(
        published <= inserted + in_flight,
        "{published} published, {inserted} stored, at most {in_flight} in flight at the end"
    );
    assert!(
        summary.resent_episodes > 0,
        "what went out while the link was down was sent again: {summary:?}"
    );
    assert_clean(&head_dir.0);
    let left = std::fs::read_to_string(&report).expect("the actor host reports its /dev/shm");
    assert!(left.trim().is_empty(), "the actor host left: {left}");
}

/// The learner publishes its final policy while the link is down: the
/// head (with one actor of its own, so that the run goes on meanwhile)
/// sends it again until the actor host's actors report it, and the actor
/// host ends with the run instead of waiting out its watchdog.
#[test]
fn the_final_policy_reaches_actors_whose_link_was_down_when_it_was_published() {
    let hosts = match Hosts::up() {
        Ok(h) => h,
        Err(why) => {
            eprintln!("skipped: {why}");
            return;
        }
    };
    let (head_dir, host_dir) = (TempDir::new("head-final"), TempDir::new("host-final"));
    let budget = 60_000u64;
    let total = format!("run.total_env_steps={budget}");
    let (mut head, pin) = start_head(&hosts, &head_dir.0, "1", &[&total, "run.actors=3"]);
    let run_dir = host_dir.0.join("run");
    let mut host = hosts.spawn(
        "host",
        &[
            "join",
            "--head",
            HEAD,
            "--token",
            TOKEN,
            "--cert-sha256",
            &pin,
            "--first-actor",
            "1",
            "--actors",
            "2",
            "--run-dir",
            run_dir.to_str().unwrap(),
        ],
        &[],
    );
    // Halfway, the link goes down until the learner has published its
    // final policy (the head's own actor takes the run there).
    let t = Instant::now();
    while metrics(&head_dir.0)
        .last()
        .is_none_or(|l| l.env_steps < budget / 2)
    {
        assert!(t.elapsed() < Duration::from_secs(300), "no progress");
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(netns(&["cut", &hosts.0]).unwrap().success());
    let learner_log = RunFolder(&head_dir.0).log("learner");
    while !std::fs::read_to_string(&learner_log)
        .unwrap_or_default()
        .contains("final policy published")
    {
        assert!(
            t.elapsed() < Duration::from_secs(600),
            "the learner did not finish"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    std::thread::sleep(Duration::from_secs(3));
    assert!(netns(&["restore", &hosts.0]).unwrap().success());
    let head_status = wait_timeout(&mut head, Duration::from_secs(300)).expect("head finished");
    let host_status = wait_timeout(&mut host, Duration::from_secs(120)).expect("actor host ended");
    assert!(head_status.success(), "head launcher exit: {head_status}");
    assert!(host_status.success(), "actor host exit: {host_status}");
    let head_summary = summary(&head_dir.0);
    assert!(head_summary.final_policy_resent >= 1, "{head_summary:?}");
    let host_summary = host_summary(&run_dir);
    assert_eq!(host_summary.outcome, Outcome::Finished, "{host_summary:?}");
    assert_clean(&head_dir.0);
}

/// Starts a head for bit flipping n = 15 that listens for actor hosts and
/// runs actors `0..local` itself; returns it with its certificate's
/// fingerprint, as it printed it.
fn start_head(hosts: &Hosts, dir: &std::path::Path, local: &str, sets: &[&str]) -> (Child, String) {
    let mut args = vec![
        "launch",
        "--preset",
        "bitflip15",
        "--run-dir",
        dir.to_str().unwrap(),
        "--listen",
        HEAD,
        "--local-actors",
        local,
        "--token",
        TOKEN,
        "--quiet",
    ];
    for s in sets {
        args.extend(["--set", s]);
    }
    let mut head = hosts
        .command("head", &args)
        .stdout(Stdio::piped())
        .spawn()
        .expect("start the head");
    let pin = fingerprint_printed(&mut head);
    (head, pin)
}

/// Reads the head's output until the join command it prints, and returns
/// its certificate's fingerprint; what follows is read on, and dropped.
fn fingerprint_printed(head: &mut Child) -> String {
    use std::io::BufRead;
    let out = head.stdout.take().expect("the head's stdout is piped");
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(out).lines().map_while(Result::ok) {
            if let Some(fp) = line.split("--cert-sha256 ").nth(1) {
                let _ = tx.send(fp.split_whitespace().next().unwrap_or("").to_string());
            }
        }
    });
    rx.recv_timeout(Duration::from_secs(60))
        .expect("the head prints the join command with its certificate's fingerprint")
}

/// Started by the test above on the actor host, beside its processes: three
/// malformed episodes (another protocol version, a NaN, another run) on
/// actor 1's inbox, which cross the link like the actor's own, and a forged
/// FINAL policy snapshot.
#[test]
#[ignore = "started by bitflip15_learns_with_every_actor_on_another_host_and_outlives_a_cut_link"]
fn remote_intruder() {
    let Ok(config) = std::env::var("HS_INTRUDER_CONFIG") else {
        return;
    };
    let cfg = protocol::RunConfig::load(&config, &[]).unwrap();
    let protocol::RunShape { dims, .. } = cfg.shape();
    let domain =
        protocol::transport::Domain::join(&cfg.domain(), cfg.run.run_id, "intruder").unwrap();
    let p = domain
        .episode_publisher(1, cfg.replay.inbox_episodes, 4096)
        .unwrap();
    let steps = 3;
    let good = protocol::EpisodeHeader::new(&dims, cfg.run.run_id, steps);
    let data = vec![0.0f32; protocol::episode_len(&dims, steps)];
    let mut nan = data.clone();
    nan[0] = f32::NAN;
    let bad = [
        (
            protocol::EpisodeHeader {
                protocol_version: 2,
                ..good
            },
            data.clone(),
        ),
        (good, nan),
        (
            protocol::EpisodeHeader {
                run_id: cfg.run.run_id ^ 1,
                ..good
            },
            data,
        ),
    ];
    for (h, d) in bad {
        let t = Instant::now();
        while !matches!(
            protocol::transport::send_slice(&p, h, &d).unwrap(),
            protocol::transport::Delivery::Delivered(_)
        ) {
            assert!(
                t.elapsed() < Duration::from_secs(30),
                "the link took no episode"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    // A FINAL snapshot bearing the run's learner id (the config this host
    // was sent holds it), which would end the run: it crosses the link too,
    // and every receiver, here and at the head, must refuse it.
    let version = 1_000;
    let (h, payload) = forged_final_snapshot(&cfg, version);
    let policy = domain.policy_publisher(payload.len()).unwrap();
    for _ in 0..50 {
        protocol::transport::send_slice(&policy, h, &payload).unwrap();
        std::thread::sleep(Duration::from_millis(20));
    }
    // Acknowledgements of every episode actor 1 will ever send, untagged:
    // taken, they would let it drop what the replay never got.
    let acks = domain.ack_publisher().unwrap();
    for _ in 0..20 {
        let ack = protocol::InboxAck::new(cfg.run.run_id, 1, u64::MAX / 2);
        protocol::transport::send_value(&acks, ack).unwrap();
        std::thread::sleep(Duration::from_millis(20));
    }
    // The link takes them from this publisher's memory: keep it a moment.
    std::thread::sleep(Duration::from_secs(2));
}

fn remote_published(line: &MetricsLine) -> u64 {
    line.remote.map_or(0, |r| r.remote_published_episodes)
}
