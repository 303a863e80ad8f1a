//! Turns the processes' stats messages into one metrics line per epoch.

use protocol::{
    RejectCounter, RunConfig, Source, StatsMsg, actor_stats as ac, eval_stats as ev,
    learner_stats as ls, replay_stats as rs,
};
use serde_json::json;
use std::collections::{BTreeMap, HashMap, HashSet, VecDeque};
use std::time::Instant;

pub struct Line {
    pub json: String,
    pub progress: String,
    pub final_: bool,
    /// (env steps, test success, train success) for the learning curve.
    pub point: (f64, f64, Option<f64>),
}

/// Entries kept per process: its newest incarnations; older ones' counters
/// are folded into one sum, so totals never go back and the table stays small.
const MAX_INCARNATIONS: usize = 32;

/// Epochs whose test success is averaged into a run's headline figure.
pub const FINAL_EPOCHS: usize = 5;
/// The test success a run counts as solving its task.
pub const SOLVED: f64 = 0.9;

/// One evaluation, as the headline figures need it.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct Evaluation {
    pub epoch: u64,
    pub env_steps: u64,
    pub updates: u64,
    pub wall_s: f64,
    pub test_success: f64,
}

/// Mean test success of the last `FINAL_EPOCHS` evaluations (fewer if the
/// run had fewer): the figure a run is reported by.
pub fn final_test_success(evals: &[Evaluation]) -> Option<f64> {
    let last = &evals[evals.len().saturating_sub(FINAL_EPOCHS)..];
    (!last.is_empty()).then(|| last.iter().map(|e| e.test_success).sum::<f64>() / last.len() as f64)
}

/// The first evaluation at or above `SOLVED`.
pub fn first_solved(evals: &[Evaluation]) -> Option<Evaluation> {
    evals.iter().find(|e| e.test_success >= SOLVED).copied()
}

#[derive(Default, Clone, Copy)]
struct Mark {
    wall: f64,
    inserted: f64,
    updates: f64,
    episodes: f64,
    successes: f64,
}

pub struct Aggregator {
    run_id: u64,
    /// The run's actor count: stats from other actor ids are refused.
    actors: usize,
    start: Instant,
    /// Latest message per (source, id, pid): a restarted actor's
    /// predecessor keeps its last counters, so totals never go back.
    latest: HashMap<(u32, u32, u32), StatsMsg>,
    last: Mark,
    final_seen: bool,
    /// Restarts per process kind (replay, learner, actor, evaluator).
    restarts: BTreeMap<&'static str, u64>,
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
}

/// The restart counters a metrics line carries, by process kind.
const RESTART_KINDS: [&str; 4] = ["actor", "learner", "replay", "evaluator"];

impl Aggregator {
    pub fn new(cfg: &RunConfig) -> Self {
        Aggregator {
            run_id: cfg.run.run_id,
            actors: cfg.run.actors,
            start: Instant::now(),
            latest: HashMap::new(),
            last: Mark::default(),
            final_seen: false,
            restarts: BTreeMap::new(),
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
        }
    }

    /// Goes on from the metrics lines earlier launches of this run wrote
    /// (`hindsight launch --resume`): their evaluations count towards the
    /// headline figures, wall clock and restart counts go on from the last
    /// line, and epochs already reported are not reported again.
    pub fn resume(&mut self, lines: &[serde_json::Value]) {
        let num = |l: &serde_json::Value, k: &str| l[k].as_f64().unwrap_or(0.0);
        for l in lines {
            self.evals.push(Evaluation {
                epoch: num(l, "epoch") as u64,
                env_steps: num(l, "env_steps") as u64,
                updates: num(l, "updates") as u64,
                wall_s: num(l, "wall_s"),
                test_success: num(l, "test_success"),
            });
        }
        let Some(last) = lines.last() else { return };
        for kind in RESTART_KINDS {
            self.restarts
                .insert(kind, num(last, &format!("{kind}_restarts")) as u64);
        }
        self.before = (
            num(last, "wall_s"),
            num(last, "actor_env_steps"),
            num(last, "published_episodes"),
        );
        self.last = Mark {
            wall: self.before.0,
            inserted: num(last, "env_steps"),
            updates: num(last, "updates"),
            episodes: 0.0,
            successes: 0.0,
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
        *self.restarts.entry(kind).or_default() += 1;
    }

    fn restarts_of(&self, kind: &str) -> u64 {
        self.restarts.get(kind).copied().unwrap_or(0)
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
        self.live(Source::Replay, rs::INSERTED_TRANSITIONS) as u64
    }

    /// Env steps the actors have taken (every actor's newest counters;
    /// a restarted actor's predecessor keeps its last).
    pub fn env_steps(&self) -> f64 {
        self.sum(Source::Actor, ac::ENV_STEPS)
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
        self.before.2 + self.sum(Source::Actor, ac::PUBLISHED)
    }

    fn sum(&self, src: Source, i: usize) -> f64 {
        let retired = self.retired.get(&(src as u32)).map_or(0.0, |r| r[i]);
        retired
            + self
                .latest
                .values()
                .filter(|m| m.source == src as u32)
                .map(|m| m.values[i])
                .sum::<f64>()
    }

    /// A learner value that may be negative (losses, Q values), from the
    /// learner furthest on: a restarted learner's predecessor is behind it.
    fn learner_signed(&self, i: usize) -> f64 {
        self.latest
            .values()
            .filter(|m| m.source == Source::Learner as u32)
            .max_by(|a, b| a.values[ls::UPDATES].total_cmp(&b.values[ls::UPDATES]))
            .map(|m| m.values[i])
            .unwrap_or(0.0)
    }

    /// A value of the live incarnation of (src, 0): what a restarted
    /// replay holds now, not what its predecessor held when it died.
    fn live(&self, src: Source, i: usize) -> f64 {
        self.newest
            .get(&(src as u32, 0))
            .and_then(|pid| self.latest.get(&(src as u32, 0, *pid)))
            .map_or(0.0, |m| m.values[i])
    }

    fn one(&self, src: Source, i: usize) -> f64 {
        self.latest
            .values()
            .filter(|m| m.source == src as u32)
            .map(|m| m.values[i])
            .fold(0.0, f64::max)
    }

    /// The launcher started process (src, id) as `pid`: its stats count.
    /// Beyond `MAX_INCARNATIONS` of one process, the oldest's last counters
    /// are folded into the retired sums and its entry goes.
    pub fn started(&mut self, src: Source, id: u32, pid: u32) {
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
        let src = match protocol::validate_stats(m, self.run_id) {
            Ok(s) => s,
            Err(r) => {
                self.rejects.record("stats message", r);
                return None;
            }
        };
        let key = (m.source, m.source_id, m.pid);
        if !self.allowed.contains(&key) {
            // Not a process this launcher started: its numbers do not count,
            // and the table stays bounded by what the launcher started.
            self.rejects
                .record("stats message", protocol::Reject::Identity);
            return None;
        }
        if self.latest.get(&key).is_some_and(|old| old.seq >= m.seq) {
            return None;
        }
        if src == Source::Evaluator
            && m.values[ev::FINAL] == 0.0
            && self
                .evals
                .last()
                .is_some_and(|e| m.values[ev::EPOCH] as u64 <= e.epoch)
        {
            // A restarted evaluator (or a resumed run's) evaluates the
            // policy it finds at once, maybe an epoch already reported.
            return None;
        }
        if src == Source::Replay
            && let Some(prev) = self.newest.get(&(m.source, m.source_id))
            && *prev != m.pid
            && let Some(old) = self.latest.get(&(m.source, m.source_id, *prev))
        {
            // A new replay's first word: what its predecessor had stored
            // beyond what the new one started from died with it.
            let lost = |i: usize| (old.values[i] - m.values[i]).max(0.0);
            self.replay_lost.0 += lost(rs::INSERTED_EPISODES);
            self.replay_lost.1 += lost(rs::INSERTED_TRANSITIONS);
        }
        self.latest.insert(key, *m);
        self.newest.insert((m.source, m.source_id), m.pid);
        let counter = match src {
            Source::Actor => Some(m.values[ac::ENV_STEPS]),
            Source::Learner => Some(m.values[ls::UPDATES]),
            Source::Replay => Some(m.values[rs::INSERTED_TRANSITIONS]),
            _ => None,
        };
        if let Some(c) = counter {
            let now = Instant::now();
            let e = self
                .progress
                .entry((m.source, m.source_id))
                .or_insert((c, now, now));
            if c != e.0 {
                (e.0, e.1) = (c, now);
            }
            e.2 = now;
        }
        (src == Source::Evaluator).then(|| self.line(m))
    }

    fn line(&mut self, e: &StatsMsg) -> Line {
        let wall = self.wall();
        // Rates from the evaluated snapshot's own counters: stats messages
        // may be older than a short epoch.
        let inserted = e.values[ev::ENV_STEPS];
        let updates = e.values[ev::UPDATES];
        let episodes = self.sum(Source::Actor, ac::EPISODES);
        let successes = self.sum(Source::Actor, ac::SUCCESSES);
        let dt = (wall - self.last.wall).max(1e-9);
        let steps_per_s = (inserted - self.last.inserted) / dt;
        // A restarted learner resumes a little behind where its predecessor
        // stopped (at its last saved state): no negative rate for that.
        let updates_per_s = ((updates - self.last.updates) / dt).max(0.0);
        let d_eps = episodes - self.last.episodes;
        // None when no actor reported a finished episode since the last line.
        let train_success = (d_eps > 0.0).then(|| (successes - self.last.successes) / d_eps);
        self.last = Mark {
            wall,
            inserted,
            updates,
            episodes: if d_eps > 0.0 {
                episodes
            } else {
                self.last.episodes
            },
            successes: if d_eps > 0.0 {
                successes
            } else {
                self.last.successes
            },
        };

        let version = self.one(Source::Learner, ls::POLICY_VERSION);
        // Lag of the live actors only: one (id, pid) each, newest pid per id.
        let mut per_actor: HashMap<u32, &StatsMsg> = HashMap::new();
        for m in self
            .latest
            .values()
            .filter(|m| m.source == Source::Actor as u32)
        {
            let keep = per_actor
                .get(&m.source_id)
                .is_none_or(|o| o.values[ac::POLICY_VERSION] <= m.values[ac::POLICY_VERSION]);
            if keep {
                per_actor.insert(m.source_id, m);
            }
        }
        let lag = if per_actor.is_empty() {
            0.0
        } else {
            per_actor
                .values()
                .map(|m| (version - m.values[ac::POLICY_VERSION]).max(0.0))
                .sum::<f64>()
                / per_actor.len() as f64
        };
        let rejected = self.sum(Source::Replay, rs::REJECTED)
            + self.one(Source::Learner, ls::REJECTED)
            + self.sum(Source::Actor, ac::REJECTED)
            + self.one(Source::Evaluator, ev::REJECTED)
            + self.rejects.total() as f64;
        let test = e.values[ev::SUCCESS_RATE];
        let final_ = e.values[ev::FINAL] > 0.0;
        self.final_seen |= final_;
        let env_steps = e.values[ev::ENV_STEPS];
        self.evals.push(Evaluation {
            epoch: e.values[ev::EPOCH] as u64,
            env_steps: env_steps as u64,
            updates: updates as u64,
            wall_s: wall,
            test_success: test,
        });
        let j = json!({
            "epoch": e.values[ev::EPOCH] as u64,
            "env_steps": env_steps as u64,
            "episodes": self.live(Source::Replay, rs::INSERTED_EPISODES) as u64,
            "updates": e.values[ev::UPDATES] as u64,
            "wall_s": (wall * 1000.0).round() / 1000.0,
            "test_success": test,
            "train_success": train_success,
            "loss": self.one(Source::Learner, ls::LOSS),
            "actor_loss": self.learner_signed(ls::ACTOR_LOSS),
            "mean_q": self.learner_signed(ls::MEAN_Q),
            "policy_version": e.values[ev::POLICY_VERSION] as u64,
            "policy_lag": lag,
            "steps_per_s": steps_per_s,
            "updates_per_s": updates_per_s,
            "replay_size": self.live(Source::Replay, rs::STORED_TRANSITIONS) as u64,
            "replay_inserted": self.live(Source::Replay, rs::INSERTED_TRANSITIONS) as u64,
            "sampled_transitions": self.live(Source::Replay, rs::SAMPLED_TRANSITIONS) as u64,
            "evicted_episodes": self.live(Source::Replay, rs::EVICTED_EPISODES) as u64,
            "rejected": rejected as u64,
            "actor_restarts": self.restarts_of("actor"),
            "learner_restarts": self.restarts_of("learner"),
            "replay_restarts": self.restarts_of("replay"),
            "evaluator_restarts": self.restarts_of("evaluator"),
            "replay_restored": self.live(Source::Replay, rs::RESTORED_TRANSITIONS) as u64,
            // So far, line by line: when each replay restart lost what.
            "replay_lost_episodes": self.replay_lost.0 as u64,
            "replay_lost_transitions": self.replay_lost.1 as u64,
            "actor_env_steps": self.actor_env_steps() as u64,
            "published_episodes": self.published() as u64,
            "replay_snapshots": self.sum(Source::Replay, rs::SNAPSHOTS) as u64,
            "insert_wait_s": self.sum(Source::Replay, rs::INSERT_WAIT_S),
            "sample_wait_s": self.sum(Source::Replay, rs::SAMPLE_WAIT_S),
            "actor_blocked_s": self.sum(Source::Actor, ac::BLOCKED_S),
            "learner_wait_s": self.one(Source::Learner, ls::WAIT_S),
            "policy_latency_ms": if per_actor.is_empty() { 0.0 } else { per_actor.values().map(|m| m.values[ac::POLICY_LATENCY_MS]).sum::<f64>() / per_actor.len() as f64 },
            "batch_latency_p50_ms": self.one(Source::Learner, ls::BATCH_LATENCY_P50_MS),
            "batch_latency_p99_ms": self.one(Source::Learner, ls::BATCH_LATENCY_P99_MS),
            "final": final_,
        });
        let progress = format!(
            "epoch {:>4} | env steps {:>9} | test success {:.2} | train {} | {:>7.0} steps/s | {:>6.0} updates/s | policy lag {:.1}{}",
            e.values[ev::EPOCH] as u64,
            env_steps as u64,
            test,
            train_success
                .map(|t| format!("{t:.2}"))
                .unwrap_or_else(|| "  - ".into()),
            steps_per_s,
            updates_per_s,
            lag,
            if final_ { " | final" } else { "" }
        );
        Line {
            json: j.to_string(),
            progress,
            final_,
            point: (env_steps, test, train_success),
        }
    }

    /// Totals over the whole run, from every process's last counters.
    pub fn totals(&self, outcome: &str) -> serde_json::Value {
        let rejected_by = json!({
            "replay": self.sum(Source::Replay, rs::REJECTED),
            "learner": self.one(Source::Learner, ls::REJECTED),
            "actors": self.sum(Source::Actor, ac::REJECTED),
            "evaluator": self.one(Source::Evaluator, ev::REJECTED),
            "launcher": self.rejects.total(),
        });
        json!({
            "outcome": outcome,
            "wall_s": self.wall(),
            "env_steps": self.live(Source::Replay, rs::INSERTED_TRANSITIONS) as u64,
            "episodes": self.live(Source::Replay, rs::INSERTED_EPISODES) as u64,
            "updates": self.one(Source::Learner, ls::UPDATES) as u64,
            "sampled_transitions": self.live(Source::Replay, rs::SAMPLED_TRANSITIONS) as u64,
            "evicted_episodes": self.live(Source::Replay, rs::EVICTED_EPISODES) as u64,
            "dropped_batches": self.live(Source::Replay, rs::DROPPED_BATCHES) as u64,
            "actor_env_steps": self.actor_env_steps() as u64,
            "published_episodes": self.published() as u64,
            "replay_snapshots": self.sum(Source::Replay, rs::SNAPSHOTS) as u64,
            "replay_snapshot_failures": self.sum(Source::Replay, rs::SNAPSHOT_FAILURES) as u64,
            "replay_lost_episodes": self.replay_lost.0 as u64,
            "replay_lost_transitions": self.replay_lost.1 as u64,
            "learner_nonfinite_skipped": self.sum(Source::Learner, ls::NONFINITE_SKIPPED) as u64,
            "learner_rollbacks": self.sum(Source::Learner, ls::ROLLBACKS) as u64,
            "rejected": rejected_by.as_object().map(|o| o.values().filter_map(|v| v.as_f64()).sum::<f64>()).unwrap_or(0.0) as u64,
            "rejected_by": rejected_by,
            "actor_restarts": self.restarts_of("actor"),
            "learner_restarts": self.restarts_of("learner"),
            "replay_restarts": self.restarts_of("replay"),
            "evaluator_restarts": self.restarts_of("evaluator"),
            "epochs": self.evals.len(),
            "final_test_success": final_test_success(&self.evals),
            "final_epochs": self.evals.len().min(FINAL_EPOCHS),
            "best_test_success": self.best(),
            "first_solved": first_solved(&self.evals),
        })
    }

    fn best(&self) -> f64 {
        self.evals
            .iter()
            .map(|e| e.test_success)
            .fold(0.0, f64::max)
    }

    pub fn summary(&self) -> String {
        format!(
            "{} epochs, final test success {:.2} (mean of the last {}), best {:.2}, restarts: {}, {:.1} s",
            self.evals.len(),
            final_test_success(&self.evals).unwrap_or(0.0),
            self.evals.len().min(FINAL_EPOCHS),
            self.best(),
            if self.restarts.is_empty() {
                "none".to_string()
            } else {
                self.restarts
                    .iter()
                    .map(|(k, n)| format!("{k} {n}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            },
            self.start.elapsed().as_secs_f64()
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn evals(successes: &[f64]) -> Vec<Evaluation> {
        successes
            .iter()
            .enumerate()
            .map(|(i, &s)| Evaluation {
                epoch: i as u64 + 1,
                env_steps: 1000 * (i as u64 + 1),
                updates: 400 * (i as u64 + 1),
                wall_s: i as f64,
                test_success: s,
            })
            .collect()
    }

    #[test]
    fn only_started_processes_count_and_the_table_stays_bounded() {
        let mut cfg = RunConfig::load("bitflip15", &[]).unwrap();
        cfg.run.run_id = 7;
        let mut agg = Aggregator::new(&cfg);
        let msg = |id: u32, pid: u32| {
            let mut v = [0.0; 16];
            v[ac::ENV_STEPS] = 10.0;
            let mut m = protocol::transport::stats_msg(7, Source::Actor, id, 1, v);
            m.pid = pid;
            m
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
    fn the_watchdog_names_a_process_that_never_reported() {
        let mut cfg = RunConfig::load("bitflip15", &[]).unwrap();
        cfg.run.run_id = 7;
        cfg.run.actors = 2;
        let mut agg = Aggregator::new(&cfg);
        agg.silent_after = std::time::Duration::ZERO;
        agg.start -= std::time::Duration::from_secs(30);
        let report = |agg: &mut Aggregator, src: Source, id: u32| {
            let m = protocol::transport::stats_msg(7, src, id, 1, [1.0; 16]);
            agg.started(src, id, m.pid);
            agg.take(&m);
        };
        report(&mut agg, Source::Replay, 0);
        report(&mut agg, Source::Learner, 0);
        report(&mut agg, Source::Actor, 0);
        // Actor 1 was started with the run and has never sent a word.
        let (who, why) = agg.stalled();
        assert_eq!(who, "actor-1", "{why}");
        assert!(why.starts_with("has sent no stats for 30 s"), "{why}");
    }

    #[test]
    fn the_headline_is_the_mean_of_the_last_five_epochs_not_the_best() {
        let e = evals(&[0.1, 0.95, 0.3, 0.5, 0.7, 0.9, 1.0, 0.6]);
        let f = final_test_success(&e).unwrap();
        assert!(
            (f - (0.5 + 0.7 + 0.9 + 1.0 + 0.6) / 5.0).abs() < 1e-12,
            "{f}"
        );
        assert_eq!(first_solved(&e).unwrap().env_steps, 2000);
        // Shorter runs average what they have.
        assert_eq!(
            final_test_success(&evals(&[0.2, 0.4])),
            Some(0.30000000000000004)
        );
        assert_eq!(final_test_success(&[]), None);
        assert!(first_solved(&evals(&[0.2, 0.89])).is_none());
    }
}
