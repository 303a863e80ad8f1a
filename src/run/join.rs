//! An actor host: runs some of a run's actors for a head on another host
//! (`hindsight join`). Its link asks the head for the run's configuration,
//! then carries the actors' episodes and stats to the head and the policy
//! back; this launcher restarts whichever of its processes dies, and ends
//! when its actors have the run's final policy.

use crate::Outcome;
use crate::run::restart::{MAX_RESTARTS, Proc, said_done};
use crate::run::supervisor::{self, LinkArgs, Role, Spawner};
use anyhow::{Context, Result, bail};
use protocol::run_folder::{CONFIG, RunFolder, SUMMARY};
use protocol::transport::{self, Domain};
use protocol::{ActorStats, RunConfig, Source, Stats};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

pub struct JoinOptions {
    /// The head's zenoh endpoint, `tls/ADDR:PORT` (`tcp/` with plain TCP).
    pub head: String,
    pub token: String,
    /// The SHA-256 of the head's certificate; None: plain TCP.
    pub cert_sha256: Option<String>,
    /// Actors to run, with ids `first_actor..first_actor + actors`.
    pub actors: usize,
    pub first_actor: usize,
    pub run_dir: Option<PathBuf>,
    pub runs_root: PathBuf,
    pub bin_dir: Option<PathBuf>,
    pub quiet: bool,
}

/// This actor host's id for claiming its actor ids from the head: kept in
/// its folder, so that a join started again in the same folder (its
/// actors' last reports still fresh at the head) claims them as before.
fn host_id(run_dir: &Path) -> Result<String> {
    let path = run_dir.join("host-id");
    if let Ok(id) = std::fs::read_to_string(&path)
        && id.trim().len() == 16
        && id.trim().chars().all(|c| c.is_ascii_hexdigit())
    {
        return Ok(id.trim().to_string());
    }
    let id = format!("{:016x}", crate::run::random_run_id());
    protocol::tensorfile::write_atomic(&path, id.as_bytes())?;
    Ok(id)
}

/// The exit status of a link that refused the head it reached
/// (`link::HEAD_REFUSED_EXIT`): not restarted.
const HEAD_REFUSED_EXIT: i32 = 77;

/// The last line of a log that holds `word`, without its log prefix.
fn last_line_with(log: &Path, word: &str) -> Option<String> {
    let text = std::fs::read_to_string(log).ok()?;
    let line = text.lines().rev().find(|l| l.contains(word))?;
    Some(
        line.split_once("link: ")
            .map_or(line, |(_, m)| m)
            .trim()
            .to_string(),
    )
}

/// How often an actor host says how it stands.
const REPORT_EVERY: Duration = Duration::from_secs(10);

/// One actor host's processes: the link, then its actors.
struct Host {
    spawner: Spawner,
    procs: HashMap<Role, Proc>,
    log_dir: PathBuf,
}

impl Host {
    fn start(&mut self, r: Role) -> Result<()> {
        let restarts = self.procs.get(&r).map_or(0, |p| p.restarts);
        let child = self.spawner.spawn(r, restarts, 0)?;
        let in_a_row = self.procs.get(&r).map_or(0, |p| p.in_a_row);
        self.procs
            .insert(r, Proc::started(child, restarts, in_a_row));
        Ok(())
    }

    /// Reaps what exited: an actor that exits 0 holds the final policy and
    /// is done; anything else restarts after its back-off. Err: one keeps
    /// failing.
    fn check(&mut self) -> Result<()> {
        for (r, p) in self.procs.iter_mut() {
            let Some(c) = &mut p.child else { continue };
            let Ok(Some(status)) = c.try_wait() else {
                continue;
            };
            p.child = None;
            if said_done(&status) && matches!(r, Role::Actor(_)) {
                p.done_early = true;
                continue;
            }
            let log = self.log_dir.join(format!("{}.log", r.name()));
            if *r == Role::Link && status.code() == Some(HEAD_REFUSED_EXIT) {
                bail!(
                    "{} (see {})",
                    last_line_with(&log, "refused")
                        .unwrap_or_else(|| "the link refused the head".into()),
                    log.display()
                );
            }
            let Some(delay) = p.crashed() else {
                bail!(
                    "{} keeps failing ({status}); giving up after {MAX_RESTARTS} restarts in a row; see {}",
                    r.name(),
                    log.display()
                );
            };
            p.restarts += 1;
            eprintln!(
                "{} exited ({status}); restarting it in {:.2} s (see {})",
                r.name(),
                delay.as_secs_f64(),
                log.display()
            );
        }
        Ok(())
    }

    fn restart_due(&mut self) -> Result<()> {
        let due: Vec<Role> = self
            .procs
            .iter()
            .filter(|(_, p)| p.child.is_none() && p.restart_at.is_some_and(|t| t <= Instant::now()))
            .map(|(r, _)| *r)
            .collect();
        for r in due {
            self.start(r)?;
        }
        Ok(())
    }

    /// Whether every actor has exited 0 (holds the final policy).
    fn actors_done(&self) -> bool {
        let mut actors = self
            .procs
            .iter()
            .filter(|(r, _)| matches!(r, Role::Actor(_)));
        actors.all(|(_, p)| p.done_early)
    }
}

/// Joins the run of the head at `o.head` with `o.actors` actors, until the
/// run's final policy or a termination signal.
pub fn join(o: &JoinOptions) -> Result<Outcome> {
    let (ipc_dir, ipc_dir_made) = transport::choose_ipc_dir()?;
    let result = join_in(o);
    if ipc_dir_made {
        let _ = std::fs::remove_dir_all(&ipc_dir);
    }
    result
}

fn join_in(o: &JoinOptions) -> Result<Outcome> {
    let bin_dir = checked(o)?;
    for d in transport::remove_stale_domains() {
        eprintln!(
            "removed the shared memory of a dead run ({})",
            d.trim_end_matches('_')
        );
    }
    let run_dir = o.run_dir.clone().unwrap_or_else(|| {
        o.runs_root
            .join(format!("join-{}", crate::run::timestamp()))
    });
    std::fs::create_dir_all(RunFolder(&run_dir).logs())?;
    std::fs::create_dir_all(RunFolder(&run_dir).pids())?;
    let token_file = run_dir.join(crate::run::TOKEN_FILE);
    protocol::hosts::write_secret(&token_file, &o.token)?;
    let config = run_dir.join(CONFIG);
    // The head's configuration, not an earlier run's.
    let _ = std::fs::remove_file(&config);
    let mut host = Host {
        spawner: Spawner {
            bin_dir,
            run_dir: run_dir.clone(),
            config: config.clone(),
            learner_threads: 1,
            // A host started again draws episodes its earlier start did not.
            incarnation_base: (crate::run::random_run_id() as u32)
                & !(supervisor::INCARNATIONS_PER_LAUNCH - 1),
            link: Some(LinkArgs {
                args: link_args(o, &token_file, &run_dir)?,
                actors_remote: true,
            }),
            keys: supervisor::RunKeys {
                // Used for nothing here: this host starts no learner or
                // replay; its actors' stats keys come from the token.
                secret: protocol::auth::Secret::new()?,
                token: Some(protocol::auth::Secret::from_bytes(o.token.as_bytes())),
                // This host starts actors only, each behind the link.
                actors: 0,
                remote: 0..0,
            },
            // Known once the head's configuration is here (run_actors).
            python: None,
        },
        procs: HashMap::new(),
        log_dir: RunFolder(&run_dir).logs(),
    };
    let result = (|| {
        host.start(Role::Link)?;
        let Some(cfg) = wait_for_config(&mut host, o, &config)? else {
            return Ok(Outcome::Interrupted);
        };
        run_actors(&mut host, o, &cfg, &run_dir)
    })();
    supervisor::stop_all(&mut host.procs);
    if let Ok(cfg) = RunConfig::load(&config.display().to_string(), &[]) {
        transport::remove_domain_files(&cfg.domain());
    }
    let outcome = *result.as_ref().unwrap_or(&Outcome::Failed);
    if !o.quiet {
        println!("actor host {:?}: {}", outcome, run_dir.display());
    }
    result
}

/// The options checked before anything starts; the folder of the binaries.
fn checked(o: &JoinOptions) -> Result<PathBuf> {
    protocol::hosts::check_endpoint("--head", &o.head, o.cert_sha256.is_none())?;
    protocol::hosts::check_token(&o.token).context("--token")?;
    match &o.cert_sha256 {
        Some(fp) => protocol::hosts::check_fingerprint(fp)?,
        None => eprintln!("{}", protocol::hosts::PLAIN_TCP_WARNING),
    }
    if o.actors == 0 {
        bail!("--actors 0: an actor host runs at least one actor");
    }
    let bin_dir = match &o.bin_dir {
        Some(d) => d.clone(),
        None => crate::default_bin_dir()?,
    };
    for b in ["actor", "link"] {
        if !bin_dir.join(b).is_file() {
            bail!(
                "{} is missing: build first with `cargo build --release -p hindsight-actor -p hindsight-link`",
                bin_dir.join(b).display()
            );
        }
    }
    Ok(bin_dir)
}

/// The link's flags: the head, the token, this host's actor ids and id,
/// and how the head is authenticated.
fn link_args(o: &JoinOptions, token_file: &Path, run_dir: &Path) -> Result<Vec<String>> {
    let mut args = vec![
        "--head".to_string(),
        o.head.clone(),
        "--token-file".into(),
        token_file.display().to_string(),
        "--actor-ids".into(),
        format!("{}..{}", o.first_actor, o.first_actor + o.actors),
        "--host-id".into(),
        host_id(run_dir)?,
    ];
    match &o.cert_sha256 {
        Some(fp) => args.extend(["--cert-sha256".to_string(), fp.clone()]),
        None => args.push("--plain-tcp".into()),
    }
    Ok(args)
}

/// Waits until the link has the head's configuration of the run (it
/// writes `config`); None when stopped first.
fn wait_for_config(host: &mut Host, o: &JoinOptions, config: &Path) -> Result<Option<RunConfig>> {
    let waiting = Domain::join(&transport::process_domain(), 0, "join-waiting")?;
    let started = Instant::now();
    let mut said = Duration::ZERO;
    loop {
        if config.is_file() {
            let cfg = RunConfig::load(&config.display().to_string(), &[])
                .context("the configuration the head sent is refused")?;
            let end = o.first_actor + o.actors;
            if end > cfg.run.actors {
                bail!(
                    "--first-actor {} --actors {}: the head's run has run.actors = {} (ids 0..{})",
                    o.first_actor,
                    o.actors,
                    cfg.run.actors,
                    cfg.run.actors
                );
            }
            return Ok(Some(cfg));
        }
        if !o.quiet && started.elapsed() >= said {
            println!(
                "waiting for the head at {} ({:.0} s; see {})",
                o.head,
                started.elapsed().as_secs_f64(),
                host.log_dir.join("link.log").display()
            );
            said += REPORT_EVERY;
        }
        host.check()?;
        host.restart_due()?;
        if !waiting.sleep(Duration::from_millis(100)) {
            return Ok(None);
        }
    }
}

/// An actor host on the head's own machine would bridge the run's domain
/// to itself (and remove its files when it ends): refused, by the head's
/// processes it finds in the domain.
fn refuse_the_heads_machine(host: &Host, cfg: &RunConfig) -> Result<()> {
    let mut ours: Vec<u32> = host
        .procs
        .values()
        .filter_map(|p| p.child.as_ref().map(std::process::Child::id))
        .collect();
    ours.push(std::process::id());
    let others = transport::foreign_nodes(&cfg.domain(), &ours);
    if let Some((pid, node)) = others.first() {
        bail!(
            "the head of this run runs on this machine (process {pid}, node {node:?}): start an actor host on another machine, or give the head more actors (--local-actors)"
        );
    }
    Ok(())
}

/// Runs this host's actors until each holds the final policy.
fn run_actors(
    host: &mut Host,
    o: &JoinOptions,
    cfg: &RunConfig,
    run_dir: &Path,
) -> Result<Outcome> {
    // A gymnasium run's actors step its env under this host's Python.
    host.spawner.python = supervisor::actor_python(cfg);
    let domain = Domain::join(&cfg.domain(), cfg.run.run_id, "launcher")?;
    refuse_the_heads_machine(host, cfg)?;
    let stats = domain.stats_subscriber()?;
    let ids = o.first_actor as u32..(o.first_actor + o.actors) as u32;
    for i in ids.clone() {
        host.start(Role::Actor(i))?;
    }
    if !o.quiet {
        println!(
            "actor host of run {} ({}): actors {}..{} x {} envs",
            cfg.run.name,
            cfg.domain().trim_end_matches('_'),
            ids.start,
            ids.end,
            cfg.run.envs_per_actor
        );
    }
    // This host's actors' newest counters, per (id, pid). The head's
    // processes' stats come over the link too; they are the head's to count.
    let mut latest = Latest::new();
    let mut last_report = Instant::now();
    // The head's processes' stats come over the link: word that it is there.
    let mut head_heard = Instant::now();
    let silence = Duration::from_secs(cfg.run.watchdog_s);
    let outcome = loop {
        if !domain.sleep(Duration::from_millis(100)) {
            break Outcome::Interrupted;
        }
        if take_stats(&stats, cfg.run.run_id, &ids, &mut latest) {
            head_heard = Instant::now();
        }
        host.check()?;
        if host.actors_done() {
            break Outcome::Finished;
        }
        if head_heard.elapsed() >= silence {
            eprintln!(
                "no word from the head at {} for {} s (run.watchdog_s): its run ended without this host, or it is gone; stopping",
                o.head,
                silence.as_secs()
            );
            break Outcome::Failed;
        }
        host.restart_due()?;
        if !o.quiet && last_report.elapsed() >= REPORT_EVERY {
            last_report = Instant::now();
            println!("{}", report(&latest));
        }
    };
    let restarts = host.procs.values().map(|p| p.restarts).sum::<u32>();
    let summary = host_summary(outcome, cfg.run.run_id, &ids, &latest, restarts);
    crate::outputs::write_json(&run_dir.join(SUMMARY), &summary)?;
    Ok(outcome)
}

/// This host's actors' newest counters, per (id, pid), from the stats
/// waiting: whether any came from the head's processes (over the link).
fn take_stats(
    stats: &protocol::transport::Subscriber<protocol::StatsMsg>,
    run_id: u64,
    ids: &std::ops::Range<u32>,
    latest: &mut Latest,
) -> bool {
    let mut head_heard = false;
    for _ in 0..4096 {
        let Ok(Some(s)) = stats.receive() else { break };
        let m = s.payload();
        if protocol::validate_stats(m, run_id).is_err() {
            continue;
        }
        let ours = m.source == Source::Actor as u32 && ids.contains(&m.source_id);
        if !ours {
            head_heard = true;
            continue;
        }
        let e = latest.entry((m.source_id, m.pid)).or_default();
        if m.seq > e.0 {
            *e = (m.seq, ActorStats::decode(&m.values));
        }
    }
    head_heard
}

/// Per (actor id, pid): the newest stats' sequence number and counters.
type Latest = HashMap<(u32, u32), (u64, ActorStats)>;

fn host_summary(
    outcome: Outcome,
    run_id: u64,
    ids: &std::ops::Range<u32>,
    latest: &Latest,
    restarts: u32,
) -> crate::outputs::HostSummary {
    let sum = |f: &dyn Fn(&ActorStats) -> u64| latest.values().map(|(_, a)| f(a)).sum::<u64>();
    crate::outputs::HostSummary {
        outcome,
        run_id,
        actors: [ids.start, ids.end],
        env_steps: sum(&|a| a.env_steps),
        episodes: sum(&|a| a.episodes),
        published_episodes: sum(&|a| a.published),
        resent_episodes: sum(&|a| a.resent),
        unacked_episodes: sum(&|a| a.unacked),
        rejected: sum(&|a| a.rejected),
        restarts,
    }
}

/// One line on how this host's actors stand.
fn report(latest: &Latest) -> String {
    let a = latest.values().map(|(_, a)| a);
    let (mut steps, mut published, mut unacked, mut resent) = (0, 0, 0, 0);
    let mut version = u64::MAX;
    for s in a {
        steps += s.env_steps;
        published += s.published;
        unacked += s.unacked;
        resent += s.resent;
        version = version.min(s.policy_version);
    }
    format!(
        "env steps {steps:>9} | published {published:>7} episodes | unacknowledged {unacked:>3} | resent {resent:>5} | policy {}",
        if version == u64::MAX {
            "none yet".to_string()
        } else {
            format!("v{version}")
        }
    )
}
