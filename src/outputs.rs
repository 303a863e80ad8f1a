//! The files a run writes for people and tools: `metrics.jsonl` (one
//! [`MetricsLine`] per epoch), `summary.json` ([`Summary`], or an actor
//! host's [`HostSummary`]), `launches.jsonl` ([`LaunchRecord`]) and a soak's
//! report ([`SoakReport`]). Each is defined here once; the launcher writes
//! them and every reader (resume, sweep, compare, soak, the tests) reads them
//! back through these types. Fields added over time default when absent, so
//! the files of earlier versions committed under docs/results still read.

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Deserializer, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// How a launch ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    Finished,
    Interrupted,
    Failed,
}

/// One evaluation, as the headline figures need it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Evaluation {
    pub epoch: u64,
    pub env_steps: u64,
    #[serde(default)]
    pub updates: u64,
    #[serde(default)]
    pub wall_s: f64,
    pub test_success: f64,
}

/// Restarts so far, by the kind of process (`RESTART_KINDS`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default)]
pub struct Restarts {
    pub actor_restarts: u64,
    pub learner_restarts: u64,
    pub replay_restarts: u64,
    pub evaluator_restarts: u64,
    pub link_restarts: u64,
}

/// The kinds of process a run restarts, as `Restarts` names them.
pub const RESTART_KINDS: [&str; 5] = ["actor", "learner", "replay", "evaluator", "link"];

impl Restarts {
    /// The counter of one kind in `RESTART_KINDS` (None for any other).
    fn slot(&mut self, kind: &str) -> Option<&mut u64> {
        match kind {
            "actor" => Some(&mut self.actor_restarts),
            "learner" => Some(&mut self.learner_restarts),
            "replay" => Some(&mut self.replay_restarts),
            "evaluator" => Some(&mut self.evaluator_restarts),
            "link" => Some(&mut self.link_restarts),
            _ => None,
        }
    }

    /// The count of one kind in `RESTART_KINDS` (0 for any other).
    pub fn get(&self, kind: &str) -> u64 {
        let mut copy = *self;
        copy.slot(kind).map_or(0, |n| *n)
    }

    /// One more restart of `kind`.
    pub fn count(&mut self, kind: &str) {
        if let Some(n) = self.slot(kind) {
            *n += 1;
        }
    }

    pub fn total(&self) -> u64 {
        RESTART_KINDS.iter().map(|k| self.get(k)).sum()
    }
}

/// What the actors on other hosts did, in a run that has some.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct RemoteFigures {
    pub remote_actors: usize,
    pub remote_published_episodes: u64,
    pub remote_episodes_per_s: f64,
    pub remote_policy_lag: f64,
    pub remote_policy_latency_p50_ms: f64,
    pub remote_policy_latency_p99_ms: f64,
    pub remote_resent_episodes: u64,
    pub remote_unacked_episodes: u64,
}

/// A struct of figures that add up field by field (a resumed run's go on
/// from the last line of the launches before).
macro_rules! summed {
    ($(#[$meta:meta])* $name:ident { $($(#[$fmeta:meta])* $field:ident: $ty:ty,)* }) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
        #[serde(default)]
        pub struct $name {
            $($(#[$fmeta])* pub $field: $ty,)*
        }

        impl $name {
            pub fn plus(self, o: Self) -> Self {
                Self { $($field: self.$field + o.$field),* }
            }

            /// What was added since `earlier` (never below 0).
            pub fn since(self, earlier: Self) -> Self {
                Self { $($field: if self.$field > earlier.$field {
                    self.$field - earlier.$field
                } else {
                    Default::default()
                }),* }
            }
        }
    };
}

summed! {
    /// CPU time and context switches of one kind of process, over every
    /// process of that kind the launcher started (read from `/proc`, so a
    /// process that died counts up to its last reading).
    CpuTime {
        cpu_s: f64,
        voluntary_switches: u64,
        involuntary_switches: u64,
    }
}

/// CPU time per kind of process.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ProcessCpu {
    pub launcher: CpuTime,
    pub replay: CpuTime,
    pub learner: CpuTime,
    pub actors: CpuTime,
    pub evaluator: CpuTime,
}

impl ProcessCpu {
    /// The kinds, named as a table shows them.
    pub fn kinds(&self) -> [(&'static str, CpuTime); 5] {
        [
            ("learner", self.learner),
            ("actors", self.actors),
            ("replay", self.replay),
            ("evaluator", self.evaluator),
            ("launcher", self.launcher),
        ]
    }

    fn map(self, o: Self, f: impl Fn(CpuTime, CpuTime) -> CpuTime) -> Self {
        ProcessCpu {
            launcher: f(self.launcher, o.launcher),
            replay: f(self.replay, o.replay),
            learner: f(self.learner, o.learner),
            actors: f(self.actors, o.actors),
            evaluator: f(self.evaluator, o.evaluator),
        }
    }
}

summed! {
    /// Wall seconds of the learner's loop per activity (its own timers),
    /// over its processes; inside updates, the thread-seconds of backward
    /// passes and Adam steps (networks step side by side, so these two
    /// add up over the threads).
    LearnerTime {
        wait_s: f64,
        check_s: f64,
        update_s: f64,
        backward_thread_s: f64,
        adam_thread_s: f64,
        polyak_s: f64,
        publish_s: f64,
        checkpoint_s: f64,
    }
}

summed! {
    /// Wall seconds of the replay's loop per activity (its own timers).
    ReplayTime {
        receive_s: f64,
        insert_s: f64,
        normalizer_s: f64,
        sample_s: f64,
        snapshot_s: f64,
        idle_s: f64,
    }
}

/// Where a run's time went so far (`hindsight profile`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Profile {
    pub cpu: ProcessCpu,
    pub learner: LearnerTime,
    pub replay: ReplayTime,
}

impl Profile {
    pub fn plus(self, o: Self) -> Self {
        Profile {
            cpu: self.cpu.map(o.cpu, CpuTime::plus),
            learner: self.learner.plus(o.learner),
            replay: self.replay.plus(o.replay),
        }
    }

    pub fn since(self, earlier: Self) -> Self {
        Profile {
            cpu: self.cpu.map(earlier.cpu, CpuTime::since),
            learner: self.learner.since(earlier.learner),
            replay: self.replay.since(earlier.replay),
        }
    }
}

/// One line of `metrics.jsonl`: an epoch's evaluation and the run's
/// counters at that moment. Only the evaluation's epoch, env steps and test
/// success are required (the reference's curves carry little more).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MetricsLine {
    pub epoch: u64,
    pub env_steps: u64,
    #[serde(default)]
    pub episodes: u64,
    #[serde(default)]
    pub updates: u64,
    #[serde(default)]
    pub wall_s: f64,
    pub test_success: f64,
    /// None when no actor finished an episode since the line before.
    #[serde(default)]
    pub train_success: Option<f64>,
    /// The learner's losses and mean Q (null in the file when not finite).
    #[serde(default, deserialize_with = "nan_if_null")]
    pub loss: f64,
    #[serde(default, deserialize_with = "nan_if_null")]
    pub actor_loss: f64,
    #[serde(default, deserialize_with = "nan_if_null")]
    pub mean_q: f64,
    #[serde(default)]
    pub policy_version: u64,
    #[serde(default)]
    pub policy_lag: f64,
    #[serde(default)]
    pub steps_per_s: f64,
    #[serde(default)]
    pub updates_per_s: f64,
    #[serde(default)]
    pub replay_size: u64,
    #[serde(default)]
    pub replay_inserted: u64,
    #[serde(default)]
    pub sampled_transitions: u64,
    #[serde(default)]
    pub evicted_episodes: u64,
    /// Messages refused anywhere in the run so far.
    #[serde(default)]
    pub rejected: u64,
    #[serde(default)]
    pub replay_restored: u64,
    /// So far, line by line: what replay restarts lost.
    #[serde(default)]
    pub replay_lost_episodes: u64,
    #[serde(default)]
    pub replay_lost_transitions: u64,
    #[serde(default)]
    pub actor_env_steps: u64,
    #[serde(default)]
    pub published_episodes: u64,
    #[serde(default)]
    pub replay_snapshots: u64,
    #[serde(default)]
    pub replay_out_of_order_episodes: u64,
    #[serde(default)]
    pub insert_wait_s: f64,
    #[serde(default)]
    pub sample_wait_s: f64,
    #[serde(default)]
    pub actor_blocked_s: f64,
    #[serde(default)]
    pub learner_wait_s: f64,
    #[serde(default)]
    pub policy_latency_ms: f64,
    #[serde(default)]
    pub policy_latency_p50_ms: f64,
    #[serde(default)]
    pub policy_latency_p99_ms: f64,
    #[serde(default)]
    pub batch_latency_p50_ms: f64,
    #[serde(default)]
    pub batch_latency_p99_ms: f64,
    /// The evaluation of the final policy, after the budget was reached.
    #[serde(default, rename = "final")]
    pub is_final: bool,
    #[serde(flatten)]
    pub restarts: Restarts,
    #[serde(flatten, default, skip_serializing_if = "Option::is_none")]
    pub remote: Option<RemoteFigures>,
    /// Where the run's time went so far; absent from lines of versions
    /// before it was measured.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub profile: Option<Profile>,
}

impl MetricsLine {
    pub fn evaluation(&self) -> Evaluation {
        Evaluation {
            epoch: self.epoch,
            env_steps: self.env_steps,
            updates: self.updates,
            wall_s: self.wall_s,
            test_success: self.test_success,
        }
    }

    /// The line checked as a reader must: a success rate in [0, 1].
    pub fn parse(text: &str) -> Result<Self> {
        let line: MetricsLine = serde_json::from_str(text)?;
        if !(0.0..=1.0).contains(&line.test_success) {
            bail!("test_success {} is not in [0, 1]", line.test_success);
        }
        if let Some(t) = line.train_success.filter(|t| !(0.0..=1.0).contains(t)) {
            bail!("train_success {t} is not in [0, 1]");
        }
        Ok(line)
    }
}

/// Every line of a `metrics.jsonl` (or any file of such lines), in file
/// order, each checked; the first that is not one is refused by number.
pub fn read_metrics(path: &Path) -> Result<Vec<MetricsLine>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            MetricsLine::parse(l)
                .with_context(|| format!("line {} of {} is no metrics line", i + 1, path.display()))
        })
        .collect()
}

/// Messages refused over a run, by who refused them.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default)]
pub struct RejectedBy {
    #[serde(deserialize_with = "count")]
    pub replay: u64,
    #[serde(deserialize_with = "count")]
    pub learner: u64,
    #[serde(deserialize_with = "count")]
    pub actors: u64,
    #[serde(deserialize_with = "count")]
    pub evaluator: u64,
    #[serde(deserialize_with = "count")]
    pub launcher: u64,
}

impl RejectedBy {
    pub fn total(&self) -> u64 {
        self.replay + self.learner + self.actors + self.evaluator + self.launcher
    }
}

/// A run's `summary.json`: how it ended and its totals, from every
/// process's last counters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub outcome: Outcome,
    #[serde(default)]
    pub wall_s: f64,
    /// Transitions the replay took in.
    #[serde(default)]
    pub env_steps: u64,
    #[serde(default)]
    pub episodes: u64,
    #[serde(default)]
    pub updates: u64,
    #[serde(default)]
    pub sampled_transitions: u64,
    #[serde(default)]
    pub evicted_episodes: u64,
    #[serde(default)]
    pub dropped_batches: u64,
    /// Env steps the actors took (some may not have reached the replay).
    #[serde(default)]
    pub actor_env_steps: u64,
    #[serde(default)]
    pub published_episodes: u64,
    #[serde(default)]
    pub replay_snapshots: u64,
    #[serde(default)]
    pub replay_snapshot_failures: u64,
    #[serde(default)]
    pub replay_lost_episodes: u64,
    #[serde(default)]
    pub replay_lost_transitions: u64,
    #[serde(default)]
    pub learner_nonfinite_skipped: u64,
    #[serde(default)]
    pub learner_rollbacks: u64,
    #[serde(default)]
    pub rejected: u64,
    #[serde(default)]
    pub rejected_by: RejectedBy,
    #[serde(default)]
    pub epochs: usize,
    /// The mean of the last `final_epochs` epochs' test success.
    #[serde(default)]
    pub final_test_success: Option<f64>,
    #[serde(default)]
    pub final_epochs: usize,
    #[serde(default)]
    pub best_test_success: f64,
    /// The first epoch closing a window whose mean reached the solved mark.
    #[serde(default, alias = "first_solved")]
    pub solved_at: Option<Evaluation>,
    /// Times the final policy was sent again to actors on other hosts.
    #[serde(default)]
    pub final_policy_resent: u64,
    #[serde(flatten)]
    pub restarts: Restarts,
}

/// An actor host's `summary.json` (`hindsight join`): its share of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HostSummary {
    pub outcome: Outcome,
    pub run_id: u64,
    /// The ids of the actors it ran: `[first, end)`.
    pub actors: [u32; 2],
    pub env_steps: u64,
    pub episodes: u64,
    pub published_episodes: u64,
    pub resent_episodes: u64,
    pub unacked_episodes: u64,
    pub rejected: u64,
    pub restarts: u32,
}

/// Reads a JSON file of type `T` (a summary, a report), named in any error.
pub fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{} is damaged", path.display()))
}

/// Writes `value` as pretty JSON, atomically (a reader never sees half).
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    protocol::tensorfile::write_atomic(
        path,
        (serde_json::to_string_pretty(value)? + "\n").as_bytes(),
    )
    .with_context(|| format!("cannot write {}", path.display()))
}

/// One line of `launches.jsonl`: a launch of the run, and where it went on
/// from (none for the first).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct LaunchRecord {
    pub launch: u32,
    pub unix_s: u64,
    pub from_epoch: Option<u64>,
    pub from_env_steps: Option<u64>,
}

/// A process's peak resident memory over a soak, in MiB.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PeakRss {
    pub first_quarter: f64,
    pub last_quarter: f64,
    pub all: f64,
}

/// `hindsight soak`'s report: a run under repeated kills, and what it lost.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SoakReport {
    pub preset: String,
    pub overrides: Vec<String>,
    pub soak_s: f64,
    pub wall_s: f64,
    pub kill_every_s: f64,
    pub launcher_exit: Option<i32>,
    /// None when the launcher wrote no summary.
    pub outcome: Option<Outcome>,
    /// Kills by role.
    pub kills: BTreeMap<String, u64>,
    pub restarts: Restarts,
    pub rejected: u64,
    pub env_steps: u64,
    pub actor_env_steps: u64,
    pub published_episodes: u64,
    pub stored_episodes: u64,
    /// Episodes the dead replays held beyond their snapshots; an actor
    /// killed mid-episode loses that episode too (not counted here).
    pub lost_episodes: u64,
    pub lost_transitions: u64,
    pub replay_snapshots: u64,
    pub final_test_success: Option<f64>,
    /// By role.
    pub peak_rss_mib: BTreeMap<String, PeakRss>,
}

/// Each file's records display as they are written: one JSON object.
macro_rules! display_as_json {
    ($($t:ty),*) => {$(
        impl std::fmt::Display for $t {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                let text = serde_json::to_string(self).map_err(|_| std::fmt::Error)?;
                f.write_str(&text)
            }
        }
    )*};
}

display_as_json!(MetricsLine, Summary, HostSummary, LaunchRecord, SoakReport);

/// A float written as null where it was not finite (serde_json's way).
fn nan_if_null<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// A count, which files of earlier versions wrote as a float (`3.0`).
fn count<'de, D: Deserializer<'de>>(d: D) -> Result<u64, D::Error> {
    let v = f64::deserialize(d)?;
    if v >= 0.0 && v.fract() == 0.0 && v <= u64::MAX as f64 {
        Ok(v as u64)
    } else {
        Err(serde::de::Error::custom(format!("{v} is not a count")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every metrics line and summary committed under docs/results, of
    /// every version the launcher has written, reads through these types.
    #[test]
    fn every_committed_metrics_line_and_summary_reads() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/results");
        let (mut lines, mut summaries) = (0, 0);
        let mut stack = vec![root];
        while let Some(dir) = stack.pop() {
            for entry in std::fs::read_dir(&dir).unwrap().flatten() {
                let p = entry.path();
                let name = p.file_name().unwrap().to_string_lossy().to_string();
                if p.is_dir() {
                    stack.push(p);
                } else if name == "metrics.jsonl" {
                    lines += read_metrics(&p).unwrap().len();
                } else if name == "summary.json" {
                    read_json::<Summary>(&p).unwrap();
                    summaries += 1;
                }
            }
        }
        assert!(
            lines > 1000 && summaries > 10,
            "{lines} lines, {summaries} summaries"
        );
    }

    #[test]
    fn profiles_add_up_across_launches_and_a_difference_never_goes_below_zero() {
        let a = Profile {
            cpu: ProcessCpu {
                learner: CpuTime {
                    cpu_s: 2.0,
                    voluntary_switches: 5,
                    involuntary_switches: 1,
                },
                ..ProcessCpu::default()
            },
            learner: LearnerTime {
                update_s: 1.5,
                ..LearnerTime::default()
            },
            replay: ReplayTime {
                idle_s: 0.25,
                ..ReplayTime::default()
            },
        };
        let b = a.plus(a);
        assert_eq!(b.cpu.learner.voluntary_switches, 10);
        assert_eq!(b.learner.update_s, 3.0);
        assert_eq!(b.since(a), a);
        assert_eq!(a.since(b), Profile::default());
        let line = MetricsLine {
            test_success: 0.5,
            profile: Some(b),
            ..MetricsLine::default()
        };
        let text = serde_json::to_string(&line).unwrap();
        assert_eq!(MetricsLine::parse(&text).unwrap(), line);
        let old = MetricsLine::parse(r#"{"epoch":1,"env_steps":5,"test_success":0.5}"#).unwrap();
        assert_eq!(old.profile, None, "a line from before the profile");
    }

    #[test]
    fn a_line_round_trips_with_and_without_remote_figures() {
        let mut line = MetricsLine {
            epoch: 3,
            env_steps: 15_000,
            test_success: 0.5,
            train_success: Some(0.25),
            is_final: true,
            restarts: Restarts {
                actor_restarts: 2,
                ..Restarts::default()
            },
            ..MetricsLine::default()
        };
        for remote in [
            None,
            Some(RemoteFigures {
                remote_actors: 2,
                ..Default::default()
            }),
        ] {
            line.remote = remote;
            let text = serde_json::to_string(&line).unwrap();
            assert!(text.contains("\"final\":true") && text.contains("\"actor_restarts\":2"));
            assert_eq!(text.contains("remote_actors"), remote.is_some(), "{text}");
            assert_eq!(MetricsLine::parse(&text).unwrap(), line);
        }
    }

    #[test]
    fn a_line_without_its_evaluation_or_with_a_rate_past_one_is_refused() {
        for bad in [
            r#"{"epoch": 1, "env_steps": 5}"#,
            r#"{"env_steps": 5, "test_success": 0.5}"#,
            r#"{"epoch": 1, "env_steps": 5, "test_success": 1.5}"#,
            r#"{"epoch": 1, "env_steps": 5, "test_success": 0.5, "train_success": -1}"#,
            r#"{"epoch": -1, "env_steps": 5, "test_success": 0.5}"#,
        ] {
            assert!(MetricsLine::parse(bad).is_err(), "{bad}");
        }
        let l = MetricsLine::parse(
            r#"{"epoch": 1, "env_steps": 5, "test_success": 0.5, "loss": null}"#,
        )
        .unwrap();
        assert!(l.loss.is_nan());
    }

    #[test]
    fn an_outcome_is_written_as_a_word_and_only_those_words_read() {
        assert_eq!(
            serde_json::to_string(&Outcome::Interrupted).unwrap(),
            "\"interrupted\""
        );
        assert!(serde_json::from_str::<Outcome>("\"Finished\"").is_err());
        let s: Summary = serde_json::from_str(
            r#"{"outcome": "finished", "rejected_by": {"replay": 2.0, "launcher": 1}}"#,
        )
        .unwrap();
        assert_eq!(s.rejected_by.total(), 3);
        assert!(
            serde_json::from_str::<Summary>(
                r#"{"outcome": "finished", "rejected_by": {"replay": 0.5}}"#
            )
            .is_err()
        );
    }
}
