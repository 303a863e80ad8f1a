//! Turns the processes' stats messages into one metrics line per epoch.

use protocol::{
    ActorStats, EvalStats, LearnerStats, RejectCounter, ReplayStats, RunConfig, Source, Stats,
    StatsMsg,
};
use std::collections::{HashMap, HashSet, VecDeque};
use std::time::Instant;

use crate::outputs::{Evaluation, RESTART_KINDS};
use crate::outputs::{LearnerTime, Profile, ReplayTime};
use crate::outputs::{MetricsLine, Outcome, RejectedBy, RemoteFigures, Restarts, Summary};
use crate::run::cpu::{CpuBook, Kind};
use crate::stats::{FINAL_EPOCHS, final_test_success, one_per_epoch, solved_at};

pub struct Line {
    /// The metrics line, as written (and handed to TensorBoard and the curve).
    pub metrics: MetricsLine,
    pub progress: String,
}

/// Entries kept per process: its newest incarnations; older ones' counters
/// are folded into one sum, so totals never go back and the table stays small.
const MAX_INCARNATIONS: usize = 32;

#[derive(Default, Clone, Copy)]
struct Mark {
    wall: f64,
    /// Remote actors' published episodes, and when they were counted.
    remote_published: f64,
    remote_wall: f64,
    inserted: f64,
    updates: f64,
    episodes: f64,
    successes: f64,
}

pub struct Aggregator {
    run_id: u64,
    /// The run's actor count: stats from other actor ids are refused.
    actors: usize,
    /// The ids of the actors on other hosts (behind a link): their stats
    /// come from pids this launcher did not start, and count.
    remote: std::ops::Range<u32>,
    start: Instant,
    /// Latest message per (source, id, pid): a restarted actor's
    /// predecessor keeps its last counters, so totals never go back.
    latest: HashMap<(u32, u32, u32), StatsMsg>,
    last: Mark,
    final_seen: bool,
    /// Restarts per process kind (replay, learner, actor, evaluator).
    restarts: Restarts,
    /// Per live process (source, id): its progress counter, when that last
    /// moved, and when its last message came (for the watchdog).
    progress: HashMap<(u32, u32), (f64, Instant, Instant)>,
    /// Per process (source, id): the pid of its live incarnation, the one
    /// that reported last.
    newest: HashMap<(u32, u32), u32>,
    /// The pids the launcher started, per process, oldest first: stats
    /// from any other pid are refused.
    started: HashMap<(u32, u32), VecDeque<u32>>,
    allowed: HashSet<(u32, u32, u32)>,
    /// Summed counters of incarnations dropped from `latest`, per source.
    retired: HashMap<u32, [f64; protocol::STATS_VALUES]>,
    /// Episodes and transitions dead replays held beyond their successors'
    /// snapshots (at least: counted at each successor's first report).
    replay_lost: (f64, f64),
    /// A process that sends no stats for this long is taken as hung.
    silent_after: std::time::Duration,
    rejects: RejectCounter,
    evals: Vec<Evaluation>,
    /// What earlier launches of a resumed run had counted: wall seconds,
    /// actor env steps, published episodes. Zero for a new run.
    before: (f64, f64, f64),
    /// The profile earlier launches of a resumed run had reached.
    profile_before: Profile,
    /// CPU time of the processes this launcher started (not remote ones).
    cpu: CpuBook,
    /// The key each process's stats must be tagged with, by (source, id):
    /// a pid is only a claim, the key is not. None: no tags are checked
    /// (a launcher whose processes hold no keys, as in unit tests).
    stats_keys: Option<HashMap<(u32, u32), protocol::auth::MacKey>>,
}

impl Aggregator {
    pub fn new(cfg: &RunConfig) -> Self {
        Aggregator {
            run_id: cfg.run.run_id,
            actors: cfg.run.actors,
            remote: 0..0,
            start: Instant::now(),
            latest: HashMap::new(),
            last: Mark::default(),
            final_seen: false,
            restarts: Restarts::default(),
            progress: HashMap::new(),
            newest: HashMap::new(),
            started: HashMap::new(),
            allowed: HashSet::new(),
            retired: HashMap::new(),
            replay_lost: (0.0, 0.0),
            silent_after: std::time::Duration::from_millis(
                (4 * cfg.run.stats_interval_ms).max(1000),
            ),
            rejects: RejectCounter::default(),
            evals: Vec::new(),
            before: (0.0, 0.0, 0.0),
            profile_before: Profile::default(),
            cpu: CpuBook::default(),
            stats_keys: None,
        }
    }

    /// From now on a stats message counts only when tagged with the key of
    /// the process it names.
    pub fn require_tags(&mut self, keys: HashMap<(u32, u32), protocol::auth::MacKey>) {
        self.stats_keys = Some(keys);
    }

    /// Actors `ids` run on other hosts: their stats count from any pid
    /// (each new one taken as a restart, so the table stays bounded).
    pub fn remote_actors(&mut self, ids: std::ops::Range<u32>) {
        self.remote = ids;
    }

    /// The newest counters of each remote actor that reported within the
    /// silence limit.
    fn live_remote(&self) -> Vec<ActorStats> {
        let src = Source::Actor as u32;
        self.remote
            .clone()
            .filter(|id| {
                self.progress
                    .get(&(src, *id))
                    .is_some_and(|p| p.2.elapsed() <= self.silent_after)
            })
            .filter_map(|id| self.newest_actor(id))
            .collect()
    }

    /// The counters of actor `id`'s newest process's newest report.
    fn newest_actor(&self, id: u32) -> Option<ActorStats> {
        let src = Source::Actor as u32;
        let pid = self.newest.get(&(src, id))?;
        self.latest
            .get(&(src, id, *pid))
            .map(|m| ActorStats::decode(&m.values))
    }

    /// The remote actors that reported in this launch and whose newest
    /// report holds a policy older than `version` (silent ones too: a link
    /// may be down).
    pub fn remote_behind(&self, version: u64) -> Vec<u32> {
        self.remote
            .clone()
            .filter(|id| {
                self.newest_actor(*id)
                    .is_some_and(|a| a.policy_version < version)
            })
            .collect()
    }

    /// With every actor on other hosts and none reporting now (none
    /// joined yet, or the link is down): how many are expected.
    pub fn remote_waiting(&self) -> Option<usize> {
        let all_remote = self.remote.start == 0 && !self.remote.is_empty();
        (all_remote && self.live_remote().is_empty()).then_some(self.remote.len())
    }

    /// Goes on from the metrics lines earlier launches of this run wrote
    /// (`hindsight launch --resume`): their evaluations count towards the
    /// headline figures, wall clock and restart counts go on from the last
    /// line, and epochs already reported are not reported again.
    pub fn resume(&mut self, lines: &[MetricsLine]) {
        let evals: Vec<Evaluation> = lines.iter().map(MetricsLine::evaluation).collect();
        // Files from before every epoch was written once may hold one twice.
        self.evals = one_per_epoch(&evals);
        let Some(last) = lines.last() else { return };
        self.restarts = last.restarts;
        self.profile_before = last.profile.unwrap_or_default();
        self.before = (
            last.wall_s,
            last.actor_env_steps as f64,
            last.published_episodes as f64,
        );
        self.last = Mark {
            wall: self.before.0,
            inserted: last.env_steps as f64,
            updates: last.updates as f64,
            episodes: 0.0,
            successes: 0.0,
            ..Mark::default()
        };
    }

    /// Seconds of the run so far, earlier launches included.
    fn wall(&self) -> f64 {
        self.before.0 + self.start.elapsed().as_secs_f64()
    }

    pub fn final_seen(&self) -> bool {
        self.final_seen
    }

    pub fn count_restart(&mut self, kind: &'static str) {
        self.restarts.count(kind);
    }

    /// How long the learner's update count has stood still, and where (from
    /// its first report; None before it).
    pub fn updates_still(&self) -> Option<(std::time::Duration, f64)> {
        self.progress
            .get(&(Source::Learner as u32, 0))
            .map(|p| (p.1.elapsed(), p.0))
    }

    /// Transitions the live replay reports it has taken in: what a learner
    /// started now may see batches claim.
    pub fn replay_inserted(&self) -> u64 {
        self.live_replay().inserted_transitions
    }

    /// Env steps the actors have taken (every actor's newest counters;
    /// a restarted actor's predecessor keeps its last).
    pub fn env_steps(&self) -> f64 {
        self.sum(|a: &ActorStats| a.env_steps as f64)
    }

    /// The process that holds the run up, and how: one that stopped sending
    /// stats (hung), else the one whose progress counter stood still longest.
    pub fn stalled(&self) -> (String, String) {
        let name = |&(src, id): &(u32, u32)| match src {
            s if s == Source::Actor as u32 => format!("actor-{id}"),
            s if s == Source::Learner as u32 => "learner".to_string(),
            _ => "replay".to_string(),
        };
        // Every process the run starts, with when it last reported; one
        // that never did counts from the start of the run, so a process
        // frozen before its first report is named too.
        let expected = [Source::Replay as u32, Source::Learner as u32]
            .map(|s| (s, 0))
            .into_iter()
            .chain((0..self.actors as u32).map(|i| (Source::Actor as u32, i)));
        let silent = expected
            .map(|k| (k, self.progress.get(&k).map_or(self.start, |p| p.2)))
            .filter(|(_, last)| last.elapsed() > self.silent_after)
            .max_by_key(|(_, last)| last.elapsed());
        if let Some((k, last)) = silent {
            return (
                name(&k),
                format!(
                    "has sent no stats for {:.0} s",
                    last.elapsed().as_secs_f64()
                ),
            );
        }
        match self
            .progress
            .iter()
            .max_by(|a, b| a.1.1.elapsed().cmp(&b.1.1.elapsed()))
        {
            Some((k, p)) => (
                name(k),
                format!(
                    "has made no progress for {:.0} s (its counter stands at {})",
                    p.1.elapsed().as_secs_f64(),
                    p.0
                ),
            ),
            None => ("replay".into(), "no process has reported at all".into()),
        }
    }

    /// Env steps the actors took over the whole run, earlier launches included.
    fn actor_env_steps(&self) -> f64 {
        self.before.1 + self.env_steps()
    }

    fn published(&self) -> f64 {
        self.before.2 + self.sum(|a: &ActorStats| a.published as f64)
    }

    /// The newest counters of every incarnation of an `S` process.
    fn all<S: Stats>(&self) -> impl Iterator<Item = S> + '_ {
        self.latest
            .values()
            .filter(|m| m.source == S::SOURCE as u32)
            .map(|m| S::decode(&m.values))
    }

    /// A value summed over every `S` process and incarnation, retired ones too.
    fn sum<S: Stats>(&self, f: impl Fn(&S) -> f64) -> f64 {
        let retired = self
            .retired
            .get(&(S::SOURCE as u32))
            .map_or(0.0, |r| f(&S::decode(r)));
        retired + self.all::<S>().map(|s| f(&s)).sum::<f64>()
    }

    /// The learner furthest on: a restarted learner's predecessor is
    /// behind it. Its values may be negative (losses, Q values).
    fn furthest_learner(&self) -> LearnerStats {
        self.all::<LearnerStats>()
            .max_by_key(|l| l.updates)
            .unwrap_or_default()
    }

    /// The live replay's counters: what a restarted replay holds now, not
    /// what its predecessor held when it died.
    fn live_replay(&self) -> ReplayStats {
        let src = Source::Replay as u32;
        self.newest
            .get(&(src, 0))
            .and_then(|pid| self.latest.get(&(src, 0, *pid)))
            .map_or_else(ReplayStats::default, |m| ReplayStats::decode(&m.values))
    }

    /// The largest value of any `S` process's incarnations (0 with none).
    fn one<S: Stats>(&self, f: impl Fn(&S) -> f64) -> f64 {
        self.all::<S>().map(|s| f(&s)).fold(0.0, f64::max)
    }

    /// The launcher started process (src, id) as `pid`: its stats count,
    /// and its CPU time is read from `/proc`.
    pub fn started(&mut self, src: Source, id: u32, pid: u32) {
        self.cpu.track(Kind::of(src), pid);
        self.allow(src, id, pid);
    }

    /// The stats of (src, id) from `pid` count. Beyond `MAX_INCARNATIONS`
    /// of one process, the oldest's last counters are folded into the
    /// retired sums and its entry goes.
    fn allow(&mut self, src: Source, id: u32, pid: u32) {
        let key = (src as u32, id);
        let pids = self.started.entry(key).or_default();
        pids.push_back(pid);
        self.allowed.insert((key.0, key.1, pid));
        while pids.len() > MAX_INCARNATIONS {
            let old = pids.pop_front().expect("more than one");
            self.allowed.remove(&(key.0, key.1, old));
            if let Some(m) = self.latest.remove(&(key.0, key.1, old)) {
                let r = self
                    .retired
                    .entry(key.0)
                    .or_insert([0.0; protocol::STATS_VALUES]);
                for (acc, v) in r.iter_mut().zip(m.values) {
                    *acc += v;
                }
            }
        }
    }

    /// Records one message; returns a metrics line when it is an evaluation report.
    pub fn take(&mut self, m: &StatsMsg) -> Option<Line> {
        let src = self.admit(m)?;
        self.cpu.refresh_now_and_then();
        let key = (m.source, m.source_id, m.pid);
        if self.latest.get(&key).is_some_and(|old| old.seq >= m.seq) {
            return None;
        }
        // Only an evaluator's report is decoded as one.
        let mut eval = (src == Source::Evaluator).then(|| EvalStats::decode(&m.values));
        let last_epoch = self.evals.last().map(|e| e.epoch);
        if let Some(eval) = &mut eval
            && last_epoch.is_some_and(|last| eval.epoch <= last)
        {
            // A restarted evaluator (or a resumed run's) evaluates the
            // policy it finds at once, maybe an epoch already reported: the
            // metrics never hold an epoch twice. The final policy's report
            // still ends the run, as the epoch after the last one written.
            if !eval.is_final {
                return None;
            }
            eval.epoch = last_epoch.unwrap_or(0) + 1;
        }
        if src == Source::Replay
            && let Some(prev) = self.newest.get(&(m.source, m.source_id))
            && *prev != m.pid
            && let Some(old) = self.latest.get(&(m.source, m.source_id, *prev))
        {
            // A new replay's first word: what its predecessor had stored
            // beyond what the new one started from died with it.
            let (old, new) = (
                ReplayStats::decode(&old.values),
                ReplayStats::decode(&m.values),
            );
            let lost = |o: u64, n: u64| o.saturating_sub(n) as f64;
            self.replay_lost.0 += lost(old.inserted_episodes, new.inserted_episodes);
            self.replay_lost.1 += lost(old.inserted_transitions, new.inserted_transitions);
        }
        self.latest.insert(key, *m);
        self.newest.insert((m.source, m.source_id), m.pid);
        self.note_progress(src, m);
        eval.map(|e| self.line(&e))
    }

    /// The source of a message that counts: valid, tagged with the key of
    /// the process it names, from a process this launcher started (or a
    /// remote actor, new or restarted there). Anything else is refused,
    /// counted by reason.
    fn admit(&mut self, m: &StatsMsg) -> Option<Source> {
        let src = match protocol::validate_stats(m, self.run_id) {
            Ok(s) => s,
            Err(r) => {
                self.rejects.record("stats message", r);
                return None;
            }
        };
        if let Some(keys) = &self.stats_keys
            && !keys
                .get(&(m.source, m.source_id))
                .is_some_and(|k| protocol::auth::is_tagged(m, &[], k))
        {
            self.rejects
                .record("stats message", protocol::Reject::Unauthenticated);
            return None;
        }
        let key = (m.source, m.source_id, m.pid);
        if !self.allowed.contains(&key)
            && src == Source::Actor
            && self.remote.contains(&m.source_id)
        {
            // An actor on another host, new to us or restarted there.
            if self.started.contains_key(&(m.source, m.source_id)) {
                self.count_restart("actor");
            }
            // Its pid is another host's: no CPU time of it here.
            self.allow(src, m.source_id, m.pid);
        }
        if !self.allowed.contains(&key) {
            // Not a process this launcher started: its numbers do not count,
            // and the table stays bounded by what the launcher started.
            self.rejects
                .record("stats message", protocol::Reject::Identity);
            return None;
        }
        Some(src)
    }

    /// The watchdog's view: when each process's progress counter last
    /// moved, and when it last spoke.
    fn note_progress(&mut self, src: Source, m: &StatsMsg) {
        let counter = match src {
            Source::Actor => ActorStats::decode(&m.values).env_steps as f64,
            Source::Learner => LearnerStats::decode(&m.values).updates as f64,
            Source::Replay => ReplayStats::decode(&m.values).inserted_transitions as f64,
            _ => return,
        };
        let now = Instant::now();
        let e = self
            .progress
            .entry((m.source, m.source_id))
            .or_insert((counter, now, now));
        if counter != e.0 {
            (e.0, e.1) = (counter, now);
        }
        e.2 = now;
    }

    /// (steps/s, updates/s, train success) since the last line. Rates come
    /// from the evaluated snapshot's own counters: stats messages may be
    /// older than a short epoch.
    fn rates(&mut self, e: &EvalStats, wall: f64) -> (f64, f64, Option<f64>) {
        let (inserted, updates) = (e.env_steps as f64, e.updates as f64);
        let episodes = self.sum(|a: &ActorStats| a.episodes as f64);
        let successes = self.sum(|a: &ActorStats| a.successes as f64);
        let dt = (wall - self.last.wall).max(1e-9);
        let steps_per_s = (inserted - self.last.inserted) / dt;
        // A restarted learner resumes a little behind where its predecessor
        // stopped (at its last saved state): no negative rate for that.
        let updates_per_s = ((updates - self.last.updates) / dt).max(0.0);
        let d_eps = episodes - self.last.episodes;
        // None when no actor reported a finished episode since the last line.
        let train_success = (d_eps > 0.0).then(|| (successes - self.last.successes) / d_eps);
        let (episodes, successes) = if d_eps > 0.0 {
            (episodes, successes)
        } else {
            (self.last.episodes, self.last.successes)
        };
        self.last = Mark {
            wall,
            inserted,
            updates,
            episodes,
            successes,
            ..self.last
        };
        (steps_per_s, updates_per_s, train_success)
    }

    /// The remote actors' figures for a metrics line (keys `remote_*`)
    /// and the progress line; none in a run without remote actors.
    fn remote_figures(&mut self, version: f64, wall: f64) -> Option<(RemoteFigures, String)> {
        if self.remote.is_empty() {
            return None;
        }
        let live = self.live_remote();
        let remote = self.remote.clone();
        let published = self.sum_where(|id| remote.contains(&id), |a| a.published as f64);
        let dt = (wall - self.last.remote_wall).max(1e-9);
        let per_s = ((published - self.last.remote_published) / dt).max(0.0);
        (self.last.remote_published, self.last.remote_wall) = (published, wall);
        let mean = |f: &dyn Fn(&ActorStats) -> f64| mean_of(&live, f);
        let lag = mean(&|a| (version - a.policy_version as f64).max(0.0));
        let max = |f: &dyn Fn(&ActorStats) -> f64| live.iter().map(f).fold(0.0, f64::max);
        let figures = RemoteFigures {
            remote_actors: live.len(),
            remote_published_episodes: published as u64,
            remote_episodes_per_s: per_s,
            remote_policy_lag: lag,
            remote_policy_latency_p50_ms: mean(&|a| a.policy_latency_p50_ms),
            remote_policy_latency_p99_ms: max(&|a| a.policy_latency_p99_ms),
            remote_resent_episodes: self.sum_where(|id| remote.contains(&id), |a| a.resent as f64)
                as u64,
            remote_unacked_episodes: live.iter().map(|a| a.unacked).sum::<u64>(),
        };
        let progress = format!(
            " | remote {}/{} actors {per_s:.0} eps/s lag {lag:.1}",
            live.len(),
            self.remote.len()
        );
        Some((figures, progress))
    }

    /// Like `sum`, over the actors whose id `which` admits (retired
    /// incarnations are not kept per id, so they are left out).
    fn sum_where(&self, which: impl Fn(u32) -> bool, f: impl Fn(&ActorStats) -> f64) -> f64 {
        self.latest
            .values()
            .filter(|m| m.source == Source::Actor as u32 && which(m.source_id))
            .map(|m| f(&ActorStats::decode(&m.values)))
            .sum()
    }

    /// The live actors' newest counters: one (id, pid) each, the one with
    /// the newest policy per id.
    fn live_actors(&self) -> Vec<ActorStats> {
        let mut per_actor: HashMap<u32, ActorStats> = HashMap::new();
        for m in self
            .latest
            .values()
            .filter(|m| m.source == Source::Actor as u32)
        {
            let a = ActorStats::decode(&m.values);
            let keep = per_actor
                .get(&m.source_id)
                .is_none_or(|o| o.policy_version <= a.policy_version);
            if keep {
                per_actor.insert(m.source_id, a);
            }
        }
        per_actor.into_values().collect()
    }

    /// Messages refused anywhere in the run, by who refused them.
    fn rejected_by(&self) -> RejectedBy {
        RejectedBy {
            replay: self.sum(|r: &ReplayStats| r.rejected as f64) as u64,
            learner: self.one(|l: &LearnerStats| l.rejected as f64) as u64,
            actors: self.sum(|a: &ActorStats| a.rejected as f64) as u64,
            evaluator: self.one(|e: &EvalStats| e.rejected as f64) as u64,
            launcher: self.rejects.total(),
        }
    }

    fn line(&mut self, e: &EvalStats) -> Line {
        let wall = self.wall();
        let (steps_per_s, updates_per_s, train_success) = self.rates(e, wall);
        let version = self.one(|l: &LearnerStats| l.policy_version as f64);
        let actors = self.live_actors();
        let mean_over_actors = |f: &dyn Fn(&ActorStats) -> f64| mean_of(&actors, f);
        let lag = mean_over_actors(&|a| (version - a.policy_version as f64).max(0.0));
        let remote = self.remote_figures(version, wall);
        let rejected = self.rejected_by().total();
        let (test, final_) = (e.success_rate.0, e.is_final);
        self.final_seen |= final_;
        self.evals.push(Evaluation {
            epoch: e.epoch,
            env_steps: e.env_steps,
            updates: e.updates,
            wall_s: wall,
            test_success: test,
        });
        let (replay, learner) = (self.live_replay(), self.furthest_learner());
        let metrics = MetricsLine {
            epoch: e.epoch,
            env_steps: e.env_steps,
            episodes: replay.inserted_episodes,
            updates: e.updates,
            wall_s: (wall * 1000.0).round() / 1000.0,
            test_success: test,
            train_success,
            loss: self.one(|l: &LearnerStats| l.loss),
            actor_loss: learner.actor_loss.0,
            mean_q: learner.mean_q.0,
            policy_version: e.policy_version,
            policy_lag: lag,
            steps_per_s,
            updates_per_s,
            replay_size: replay.stored_transitions,
            replay_inserted: replay.inserted_transitions,
            sampled_transitions: replay.sampled_transitions,
            evicted_episodes: replay.evicted_episodes,
            rejected,
            replay_restored: replay.restored_transitions,
            replay_lost_episodes: self.replay_lost.0 as u64,
            replay_lost_transitions: self.replay_lost.1 as u64,
            actor_env_steps: self.actor_env_steps() as u64,
            published_episodes: self.published() as u64,
            replay_snapshots: self.sum(|r: &ReplayStats| r.snapshots as f64) as u64,
            replay_out_of_order_episodes: self.sum(|r: &ReplayStats| r.out_of_order_episodes as f64)
                as u64,
            insert_wait_s: self.sum(|r: &ReplayStats| r.insert_wait_s),
            sample_wait_s: self.sum(|r: &ReplayStats| r.sample_wait_s),
            actor_blocked_s: self.sum(|a: &ActorStats| a.blocked_s),
            learner_wait_s: self.one(|l: &LearnerStats| l.wait_s),
            policy_latency_ms: mean_over_actors(&|a| a.policy_latency_ms),
            policy_latency_p50_ms: mean_over_actors(&|a| a.policy_latency_p50_ms),
            policy_latency_p99_ms: actors
                .iter()
                .map(|a| a.policy_latency_p99_ms)
                .fold(0.0, f64::max),
            batch_latency_p50_ms: self.one(|l: &LearnerStats| l.batch_latency_p50_ms),
            batch_latency_p99_ms: self.one(|l: &LearnerStats| l.batch_latency_p99_ms),
            is_final: final_,
            restarts: self.restarts,
            remote: remote.as_ref().map(|(r, _)| *r),
            profile: Some(self.profile()),
        };
        let progress = progress(&metrics, remote.as_ref().map_or("", |(_, p)| p.as_str()));
        Line { metrics, progress }
    }

    /// Where the run's time went so far, earlier launches included.
    fn profile(&mut self) -> Profile {
        self.cpu.refresh();
        let l = |f: fn(&LearnerStats) -> f64| self.sum(f);
        let r = |f: fn(&ReplayStats) -> f64| self.sum(f);
        let now = Profile {
            cpu: self.cpu.totals(),
            learner: LearnerTime {
                wait_s: l(|s| s.wait_s),
                check_s: l(|s| s.check_s),
                update_s: l(|s| s.update_s),
                backward_thread_s: l(|s| s.backward_thread_s),
                adam_thread_s: l(|s| s.adam_thread_s),
                polyak_s: l(|s| s.polyak_s),
                publish_s: l(|s| s.publish_s),
                checkpoint_s: l(|s| s.checkpoint_s),
            },
            replay: ReplayTime {
                receive_s: r(|s| s.receive_s),
                insert_s: r(|s| s.insert_s),
                normalizer_s: r(|s| s.normalizer_s),
                sample_s: r(|s| s.sample_s),
                snapshot_s: r(|s| s.snapshot_s),
                idle_s: r(|s| s.idle_s),
            },
        };
        self.profile_before.plus(now)
    }

    /// Totals over the whole run, from every process's last counters.
    pub fn totals(&self, outcome: Outcome) -> Summary {
        let rejected_by = self.rejected_by();
        let replay = self.live_replay();
        Summary {
            outcome,
            wall_s: self.wall(),
            env_steps: replay.inserted_transitions,
            episodes: replay.inserted_episodes,
            updates: self.one(|l: &LearnerStats| l.updates as f64) as u64,
            sampled_transitions: replay.sampled_transitions,
            evicted_episodes: replay.evicted_episodes,
            dropped_batches: replay.dropped_batches,
            actor_env_steps: self.actor_env_steps() as u64,
            published_episodes: self.published() as u64,
            replay_snapshots: self.sum(|r: &ReplayStats| r.snapshots as f64) as u64,
            replay_snapshot_failures: self.sum(|r: &ReplayStats| r.snapshot_failures as f64) as u64,
            replay_lost_episodes: self.replay_lost.0 as u64,
            replay_lost_transitions: self.replay_lost.1 as u64,
            learner_nonfinite_skipped: self.sum(|l: &LearnerStats| l.nonfinite_skipped as f64)
                as u64,
            learner_rollbacks: self.sum(|l: &LearnerStats| l.rollbacks as f64) as u64,
            rejected: rejected_by.total(),
            rejected_by,
            epochs: self.evals.len(),
            final_test_success: final_test_success(&self.evals),
            final_epochs: self.evals.len().min(FINAL_EPOCHS),
            best_test_success: self.best(),
            solved_at: solved_at(&self.evals),
            final_policy_resent: 0,
            restarts: self.restarts,
        }
    }

    fn best(&self) -> f64 {
        self.evals
            .iter()
            .map(|e| e.test_success)
            .fold(0.0, f64::max)
    }

    pub fn summary(&self) -> String {
        format!(
            "{} epochs, final test success {:.2} (mean of the last {}), {}, restarts: {}, {:.1} s",
            self.evals.len(),
            final_test_success(&self.evals).unwrap_or(0.0),
            self.evals.len().min(FINAL_EPOCHS),
            match solved_at(&self.evals) {
                Some(e) => format!(
                    "solved at {} env steps ({}-epoch mean ≥ {})",
                    e.env_steps,
                    crate::stats::SMOOTHING,
                    crate::stats::SOLVED
                ),
                None => "not solved".into(),
            },
            if self.restarts.total() == 0 {
                "none".to_string()
            } else {
                RESTART_KINDS
                    .iter()
                    .filter(|k| self.restarts.get(k) > 0)
                    .map(|k| format!("{k} {}", self.restarts.get(k)))
                    .collect::<Vec<_>>()
                    .join(", ")
            },
            self.start.elapsed().as_secs_f64()
        )
    }
}

/// The line a launch prints per epoch; `remote`: the remote actors' part.
fn progress(l: &MetricsLine, remote: &str) -> String {
    format!(
        "epoch {:>4} | env steps {:>9} | test success {:.2} | train {} | {:>7.0} steps/s | {:>6.0} updates/s | policy lag {:.1}{remote}{}",
        l.epoch,
        l.env_steps,
        l.test_success,
        l.train_success
            .map(|t| format!("{t:.2}"))
            .unwrap_or_else(|| "  - ".into()),
        l.steps_per_s,
        l.updates_per_s,
        l.policy_lag,
        if l.is_final { " | final" } else { "" }
    )
}

/// The mean of `f` over `actors` (0 with none).
fn mean_of(actors: &[ActorStats], f: &dyn Fn(&ActorStats) -> f64) -> f64 {
    if actors.is_empty() {
        0.0
    } else {
        actors.iter().map(f).sum::<f64>() / actors.len() as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stats_message_counts_only_under_the_key_of_the_process_it_names() {
        let mut cfg = RunConfig::load("bitflip15", &[]).unwrap();
        cfg.run.run_id = 7;
        let secret = protocol::auth::Secret::from_bytes(b"launch");
        let key = |role: &str| secret.derive(&format!("stats/{role}"));
        let mut agg = Aggregator::new(&cfg);
        agg.require_tags(HashMap::from([
            ((Source::Actor as u32, 0), key("actor-0")),
            ((Source::Evaluator as u32, 0), key("evaluator")),
        ]));
        agg.started(Source::Actor, 0, 11);
        let steps = ActorStats {
            env_steps: 10,
            ..Default::default()
        };
        let bare = StatsMsg {
            pid: 11,
            ..steps.message(7, 0, 1)
        };
        // Right pid and all, but no tag; then the evaluator's key.
        agg.take(&bare);
        let mut wrong = bare;
        protocol::auth::tag(&mut wrong, &[], &key("evaluator"));
        agg.take(&wrong);
        assert_eq!(agg.env_steps(), 0.0);
        assert_eq!(agg.rejects.total(), 2);
        let mut good = bare;
        protocol::auth::tag(&mut good, &[], &key("actor-0"));
        agg.take(&good);
        assert_eq!(agg.env_steps(), 10.0);
    }

    #[test]
    fn only_started_processes_count_and_the_table_stays_bounded() {
        let mut cfg = RunConfig::load("bitflip15", &[]).unwrap();
        cfg.run.run_id = 7;
        let mut agg = Aggregator::new(&cfg);
        let msg = |id: u32, pid: u32| {
            let steps = ActorStats {
                env_steps: 10,
                ..Default::default()
            };
            StatsMsg {
                pid,
                ..steps.message(7, id, 1)
            }
        };
        // A thousand restarts of actor 0, each reporting its 10 steps.
        for pid in 0..1000 {
            agg.started(Source::Actor, 0, pid);
            agg.take(&msg(0, pid));
        }
        assert_eq!(agg.latest.len(), MAX_INCARNATIONS);
        assert_eq!(
            agg.env_steps(),
            10_000.0,
            "the dropped incarnations still count"
        );
        // A pid the launcher never started, and an actor id the run lacks.
        agg.take(&msg(0, 5000));
        agg.take(&msg(cfg.run.actors as u32, 1));
        assert_eq!(agg.rejects.total(), 2);
        assert_eq!(agg.env_steps(), 10_000.0);
    }

    #[test]
    fn a_remote_actors_stats_count_from_any_pid_and_a_local_ones_do_not() {
        let mut cfg = RunConfig::load("bitflip15", &[]).unwrap();
        cfg.run.run_id = 7;
        let mut agg = Aggregator::new(&cfg);
        agg.remote_actors(1..2);
        assert_eq!(agg.remote_waiting(), None, "actor 0 runs on the head");
        let msg = |id: u32, pid: u32| StatsMsg {
            pid,
            ..ActorStats {
                env_steps: 10,
                published: 3,
                ..Default::default()
            }
            .message(7, id, 1)
        };
        agg.take(&msg(1, 40_000));
        agg.take(&msg(1, 40_001));
        agg.take(&msg(0, 40_002));
        assert_eq!(agg.rejects.total(), 1, "actor 0 is local: a stranger's pid");
        assert_eq!(agg.env_steps(), 20.0, "two incarnations of remote actor 1");
        assert_eq!(agg.live_remote().len(), 1);
        let mut all_remote = Aggregator::new(&cfg);
        all_remote.remote_actors(0..2);
        assert_eq!(all_remote.remote_waiting(), Some(2), "none joined yet");
        all_remote.take(&msg(0, 40_000));
        assert_eq!(all_remote.remote_waiting(), None);
    }

    #[test]
    fn the_watchdog_names_a_process_that_never_reported() {
        let mut cfg = RunConfig::load("bitflip15", &[]).unwrap();
        cfg.run.run_id = 7;
        cfg.run.actors = 2;
        let mut agg = Aggregator::new(&cfg);
        agg.silent_after = std::time::Duration::ZERO;
        agg.start -= std::time::Duration::from_secs(30);
        let report = |agg: &mut Aggregator, m: StatsMsg| {
            let src = Source::from_u32(m.source).unwrap();
            agg.started(src, m.source_id, m.pid);
            agg.take(&m);
        };
        report(&mut agg, ReplayStats::default().message(7, 0, 1));
        report(&mut agg, LearnerStats::default().message(7, 0, 1));
        report(&mut agg, ActorStats::default().message(7, 0, 1));
        // Actor 1 was started with the run and has never sent a word.
        let (who, why) = agg.stalled();
        assert_eq!(who, "actor-1", "{why}");
        assert!(why.starts_with("has sent no stats for 30 s"), "{why}");
    }

    #[test]
    fn every_kind_of_restart_is_counted_and_survives_a_resume() {
        let cfg = RunConfig::load("bitflip15", &[]).unwrap();
        let mut agg = Aggregator::new(&cfg);
        for kind in ["actor", "actor", "learner", "link"] {
            agg.count_restart(kind);
        }
        let t = agg.totals(Outcome::Finished).restarts;
        let counts: Vec<u64> = RESTART_KINDS.iter().map(|k| t.get(k)).collect();
        assert_eq!(counts, [2, 1, 0, 0, 1], "{t:?}");
        // A resumed launch goes on from its last line's counts.
        let mut resumed = Aggregator::new(&cfg);
        let last = MetricsLine::parse(
            r#"{"epoch": 1, "env_steps": 0, "test_success": 0, "actor_restarts": 2, "link_restarts": 1}"#,
        )
        .unwrap();
        resumed.resume(&[last]);
        resumed.count_restart("link");
        let t = resumed.totals(Outcome::Finished).restarts;
        assert_eq!((t.actor_restarts, t.link_restarts), (2, 2));
    }

    #[test]
    fn an_epoch_is_written_once_and_the_final_report_still_ends_the_run() {
        let mut cfg = RunConfig::load("bitflip15", &[]).unwrap();
        cfg.run.run_id = 7;
        let mut agg = Aggregator::new(&cfg);
        agg.started(Source::Evaluator, 0, std::process::id());
        let mut seq = 0;
        let mut report = |agg: &mut Aggregator, epoch: u64, rate: f64, is_final: bool| {
            seq += 1;
            let e = EvalStats {
                epoch,
                env_steps: epoch * 3000,
                success_rate: protocol::Fraction(rate),
                is_final,
                ..Default::default()
            };
            agg.take(&e.message(7, 0, seq))
                .map(|l| (l.metrics.epoch, l.metrics.is_final))
        };
        assert_eq!(report(&mut agg, 1, 0.2, false), Some((1, false)));
        assert_eq!(report(&mut agg, 2, 0.4, false), Some((2, false)));
        // A restarted evaluator's first report, of an epoch already written.
        assert_eq!(report(&mut agg, 2, 0.6, false), None);
        // The final policy at that epoch: the next epoch, marked final.
        assert_eq!(report(&mut agg, 2, 0.8, true), Some((3, true)));
        assert!(agg.final_seen());
        let epochs: Vec<u64> = agg.evals.iter().map(|e| e.epoch).collect();
        assert_eq!(epochs, [1, 2, 3]);

        // A resumed run's earlier lines, one epoch written twice as files
        // from before this rule hold it: the last report stands.
        let mut resumed = Aggregator::new(&cfg);
        let line = |epoch, test_success, is_final| MetricsLine {
            epoch,
            test_success,
            is_final,
            ..MetricsLine::default()
        };
        resumed.resume(&[line(1, 0.5, false), line(2, 0.7, false), line(2, 0.9, true)]);
        let got: Vec<(u64, f64)> = resumed
            .evals
            .iter()
            .map(|e| (e.epoch, e.test_success))
            .collect();
        assert_eq!(got, [(1, 0.5), (2, 0.9)]);
    }
}
