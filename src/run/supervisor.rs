//! Supervision of a run's processes: starts them, restarts those that die
//! (with a growing delay), notices a run that makes no progress, turns
//! stats into metrics lines, and stops everything however the run ends.

use crate::Outcome;
use crate::run::curve;
use crate::run::metrics::Aggregator;
use crate::run::restart::{MAX_RESTARTS, Proc, said_done};
use anyhow::{Context, Result};
use protocol::RunConfig;
use protocol::run_folder::{CURVE, METRICS, RunFolder, SUMMARY};
use protocol::transport::{self, Domain};
use std::collections::HashMap;
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

type Stats = protocol::transport::Subscriber<protocol::StatsMsg>;

/// How long a process that exits 0 ("done") before the run has ended may
/// wait for the learner's final word before that exit counts as a crash.
const DONE_GRACE: Duration = Duration::from_secs(30);
/// How long after the learner finishes the evaluator may take to report.
const FINAL_REPORT: Duration = Duration::from_secs(120);
/// How long a finished run waits for its remote actors to report the final
/// policy, sent to them again every second meanwhile.
const FINAL_TO_REMOTE: Duration = Duration::from_secs(60);

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub(crate) enum Role {
    Replay,
    Learner,
    Actor(u32),
    Evaluator,
    /// The link to other hosts (a head's, or an actor host's).
    Link,
}

impl Role {
    /// Who the role's stats messages say they are from; none for the
    /// link, which sends none.
    fn source(self) -> Option<(protocol::Source, u32)> {
        match self {
            Role::Replay => Some((protocol::Source::Replay, 0)),
            Role::Learner => Some((protocol::Source::Learner, 0)),
            Role::Actor(i) => Some((protocol::Source::Actor, i)),
            Role::Evaluator => Some((protocol::Source::Evaluator, 0)),
            Role::Link => None,
        }
    }

    /// What restarts are counted under.
    fn kind(self) -> &'static str {
        match self {
            Role::Replay => "replay",
            Role::Learner => "learner",
            Role::Actor(_) => "actor",
            Role::Evaluator => "evaluator",
            Role::Link => "link",
        }
    }

    pub(crate) fn name(self) -> String {
        match self {
            Role::Replay => "replay".into(),
            Role::Learner => "learner".into(),
            Role::Actor(i) => format!("actor-{i}"),
            Role::Evaluator => "evaluator".into(),
            Role::Link => "link".into(),
        }
    }
}

/// The keys of a launch: what the launcher hands each process it starts
/// on its standard input (`protocol::auth`), and checks stats against.
pub(crate) struct RunKeys {
    /// This launch's secret, written to no file.
    pub secret: protocol::auth::Secret,
    /// For the stats of actors behind a link: the key both the head and
    /// the actor host derive from the join token.
    pub token: Option<protocol::auth::Secret>,
    /// The run's actors, and those of them behind a link (on the head: the
    /// actor hosts'; on an actor host, every one it starts is).
    pub actors: u32,
    pub remote: std::ops::Range<u32>,
}

impl RunKeys {
    /// The key of actor `id`'s channel (its episodes and their
    /// acknowledgements): from the join token for an actor behind a link,
    /// which the actor host derives too.
    fn channel(&self, id: u32, behind_link: bool) -> Option<protocol::auth::MacKey> {
        let purpose = format!("channel/actor-{id}");
        if behind_link {
            self.token.as_ref().map(|t| t.derive(&purpose))
        } else {
            Some(self.secret.derive(&purpose))
        }
    }

    /// The key the stats of `role` are tagged with.
    fn stats(&self, role: Role, behind_link: bool) -> Option<protocol::auth::MacKey> {
        let purpose = format!("stats/{}", role.name());
        match role {
            Role::Link => None,
            Role::Actor(_) if behind_link => self.token.as_ref().map(|t| t.derive(&purpose)),
            _ => Some(self.secret.derive(&purpose)),
        }
    }

    /// What `role`'s process gets: only what its role needs.
    fn for_role(&self, role: Role, behind_link: bool) -> Option<protocol::auth::Keys> {
        let batch = || Some(self.secret.derive("batch"));
        let stats = self.stats(role, behind_link);
        Some(match role {
            Role::Link => return None,
            Role::Replay => protocol::auth::Keys {
                batch: batch(),
                stats,
                channels: (0..self.actors)
                    .filter_map(|i| Some((i, self.channel(i, self.remote.contains(&i))?)))
                    .collect(),
                ..Default::default()
            },
            Role::Learner => protocol::auth::Keys {
                policy_signing: Some(self.secret.policy_signing()),
                batch: batch(),
                stats,
                ..Default::default()
            },
            Role::Actor(i) => protocol::auth::Keys {
                stats,
                channel: self.channel(i, behind_link),
                ..Default::default()
            },
            Role::Evaluator => protocol::auth::Keys {
                stats,
                ..Default::default()
            },
        })
    }

    /// The key each process's stats must bear, by (source, id): actors
    /// `remote` behind a link, the rest started here.
    pub(crate) fn stats_keys(
        &self,
        actors: u32,
        remote: std::ops::Range<u32>,
    ) -> HashMap<(u32, u32), protocol::auth::MacKey> {
        [Role::Replay, Role::Learner, Role::Evaluator]
            .into_iter()
            .chain((0..actors).map(Role::Actor))
            .filter_map(|r| {
                let behind = matches!(r, Role::Actor(i) if remote.contains(&i));
                let (src, id) = r.source()?;
                Some(((src as u32, id), self.stats(r, behind)?))
            })
            .collect()
    }
}

pub(crate) struct Spawner {
    pub bin_dir: PathBuf,
    pub run_dir: PathBuf,
    pub config: PathBuf,
    pub learner_threads: usize,
    /// Added to every actor's incarnation: launch number × 1024, so that a
    /// resumed run's actors draw episodes no earlier launch drew.
    pub incarnation_base: u32,
    /// The link's flags (its role, endpoint and token file); with them,
    /// actors are started as behind a link (`actor --remote`) unless this
    /// host is the head.
    pub link: Option<LinkArgs>,
    /// Handed out on each process's standard input.
    pub keys: RunKeys,
    /// A `gymnasium` run's interpreter: its actors and evaluator run as
    /// `PYTHON -m hindsight.actor` with the `actor` binary's arguments.
    pub python: Option<String>,
}

pub(crate) struct LinkArgs {
    pub args: Vec<String>,
    pub actors_remote: bool,
}

/// Incarnations one launch may use: restarts are bounded only by the
/// crash-loop rule (20 in a row), so leave room for a long run's.
pub(crate) const INCARNATIONS_PER_LAUNCH: u32 = 1 << 20;

impl Spawner {
    /// The binary that runs `role`, and its flags beyond `--config`.
    fn program(
        &self,
        role: Role,
        incarnation: u32,
        env_steps_seen: u64,
    ) -> (&'static str, Vec<String>) {
        let incarnation = self.incarnation_base.saturating_add(incarnation);
        match role {
            Role::Replay => (
                "replay",
                vec![
                    "--snapshot-dir".into(),
                    RunFolder(&self.run_dir).checkpoints().display().to_string(),
                ],
            ),
            Role::Learner => (
                "learner",
                vec![
                    "--checkpoint-dir".into(),
                    RunFolder(&self.run_dir).checkpoints().display().to_string(),
                    "--env-steps-seen".into(),
                    env_steps_seen.to_string(),
                ],
            ),
            Role::Actor(i) => {
                let mut a = vec![
                    "--id".into(),
                    i.to_string(),
                    "--incarnation".into(),
                    incarnation.to_string(),
                ];
                if self.link.as_ref().is_some_and(|l| l.actors_remote) {
                    a.push("--remote".into());
                }
                ("actor", a)
            }
            Role::Evaluator => ("actor", vec!["--test".into()]),
            Role::Link => (
                "link",
                self.link
                    .as_ref()
                    .map(|l| l.args.clone())
                    .unwrap_or_default(),
            ),
        }
    }

    /// Starts `role`. `incarnation`: how often this role was restarted
    /// before. `env_steps_seen`: the replay's last reported count, for a learner.
    pub(crate) fn spawn(&self, role: Role, incarnation: u32, env_steps_seen: u64) -> Result<Child> {
        let (bin, extra) = self.program(role, incarnation, env_steps_seen);
        let exe = self.bin_dir.join(bin);
        let python = self.python.as_ref().filter(|_| bin == "actor");
        let log = OpenOptions::new()
            .create(true)
            .append(true)
            .open(RunFolder(&self.run_dir).log(&role.name()))?;
        let threads = if role == Role::Learner {
            self.learner_threads
        } else {
            1
        };
        let behind_link = self.link.as_ref().is_some_and(|l| l.actors_remote);
        let keys = self.keys.for_role(role, behind_link);
        let mut cmd = match python {
            Some(p) => {
                let mut c = Command::new(p);
                c.args(["-m", "hindsight.actor"]);
                c
            }
            None => Command::new(&exe),
        };
        cmd.arg("--config")
            .arg(&self.config)
            .args(&extra)
            .args(keys.is_some().then_some("--keys-stdin"))
            .stdin(if keys.is_some() {
                Stdio::piped()
            } else {
                Stdio::null()
            })
            .stdout(log.try_clone()?)
            .stderr(log)
            // A capped number of threads per process, so they do not fight
            // over the cores: one each, learner.threads for the learner.
            .env("RAYON_NUM_THREADS", threads.to_string())
            .env("MATMUL_NUM_THREADS", "1");
        // The iceoryx2 folder the launcher chose (`transport::choose_ipc_dir`).
        if let Ok(d) = transport::ipc_dir() {
            cmd.env(transport::IPC_DIR_ENV, d);
        }
        // The child dies with us, so no process outlives the launcher, even
        // after a kill -9.
        dies_with_parent(&mut cmd, libc::SIGKILL);
        let mut child = cmd.spawn().with_context(|| match python {
            Some(p) => format!("cannot start {p} -m hindsight.actor"),
            None => format!("cannot start {}", exe.display()),
        })?;
        if let (Some(keys), Some(mut stdin)) = (keys, child.stdin.take()) {
            // A pipe, never a file or an argument: no other process sees it.
            // One that died at once cannot read it; its exit says why.
            let _ = stdin.write_all(keys.to_line().as_bytes());
        }
        protocol::tensorfile::write_atomic(
            &RunFolder(&self.run_dir).pid(&role.name()),
            child.id().to_string().as_bytes(),
        )?;
        Ok(child)
    }
}

/// Makes the child get `signal` when this process dies, however it dies:
/// SIGKILL for a run's services, SIGTERM for a launcher started by a
/// command such as `soak`, so that it stops its run cleanly.
pub(crate) fn dies_with_parent(cmd: &mut Command, signal: libc::c_int) {
    let parent = std::process::id() as libc::pid_t;
    // SAFETY: prctl, getppid and raise are async-signal-safe.
    unsafe {
        cmd.pre_exec(move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, signal) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            // The parent may have died before prctl took effect (the child
            // then belongs to init or a subreaper).
            if libc::getppid() != parent {
                libc::raise(signal);
            }
            Ok(())
        });
    }
}

pub(crate) fn stop_all(procs: &mut HashMap<Role, Proc>) {
    for p in procs.values_mut() {
        if let Some(c) = &p.child {
            // SAFETY: plain kill(2) on a child we started and have not reaped.
            unsafe { libc::kill(c.id() as i32, libc::SIGTERM) };
        }
    }
    // Room for the replay's last snapshot of a large store.
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let mut alive = 0;
        for p in procs.values_mut() {
            if let Some(c) = &mut p.child {
                match c.try_wait() {
                    Ok(Some(_)) => p.child = None,
                    _ => alive += 1,
                }
            }
        }
        if alive == 0 {
            return;
        }
        if Instant::now() > deadline {
            for p in procs.values_mut() {
                if let Some(mut c) = p.child.take() {
                    let _ = c.kill();
                    let _ = c.wait();
                }
            }
            return;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

struct Supervisor<'a> {
    cfg: &'a RunConfig,
    run_dir: &'a Path,
    spawner: Spawner,
    roles: Vec<Role>,
    procs: HashMap<Role, Proc>,
    agg: Aggregator,
    metrics: File,
    /// The same lines as TensorBoard scalars; None once it cannot be
    /// written (a view of the metrics must not end a run).
    tensorboard: Option<crate::run::tensorboard::EventWriter>,
    curve: Vec<(f64, f64, Option<f64>)>,
    quiet: bool,
    learner_done: Option<Instant>,
    /// When the run finished (learner done, final report written); it ends
    /// once the remote actors hold the final policy.
    finished_at: Option<Instant>,
    /// With actors behind a link only: a local actor takes the final
    /// snapshot from the learner itself.
    relay: Option<crate::run::relay::FinalRelay>,
    /// The run's progress (env steps the replay took in) and when it last moved.
    progress: (f64, Instant),
    /// Foreign processes already told to leave the run's domain.
    stopped_foreign: std::collections::HashSet<u32>,
}

impl<'a> Supervisor<'a> {
    fn log_of(&self, r: Role) -> PathBuf {
        RunFolder(self.run_dir).log(&r.name())
    }

    fn start_all(&mut self) -> Result<()> {
        for &r in &self.roles.clone() {
            let child = self.spawner.spawn(r, 0, 0)?;
            if let Some((src, id)) = r.source() {
                self.agg.started(src, id, child.id());
            }
            self.procs.insert(r, Proc::started(child, 0, 0));
        }
        Ok(())
    }

    /// Takes every stats message waiting; writes a metrics line per evaluation.
    fn poll_stats(&mut self, stats: &Stats) -> Result<Option<Outcome>> {
        let mut outcome = None;
        // Bounded: a flood of messages cannot keep the launcher from its children.
        for _ in 0..4096 {
            let Ok(Some(s)) = stats.receive() else { break };
            let Some(line) = self.agg.take(s.payload()) else {
                continue;
            };
            // One write per line, so a kill cuts at most the last one.
            self.metrics
                .write_all(format!("{}\n", serde_json::to_string(&line.metrics)?).as_bytes())
                .and_then(|()| self.metrics.flush())
                .with_context(|| {
                    format!("cannot write {}", self.run_dir.join(METRICS).display())
                })?;
            if let Some(tb) = &mut self.tensorboard
                && let Err(e) = tb.metrics_line(&line.metrics)
            {
                tracing::warn!("TensorBoard events stop here: {e:#}");
                self.tensorboard = None;
            }
            self.curve.push(curve::point(&line.metrics));
            if let Err(e) = curve::draw(self.cfg, &self.curve, &self.run_dir.join(CURVE)) {
                // A missing picture must not end a run.
                tracing::warn!("cannot draw {CURVE}: {e:#}");
            }
            if !self.quiet {
                println!("{}", line.progress);
            }
            if line.metrics.is_final && self.learner_done.is_some() {
                outcome = Some(Outcome::Finished);
            }
        }
        Ok(outcome)
    }

    /// Reaps children that exited and decides what each exit means.
    fn check_children(&mut self) -> Option<Outcome> {
        let mut outcome = None;
        for r in self.roles.clone() {
            let p = self.procs.get_mut(&r).expect("every role has a slot");
            let Some(c) = &mut p.child else { continue };
            let Ok(Some(status)) = c.try_wait() else {
                continue;
            };
            p.child = None;
            let lived = p.started.elapsed();
            if said_done(&status) {
                if r == Role::Learner {
                    self.learner_done = Some(Instant::now());
                    if self.agg.final_seen() {
                        outcome = Some(Outcome::Finished);
                    }
                    continue;
                }
                if self.agg.final_seen() || self.learner_done.is_some() {
                    continue;
                }
                // Done before the run is: the learner's final policy may still
                // be on its way. If the learner does not finish within the
                // grace period, this was a crash and the process restarts.
                p.restart_at = Some(Instant::now() + DONE_GRACE);
                p.done_early = true;
                // The usual case: an actor holds the final policy a moment
                // before the launcher hears of it. Say so only if it lasts.
                tracing::debug!(role = %r.name(), "exited 0 before the run ended");
                continue;
            }
            if self.learner_done.is_some() {
                continue;
            }
            if status.code() == Some(transport::PORTS_TAKEN_EXIT.into()) {
                self.stop_port_holders(r);
            }
            let p = self.procs.get_mut(&r).expect("every role has a slot");
            let Some(delay) = p.crashed() else {
                eprintln!(
                    "{} keeps failing ({status}); giving up after {MAX_RESTARTS} restarts in a row; see {}",
                    r.name(),
                    self.log_of(r).display()
                );
                outcome = Some(Outcome::Failed);
                continue;
            };
            eprintln!(
                "{} exited ({status}) after {:.1} s; restarting it in {:.2} s (restart {}; see {})",
                r.name(),
                lived.as_secs_f64(),
                delay.as_secs_f64(),
                p.restarts + 1,
                self.log_of(r).display()
            );
        }
        outcome
    }

    /// `r` could not open its ports: every spare is held by live processes
    /// that are not of this run, although they sit in the run's own domain.
    /// They are stopped, SIGTERM first and SIGKILL if they are still there
    /// at the next lock-out, so that `r`'s restart gets its ports.
    fn stop_port_holders(&mut self, r: Role) {
        let mut ours: Vec<u32> = self
            .procs
            .values()
            .filter_map(|p| p.child.as_ref().map(Child::id))
            .collect();
        ours.push(std::process::id());
        // Whoever started the launcher (a shell, a sweep, a test that also
        // peeks into the run) is not stopped by it.
        // SAFETY: getppid(2) cannot fail.
        ours.push(unsafe { libc::getppid() } as u32);
        let foreign = transport::foreign_nodes(&self.cfg.domain(), &ours);
        // A pid seen before but gone since may come back as another process.
        self.stopped_foreign
            .retain(|p| foreign.iter().any(|(f, _)| f == p));
        for (pid, node) in foreign {
            let again = !self.stopped_foreign.insert(pid);
            eprintln!(
                "{} found every port it needs taken; process {pid} (node {node:?}) is not of this run and holds ports in its domain: {} it",
                r.name(),
                if again { "killing" } else { "stopping" }
            );
            let sig = if again { libc::SIGKILL } else { libc::SIGTERM };
            // SAFETY: kill(2); the pid is a live process with a node in this
            // run's domain, which only processes of this user can open.
            unsafe { libc::kill(pid as i32, sig) };
        }
    }

    /// Starts the processes whose restart time has come.
    fn restart_due(&mut self) -> Result<()> {
        let now = Instant::now();
        for r in self.roles.clone() {
            let p = self.procs.get_mut(&r).expect("every role has a slot");
            if p.restart_at.is_none_or(|t| t > now) || p.child.is_some() {
                continue;
            }
            p.restart_at = None;
            if self.learner_done.is_some() || self.agg.final_seen() {
                continue;
            }
            if std::mem::take(&mut p.done_early) {
                eprintln!(
                    "{} exited 0, but the run has not ended within {} s: restarting it (see {})",
                    r.name(),
                    DONE_GRACE.as_secs(),
                    RunFolder(self.run_dir).log(&r.name()).display()
                );
            }
            p.restarts += 1;
            self.agg.count_restart(r.kind());
            let seen = self.agg.replay_inserted();
            let child = self.spawner.spawn(r, p.restarts, seen)?;
            if let Some((src, id)) = r.source() {
                self.agg.started(src, id, child.id());
            }
            p.child = Some(child);
            p.started = Instant::now();
        }
        Ok(())
    }

    /// Fails the run when its env steps have not moved for `run.watchdog_s`,
    /// naming the process that stalled.
    fn watchdog(&mut self) -> Option<Outcome> {
        let limit = Duration::from_secs(self.cfg.run.watchdog_s);
        if self.learner_done.is_some() {
            return None;
        }
        let steps = self.agg.env_steps();
        if steps > self.progress.0 {
            self.progress = (steps, Instant::now());
        }
        if let Some(expected) = self.agg.remote_waiting() {
            // Every actor is on other hosts and none reports: the run waits
            // for them (an actor host not started yet, or a link down).
            if self.progress.1.elapsed() >= Duration::from_secs(30) {
                println!(
                    "waiting for actor hosts: none of the {expected} remote actors reports (this host runs no actor)"
                );
                self.progress.1 = Instant::now();
            }
            return None;
        }
        if self.progress.1.elapsed() < limit {
            // Actors step; is anything learning from what they send?
            if let Some((still, updates)) = self.agg.updates_still()
                && still >= limit
            {
                eprintln!(
                    "no learner updates for {} s (stuck at {}) while actors step; see {}",
                    self.cfg.run.watchdog_s,
                    updates as u64,
                    self.log_of(Role::Learner).display()
                );
                return Some(Outcome::Failed);
            }
            return None;
        }
        let (who, why) = self.agg.stalled();
        eprintln!(
            "no env-step progress for {} s (stuck at {}): {who} {why}; see {}",
            self.cfg.run.watchdog_s,
            steps as u64,
            RunFolder(self.run_dir).log(&who).display()
        );
        Some(Outcome::Failed)
    }

    fn step(&mut self, domain: &Domain, stats: &Stats) -> Result<Option<Outcome>> {
        if !domain.sleep(Duration::from_millis(100)) {
            return Ok(Some(Outcome::Interrupted));
        }
        if let Some(relay) = &mut self.relay {
            relay.watch();
            if self.learner_done.is_some()
                && let Err(e) = relay.resend(domain)
                && relay.resent == 0
            {
                tracing::warn!("cannot send the final policy again: {e:#}");
            }
        }
        let mut outcome = self.poll_stats(stats)?;
        if outcome.is_none() {
            outcome = self.check_children();
        }
        match outcome {
            Some(Outcome::Finished) => {
                self.finished_at.get_or_insert_with(Instant::now);
            }
            Some(o) => return Ok(Some(o)),
            None => {}
        }
        if let Some(t) = self.finished_at {
            return Ok(self.remote_hold_final(t).then_some(Outcome::Finished));
        }
        self.restart_due()?;
        if let Some(o) = self.watchdog() {
            return Ok(Some(o));
        }
        if let Some(t) = self.learner_done
            && t.elapsed() > FINAL_REPORT
        {
            eprintln!(
                "the evaluator sent no final report within {} s of the learner finishing",
                FINAL_REPORT.as_secs()
            );
            return Ok(Some(Outcome::Failed));
        }
        Ok(None)
    }

    /// Whether the run may end: every remote actor that still reports holds
    /// the final policy (the relay sends it until then), or `FINAL_TO_REMOTE`
    /// has passed since the run finished. A run without remote actors ends
    /// at once.
    fn remote_hold_final(&self, finished: Instant) -> bool {
        let Some(version) = self.relay.as_ref().and_then(|r| r.version()) else {
            return true;
        };
        let behind = self.agg.remote_behind(version);
        if behind.is_empty() {
            return true;
        }
        if finished.elapsed() < FINAL_TO_REMOTE {
            return false;
        }
        eprintln!(
            "remote actors {behind:?} did not report the final policy within {} s of the run's end; ending without them",
            FINAL_TO_REMOTE.as_secs()
        );
        true
    }

    /// Stops every process, takes their last counters, writes summary.json.
    fn finish(&mut self, outcome: Outcome, stats: &Stats) -> Result<()> {
        stop_all(&mut self.procs);
        // The processes' last words: their final counters.
        for _ in 0..4096 {
            let Ok(Some(s)) = stats.receive() else { break };
            self.agg.take(s.payload());
        }
        let mut totals = self.agg.totals(outcome);
        totals.final_policy_resent = self.relay.as_ref().map_or(0, |r| r.resent);
        if totals.replay_snapshot_failures > 0 {
            let n = totals.replay_snapshot_failures;
            // The run may have finished, but a replay dying now would lose more.
            eprintln!(
                "the replay could not write {n} of its snapshots (a full disk?); see {}",
                self.log_of(Role::Replay).display()
            );
        }
        crate::outputs::write_json(&self.run_dir.join(SUMMARY), &totals)?;
        if !self.quiet {
            println!("run {:?}: {}", outcome, self.agg.summary());
        }
        Ok(())
    }
}

/// What a resumed run goes on from: which launch of the run this is (0 for
/// the first), and the metrics lines the earlier ones wrote.
pub(crate) struct Earlier {
    pub launch: u32,
    pub lines: Vec<crate::outputs::MetricsLine>,
}

/// A head's link: its flags, and how many of the run's actors it runs
/// itself (ids `0..local_actors`; the rest join from actor hosts).
pub(crate) struct HeadLink {
    pub args: Vec<String>,
    pub local_actors: usize,
    /// The join token, from which head and actor hosts derive the keys of
    /// remote actors' stats.
    pub token: String,
}

/// Where a launch's files are: its run folder, the `config.toml` every
/// process reads, and the folder of the binaries it starts.
pub(crate) struct Folders<'a> {
    pub run_dir: &'a Path,
    pub config: &'a Path,
    pub bin_dir: &'a Path,
}

/// The processes a launch runs: its actors `0..local_actors`, and the
/// link when actors join from other hosts.
fn roles(local_actors: usize, link: bool) -> Vec<Role> {
    let mut roles = vec![Role::Replay, Role::Learner];
    roles.extend((0..local_actors as u32).map(Role::Actor));
    roles.push(Role::Evaluator);
    if link {
        roles.push(Role::Link);
    }
    roles
}

/// The Python a Gymnasium run's actors run in (`python -m hindsight.actor`).
pub(crate) fn actor_python(cfg: &RunConfig) -> Option<String> {
    (cfg.env.kind == protocol::config::EnvKind::Gymnasium).then(|| cfg.env.python.clone())
}

/// The launch's aggregator: actors `remote` report over the link, and
/// every message must carry its process's key.
fn aggregator(cfg: &RunConfig, keys: &RunKeys, remote: std::ops::Range<u32>) -> Aggregator {
    let mut agg = Aggregator::new(cfg);
    agg.remote_actors(remote.clone());
    agg.require_tags(keys.stats_keys(cfg.run.actors as u32, remote));
    agg
}

/// What a launch says first.
fn headline(cfg: &RunConfig, run_dir: &Path) -> String {
    format!(
        "run {} ({}): {} actors x {} envs, budget {} env steps, folder {}",
        cfg.run.name,
        cfg.domain().trim_end_matches('_'),
        cfg.run.actors,
        cfg.run.envs_per_actor,
        cfg.run.total_env_steps,
        run_dir.display()
    )
}

/// This launch's TensorBoard events; none (said once) where the folder
/// cannot hold them, which must not stop a run.
fn event_writer(run_dir: &Path) -> Option<crate::run::tensorboard::EventWriter> {
    let dir = run_dir.join(crate::run::tensorboard::DIR);
    crate::run::tensorboard::EventWriter::create(&dir)
        .inspect_err(|e| tracing::warn!("no TensorBoard events for this launch: {e:#}"))
        .ok()
}

pub(crate) fn supervise(
    cfg: &RunConfig,
    folders: Folders,
    quiet: bool,
    earlier: &Earlier,
    head: Option<HeadLink>,
    secret: protocol::auth::Secret,
) -> Result<Outcome> {
    let Folders {
        run_dir,
        config,
        bin_dir,
    } = folders;
    let domain = Domain::join(&cfg.domain(), cfg.run.run_id, "launcher")?;
    let stats = domain.stats_subscriber()?;
    let local_actors = head.as_ref().map_or(cfg.run.actors, |h| h.local_actors);
    let roles = roles(local_actors, head.is_some());
    let remote = local_actors as u32..cfg.run.actors as u32;
    let keys = RunKeys {
        secret,
        token: head
            .as_ref()
            .map(|h| protocol::auth::Secret::from_bytes(h.token.as_bytes())),
        actors: cfg.run.actors as u32,
        remote: remote.clone(),
    };
    let agg = aggregator(cfg, &keys, remote);
    let mut s = Supervisor {
        cfg,
        run_dir,
        spawner: Spawner {
            bin_dir: bin_dir.to_path_buf(),
            run_dir: run_dir.to_path_buf(),
            config: config.to_path_buf(),
            learner_threads: cfg.learner.threads,
            incarnation_base: earlier.launch.saturating_mul(INCARNATIONS_PER_LAUNCH),
            link: head.map(|h| LinkArgs {
                args: h.args,
                actors_remote: false,
            }),
            keys,
            python: actor_python(cfg),
        },
        roles,
        procs: HashMap::new(),
        agg,
        // Only ever appended to: a resumed run's lines follow its earlier
        // launches' (a new run's folder holds none, see `resume`).
        metrics: OpenOptions::new()
            .create(true)
            .append(true)
            .open(run_dir.join(METRICS))?,
        tensorboard: event_writer(run_dir),
        curve: earlier.lines.iter().map(curve::point).collect(),
        quiet,
        learner_done: None,
        finished_at: None,
        relay: (local_actors < cfg.run.actors)
            .then(|| crate::run::relay::FinalRelay::new(&domain, cfg))
            .transpose()?,
        progress: (0.0, Instant::now()),
        stopped_foreign: Default::default(),
    };
    s.agg.resume(&earlier.lines);
    // Whatever goes wrong inside, every process is stopped and the summary written.
    let run = s.start_all().and_then(|()| {
        if !quiet {
            println!("{}", headline(cfg, run_dir));
        }
        loop {
            if let Some(o) = s.step(&domain, &stats)? {
                return Ok(o);
            }
        }
    });
    let outcome = *run.as_ref().unwrap_or(&Outcome::Failed);
    let finished = s.finish(outcome, &stats);
    let outcome = run?;
    finished?;
    Ok(outcome)
}
