//! Transport benchmarks against a real replay process:
//! episodes per second into the replay service, minibatch latency (request
//! sent to batch in hand), and policy snapshot delivery latency to N
//! subscriber processes.

use anyhow::{Context, Result, bail};
use protocol::transport::{self, Delivery, Domain};
use protocol::{
    BatchRequest, Dims, EpisodeHeader, PolicyHeader, ReplayStats, RunConfig, Source, Stats,
};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

pub struct BenchOptions {
    pub seconds: f64,
    pub subscribers: Vec<usize>,
    pub bin_dir: std::path::PathBuf,
}

fn run_id() -> u64 {
    (protocol::now_ns() ^ (std::process::id() as u64) << 20) & (i64::MAX as u64)
}

fn percentiles(mut v: Vec<f64>) -> (f64, f64) {
    if v.is_empty() {
        return (0.0, 0.0);
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let at = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    (at(0.5), at(0.99))
}

/// A replay process whose limiter never stands in the way.
fn start_replay(bin_dir: &Path, bits: usize, id: u64) -> Result<Child> {
    let sets = [
        format!("env.bits={bits}"),
        "run.actors=1".into(),
        "replay.capacity=100000000".into(),
        "replay.min_size=1000".into(),
        "replay.samples_per_insert=1e-6".into(),
        "replay.error_band=1e12".into(),
        "learner.batch_size=256".into(),
    ];
    let mut cmd = Command::new(bin_dir.join("replay"));
    cmd.args(["--config", "bitflip15", "--run-id", &id.to_string()])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null());
    for s in &sets {
        cmd.arg("--set").arg(s);
    }
    crate::run::supervisor::dies_with_parent(&mut cmd, libc::SIGKILL);
    cmd.spawn().context("start replay")
}

fn config(bits: usize, id: u64) -> Result<RunConfig> {
    let mut cfg = RunConfig::load(
        "bitflip15",
        &[format!("env.bits={bits}"), "run.actors=1".into()],
    )?;
    cfg.run.run_id = id;
    Ok(cfg)
}

fn stop(mut c: Child) {
    // SAFETY: kill(2) on a child this process started.
    unsafe { libc::kill(c.id() as i32, libc::SIGTERM) };
    let _ = c.wait();
}

/// What [`replay_bench`] measures.
struct ReplayFigures {
    episodes_per_s: f64,
    sent: u64,
    /// (batch size, p50 ms, p99 ms)
    latency: Vec<(usize, f64, f64)>,
}

/// Episodes/s one publisher gets into replay (validated and stored), and
/// minibatch round trips at batch sizes 128 and 256.
fn replay_bench(o: &BenchOptions, bits: usize) -> Result<ReplayFigures> {
    let id = run_id();
    let cfg = config(bits, id)?;
    let replay = start_replay(&o.bin_dir, bits, id)?;
    let result = (|| {
        let domain = Domain::join(&cfg.domain(), id, "bench")?;
        let d = Dims {
            obs: bits,
            goal: bits,
            act: 1,
            max_steps: bits,
        };
        let publisher = domain.episode_publisher(
            0,
            cfg.replay.inbox_episodes,
            protocol::episode_len(&d, bits),
        )?;
        let wake = domain.listener(transport::ACTOR_WAKE)?;
        let wake_replay = domain.notifier(transport::REPLAY_WAKE)?;
        let stats = domain.stats_subscriber()?;
        let len = protocol::episode_len(&d, bits);
        let payload: Vec<f32> = (0..len).map(|i| ((i * 7919) % 2) as f32).collect();
        let mut header = EpisodeHeader::new(&d, id, bits);
        // Wait until replay listens.
        let t = Instant::now();
        while transport::send_slice(&publisher, header, &payload)? == Delivery::NoReceiver {
            if t.elapsed() > Duration::from_secs(10) {
                bail!("replay did not come up");
            }
            domain.sleep(Duration::from_millis(10));
        }
        let mut sent = 1u64;
        let start = Instant::now();
        while start.elapsed().as_secs_f64() < o.seconds {
            header.episode_id = sent;
            match transport::send_slice(&publisher, header, &payload)? {
                Delivery::Delivered(_) => {
                    sent += 1;
                    let _ = wake_replay.notify();
                }
                _ => {
                    transport::wait_for(&wake, Duration::from_millis(10));
                }
            }
        }
        // Until replay reports every one of them stored.
        let mut inserted = 0.0;
        let t = Instant::now();
        while inserted < sent as f64 && t.elapsed() < Duration::from_secs(30) {
            while let Some(s) = stats.receive().map_err(|e| anyhow::anyhow!("{e:?}"))? {
                if s.payload().source == Source::Replay as u32 {
                    inserted = ReplayStats::decode(&s.payload().values).inserted_episodes as f64;
                }
            }
            domain.sleep(Duration::from_millis(20));
        }
        let elapsed = start.elapsed().as_secs_f64().max(o.seconds);
        let rate = inserted / elapsed;

        let lat = batch_latencies(&domain, &d, id, &wake_replay)?;
        Ok(ReplayFigures {
            episodes_per_s: rate,
            sent,
            latency: lat,
        })
    })();
    stop(replay);
    transport::remove_domain_files(&config(bits, id)?.domain());
    result
}

/// Minibatch latency from the replay, p50 and p99 in ms, at batch 128 and 256.
fn batch_latencies(
    domain: &Domain,
    d: &Dims,
    id: u64,
    wake_replay: &transport::Notifier,
) -> Result<Vec<(usize, f64, f64)>> {
    let requests = domain.request_publisher()?;
    let batches = domain.batch_subscriber()?;
    let learner_wake = domain.listener(transport::LEARNER_WAKE)?;
    let mut lat = Vec::new();
    for b in [128usize, 256] {
        let mut ms = Vec::new();
        for seq in 0..2000u64 {
            // The replay was started by hand, as its learner would be (id 0).
            let req = BatchRequest::new(id, 0, b, seq);
            let sent_ns = req.sent_ns;
            if transport::send_value(&requests, req)? == Delivery::NoReceiver {
                domain.sleep(Duration::from_millis(10));
                continue;
            }
            let _ = wake_replay.notify();
            loop {
                if let Some(s) = batches.receive().map_err(|e| anyhow::anyhow!("{e:?}"))? {
                    protocol::validate_batch(s.user_header(), s.payload(), d, id, b)
                        .map_err(|r| anyhow::anyhow!("bad batch: {}", r.name()))?;
                    ms.push(protocol::now_ns().saturating_sub(sent_ns) as f64 / 1e6);
                    break;
                }
                transport::wait_for(&learner_wake, Duration::from_millis(100));
            }
        }
        let (p50, p99) = percentiles(ms);
        lat.push((b, p50, p99));
    }
    Ok(lat)
}

/// Snapshot delivery to `n` subscriber processes: learner-side send to
/// subscriber-side payload in hand, woken by the event, as actors are.
fn policy_bench(o: &BenchOptions, n: usize, n_weights: usize) -> Result<(f64, f64)> {
    let id = run_id();
    let cfg = config(15, id)?;
    let d = Dims {
        obs: 15,
        goal: 15,
        act: 1,
        max_steps: 15,
    };
    let domain = Domain::join(&cfg.domain(), id, "bench-learner")?;
    let publisher = domain.policy_publisher(protocol::policy_len(&d, n_weights))?;
    let wake = domain.notifier(transport::ACTOR_WAKE)?;
    let count = 300u64;
    let me = std::env::current_exe()?;
    let mut kids = Vec::new();
    for _ in 0..n {
        let mut listener = Command::new(&me);
        listener
            .args([
                "bench-listen",
                "--run-id",
                &id.to_string(),
                "--count",
                &count.to_string(),
            ])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::null());
        crate::run::supervisor::dies_with_parent(&mut listener, libc::SIGKILL);
        kids.push(listener.spawn()?);
    }
    domain.sleep(Duration::from_millis(500));
    let weights = vec![0.25f32; n_weights];
    let len = protocol::policy_len(&d, n_weights);
    for v in 1..=count + 20 {
        let h = PolicyHeader {
            version: v,
            ..PolicyHeader::new(&d, id, 0, n_weights)
        };
        transport::send_slice_with(&publisher, h, len, |buf| {
            buf[2 * 30..].copy_from_slice(&weights)
        })?;
        let _ = wake.notify();
        domain.sleep(Duration::from_secs_f64(
            (o.seconds / count as f64).min(0.01),
        ));
    }
    let mut all = Vec::new();
    for k in kids {
        let out = k.wait_with_output()?;
        let text = String::from_utf8_lossy(&out.stdout);
        all.extend(
            text.split_whitespace()
                .filter_map(|t| t.parse::<f64>().ok()),
        );
    }
    drop(publisher);
    drop(wake);
    drop(domain);
    transport::remove_domain_files(&cfg.domain());
    if all.is_empty() {
        bail!("no subscriber measured anything");
    }
    Ok(percentiles(all))
}

/// The subscriber side of [`policy_bench`]: prints one latency (ms) per snapshot.
pub fn listen(run_id: u64, count: u64) -> Result<()> {
    let cfg = config(15, run_id)?;
    let domain = Domain::join(&cfg.domain(), run_id, "bench-actor")?;
    let sub = domain.policy_subscriber()?;
    let wake = domain.listener(transport::ACTOR_WAKE)?;
    let mut last = 0u64;
    let mut got = 0u64;
    let t = Instant::now();
    let mut out = String::new();
    while got < count && t.elapsed() < Duration::from_secs(60) {
        transport::wait_for(&wake, Duration::from_millis(100));
        while let Some(s) = sub.receive().map_err(|e| anyhow::anyhow!("{e:?}"))? {
            let h = s.user_header();
            if h.version > last {
                last = h.version;
                let _ = std::hint::black_box(s.payload().iter().sum::<f32>());
                out.push_str(&format!(
                    "{} ",
                    protocol::now_ns().saturating_sub(h.sent_ns) as f64 / 1e6
                ));
                got += 1;
            }
        }
    }
    println!("{out}");
    Ok(())
}

pub fn run(o: &BenchOptions) -> Result<()> {
    println!("| what | setting | figure |");
    println!("| --- | --- | --- |");
    for bits in [15usize, 50] {
        let ReplayFigures {
            episodes_per_s: rate,
            sent,
            latency: lat,
        } = replay_bench(o, bits)?;
        println!(
            "| episodes into replay, 1 publisher | bit flipping n = {bits} ({bits} steps, {} floats) | {rate:.0} episodes/s ({:.0} transitions/s; {sent} sent, all stored) |",
            protocol::episode_len(
                &Dims {
                    obs: bits,
                    goal: bits,
                    act: 1,
                    max_steps: bits
                },
                bits
            ),
            rate * bits as f64
        );
        for (b, p50, p99) in lat {
            println!(
                "| minibatch latency, request to batch in hand | n = {bits}, batch {b} | p50 {p50:.3} ms, p99 {p99:.3} ms |"
            );
        }
    }
    auth_bench()?;
    for &n in &o.subscribers {
        for w in [11_791usize, 140_000] {
            let (p50, p99) = policy_bench(o, n, w)?;
            println!(
                "| policy snapshot delivery | {n} subscriber processes, {w} weights | p50 {p50:.3} ms, p99 {p99:.3} ms |"
            );
        }
    }
    Ok(())
}

/// Median microseconds of `f` over `reps` calls.
fn median_us(reps: usize, mut f: impl FnMut()) -> f64 {
    let mut v: Vec<f64> = (0..reps)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e6
        })
        .collect();
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// What the keys of `protocol::auth` cost per message, at the Push
/// preset's shapes: a batch of `learner.batch_size` tagged by replay and
/// checked by the learner, the actor network's snapshot signed by the
/// learner and checked by each receiver.
fn auth_bench() -> Result<()> {
    use protocol::auth;
    let cfg = RunConfig::load("push", &[])?;
    let d = cfg.shape().dims;
    let b = cfg.learner.batch_size;
    let payload: Vec<f32> = (0..protocol::batch_len(&d, b)).map(|i| i as f32).collect();
    let secret = auth::Secret::new()?;
    let key = secret.derive("batch");
    let mut h = protocol::BatchHeader::answering(&BatchRequest::new(1, 1, b, 0), &d);
    let tag = median_us(2_000, || {
        auth::tag(&mut h, &[auth::payload_bytes(&payload)], &key)
    });
    let check = median_us(2_000, || {
        assert!(auth::is_tagged(&h, &[auth::payload_bytes(&payload)], &key));
    });
    println!(
        "| batch tag (HMAC-SHA-256), made by replay / checked by the learner | Push, batch {b} ({} floats) | {tag:.1} µs / {check:.1} µs |",
        payload.len()
    );
    let mut sizes = vec![d.obs + d.goal];
    sizes.extend(&cfg.learner.hidden);
    sizes.push(d.act);
    let n: usize = sizes.windows(2).map(|w| w[0] * w[1] + w[1]).sum();
    let weights = vec![0.5f32; protocol::policy_len(&d, n)];
    let signing = secret.policy_signing();
    let public = signing.verifying_key();
    let mut ph = PolicyHeader::new(&d, 1, 1, n);
    let sign = median_us(200, || auth::sign_policy(&mut ph, &[&weights], &signing));
    let verify = median_us(200, || assert!(auth::policy_signed(&ph, &weights, &public)));
    println!(
        "| snapshot signature (Ed25519 over SHA-256), made by the learner / checked by each receiver | Push actor {sizes:?} ({n} weights) | {sign:.1} µs / {verify:.1} µs |"
    );
    let mut m = protocol::StatsMsg::default();
    let stats = median_us(2_000, || auth::tag(&mut m, &[], &key));
    println!("| stats tag | one message | {stats:.2} µs |");
    let steps = d.max_steps;
    let episode: Vec<f32> = (0..protocol::episode_len(&d, steps))
        .map(|i| i as f32)
        .collect();
    let mut eh = protocol::EpisodeHeader::new(&d, 1, steps);
    let ep_tag = median_us(2_000, || {
        auth::tag(&mut eh, &[auth::payload_bytes(&episode)], &key)
    });
    let ep_check = median_us(2_000, || {
        assert!(auth::is_tagged(&eh, &[auth::payload_bytes(&episode)], &key));
    });
    println!(
        "| episode tag, made by the actor / checked by the replay | Push, {steps} steps ({} floats) | {ep_tag:.1} µs / {ep_check:.1} µs |",
        episode.len()
    );
    let mut ack = protocol::InboxAck::new(1, 0, 1);
    let ack_tag = median_us(2_000, || auth::tag(&mut ack, &[], &key));
    println!("| acknowledgement tag | one message | {ack_tag:.2} µs |");
    Ok(())
}
