//! Stats messages: every process reports its counters as one fixed-size
//! message of `f64` slots. Each source's counters are a typed struct,
//! written once here with their order, their names and what values are
//! plausible; senders build the struct and receivers decode it, so no
//! process reads a slot by index.

use crate::PROTOCOL_VERSION;
use iceoryx2::prelude::ZeroCopySend;

/// At most 32: `Default` (which `StatsMsg` derives) exists for arrays up to 32.
pub const STATS_VALUES: usize = 32;

/// Largest magnitude any stats value may have: counters of a run stay far
/// below it (budgets are capped at 1e12 env steps), and so do losses.
pub const STATS_BOUND: f64 = 1e15;

/// Who sent a stats message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum Source {
    Replay = 1,
    Learner = 2,
    Actor = 3,
    Evaluator = 4,
}

impl Source {
    pub fn from_u32(v: u32) -> Option<Self> {
        match v {
            1 => Some(Self::Replay),
            2 => Some(Self::Learner),
            3 => Some(Self::Actor),
            4 => Some(Self::Evaluator),
            _ => None,
        }
    }

    /// Whether `values` are ones a process of this kind could report.
    pub fn plausible(self, values: &[f64; STATS_VALUES]) -> bool {
        match self {
            Source::Replay => ReplayStats::plausible(values),
            Source::Learner => LearnerStats::plausible(values),
            Source::Actor => ActorStats::plausible(values),
            Source::Evaluator => EvalStats::plausible(values),
        }
    }
}

/// Periodic counters from one process, in the slot order of the struct
/// its `source` names (see [`Stats`]).
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[repr(C)]
pub struct StatsMsg {
    pub protocol_version: u32,
    pub source: u32,
    pub run_id: u64,
    pub source_id: u32,
    pub pid: u32,
    pub seq: u64,
    pub values: [f64; STATS_VALUES],
    /// Tag under the sender's own key ([`crate::auth`]); 0 from a piece
    /// started by hand.
    pub tag: crate::auth::Tag,
}

impl crate::auth::Tagged for StatsMsg {
    fn tag_mut(&mut self) -> &mut crate::auth::Tag {
        &mut self.tag
    }
}

/// A value a stats slot carries, and which slot values can be one.
pub trait StatValue: Copy {
    fn to_slot(self) -> f64;
    fn from_slot(v: f64) -> Self;
    fn plausible(v: f64) -> bool;
}

/// A count: whole and not negative.
impl StatValue for u64 {
    fn to_slot(self) -> f64 {
        self as f64
    }
    fn from_slot(v: f64) -> Self {
        v as u64
    }
    fn plausible(v: f64) -> bool {
        v >= 0.0 && v.fract() == 0.0
    }
}

/// A duration, latency or loss: not negative.
impl StatValue for f64 {
    fn to_slot(self) -> f64 {
        self
    }
    fn from_slot(v: f64) -> Self {
        v
    }
    fn plausible(v: f64) -> bool {
        v >= 0.0
    }
}

impl StatValue for bool {
    fn to_slot(self) -> f64 {
        self as u8 as f64
    }
    fn from_slot(v: f64) -> Self {
        v > 0.0
    }
    fn plausible(v: f64) -> bool {
        v == 0.0 || v == 1.0
    }
}

/// A value that may be negative (Q values, the DDPG actor's loss).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Signed(pub f64);

impl StatValue for Signed {
    fn to_slot(self) -> f64 {
        self.0
    }
    fn from_slot(v: f64) -> Self {
        Signed(v)
    }
    fn plausible(_: f64) -> bool {
        true
    }
}

/// A share in [0, 1].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Fraction(pub f64);

impl StatValue for Fraction {
    fn to_slot(self) -> f64 {
        self.0
    }
    fn from_slot(v: f64) -> Self {
        Fraction(v)
    }
    fn plausible(v: f64) -> bool {
        (0.0..=1.0).contains(&v)
    }
}

/// One source's counters: the struct is the message's layout.
pub trait Stats: Sized + Default {
    const SOURCE: Source;
    /// The fields' names, in slot order.
    const NAMES: &'static [&'static str];
    fn encode(&self) -> [f64; STATS_VALUES];
    /// Any slot values decode; [`validate_stats`](crate::validate_stats)
    /// decides first whether they are plausible.
    fn decode(values: &[f64; STATS_VALUES]) -> Self;
    /// Every field's slot holds a value it can have; unused slots are 0.
    fn plausible(values: &[f64; STATS_VALUES]) -> bool;

    /// The slot of field `name`, for tests that forge messages.
    fn slot(name: &str) -> Option<usize> {
        Self::NAMES.iter().position(|n| *n == name)
    }

    /// This process's message with these counters.
    /// Tagged with this process's stats key, where it holds one.
    fn message(&self, run_id: u64, source_id: u32, seq: u64) -> StatsMsg {
        let mut m = StatsMsg {
            protocol_version: PROTOCOL_VERSION,
            source: Self::SOURCE as u32,
            run_id,
            source_id,
            pid: std::process::id(),
            seq,
            values: self.encode(),
            tag: [0; 2],
        };
        if let Some(key) = &crate::auth::keys().stats {
            crate::auth::tag(&mut m, &[], key);
        }
        m
    }
}

macro_rules! stats {
    ($(#[$meta:meta])* $name:ident from $source:ident {
        $($(#[$fmeta:meta])* $field:ident: $ty:ty,)*
    }) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, Default, PartialEq)]
        pub struct $name {
            $($(#[$fmeta])* pub $field: $ty,)*
        }

        impl Stats for $name {
            const SOURCE: Source = Source::$source;
            const NAMES: &'static [&'static str] = &[$(stringify!($field)),*];

            fn encode(&self) -> [f64; STATS_VALUES] {
                let mut values = [0.0; STATS_VALUES];
                let mut slots = values.iter_mut();
                $(if let Some(s) = slots.next() {
                    *s = StatValue::to_slot(self.$field);
                })*
                values
            }

            fn decode(values: &[f64; STATS_VALUES]) -> Self {
                let mut slots = values.iter().copied();
                $(let $field = StatValue::from_slot(slots.next().unwrap_or(0.0));)*
                Self { $($field),* }
            }

            fn plausible(values: &[f64; STATS_VALUES]) -> bool {
                let mut slots = values.iter().copied();
                $(slots.next().is_some_and(<$ty as StatValue>::plausible) &&)*
                    slots.all(|v| v == 0.0)
            }
        }

        const _: () = assert!(<$name as Stats>::NAMES.len() <= STATS_VALUES);
    };
}

stats! {
    /// The replay service's counters.
    ReplayStats from Replay {
        inserted_transitions: u64,
        inserted_episodes: u64,
        stored_transitions: u64,
        evicted_episodes: u64,
        sampled_transitions: u64,
        batches_served: u64,
        rejected: u64,
        /// Episodes taken from the inboxes and waiting to be inserted.
        queue_depth: u64,
        /// Seconds an episode waited because inserts were ahead of the ratio.
        insert_wait_s: f64,
        /// Seconds a batch request waited because samples were ahead of the ratio.
        sample_wait_s: f64,
        pending_requests: u64,
        dropped_batches: u64,
        /// Snapshots of the store written to the run folder, and failed.
        snapshots: u64,
        snapshot_failures: u64,
        /// Transitions this replay found in its snapshot when it started.
        restored_transitions: u64,
        /// Episodes dropped for their place in their actor's sequence: a
        /// copy of one already taken (its acknowledgement was lost or
        /// late), or one ahead of a missing one (both are sent again).
        out_of_order_episodes: u64,
        /// Seconds of the replay's own loop in each of its activities, so
        /// far in this process (`hindsight profile`): taking episodes from
        /// the inboxes and checking them, inserting them into the store,
        /// updating the normaliser, sampling batches (goals relabelled and
        /// rewards recomputed row by row as they are drawn, then the batch
        /// tagged and sent), encoding snapshots, and waiting with nothing
        /// to do.
        receive_s: f64,
        insert_s: f64,
        normalizer_s: f64,
        sample_s: f64,
        snapshot_s: f64,
        idle_s: f64,
    }
}

stats! {
    /// The learner's counters.
    LearnerStats from Learner {
        updates: u64,
        policy_version: u64,
        loss: f64,
        mean_q: Signed,
        env_steps: u64,
        rejected: u64,
        wait_s: f64,
        batch_latency_p50_ms: f64,
        batch_latency_p99_ms: f64,
        /// DDPG actor loss (0 for DQN).
        actor_loss: Signed,
        /// Updates skipped for a non-finite loss, and rollbacks to the last
        /// good state after several in a row or non-finite weights.
        nonfinite_skipped: u64,
        rollbacks: u64,
        /// Seconds of the learner's own loop in each of its activities so
        /// far in this process (`hindsight profile`), besides `wait_s`:
        /// checking batches, updates (forward, backward and Adam), Polyak
        /// steps, publishing snapshots, writing its state and kept policies.
        check_s: f64,
        update_s: f64,
        polyak_s: f64,
        publish_s: f64,
        checkpoint_s: f64,
        /// Inside updates, seconds the threads spent in backward passes and
        /// in Adam steps, summed over the threads (networks are stepped
        /// side by side, so these can exceed `update_s`).
        backward_thread_s: f64,
        adam_thread_s: f64,
    }
}

stats! {
    /// A training actor's counters.
    ActorStats from Actor {
        env_steps: u64,
        episodes: u64,
        successes: u64,
        policy_version: u64,
        rejected: u64,
        /// Seconds spent waiting for replay to accept an episode (backpressure).
        blocked_s: f64,
        published: u64,
        /// Learner send to actor load of the newest snapshot, milliseconds.
        policy_latency_ms: f64,
        /// The same over the actor's last 1,000 snapshots: median and 99th percentile.
        policy_latency_p50_ms: f64,
        policy_latency_p99_ms: f64,
        /// Behind a link: episodes sent again for want of an
        /// acknowledgement, and sent ones not acknowledged yet.
        resent: u64,
        unacked: u64,
    }
}

stats! {
    /// The evaluator's report of one epoch.
    EvalStats from Evaluator {
        epoch: u64,
        env_steps: u64,
        success_rate: Fraction,
        policy_version: u64,
        episodes: u64,
        is_final: bool,
        rejected: u64,
        updates: u64,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_round_trip_through_their_slots() {
        let l = LearnerStats {
            updates: 12,
            mean_q: Signed(-3.5),
            actor_loss: Signed(2.0),
            batch_latency_p99_ms: 4.25,
            rollbacks: 1,
            ..Default::default()
        };
        let m = l.message(7, 0, 3);
        assert_eq!(m.source, Source::Learner as u32);
        assert_eq!(m.pid, std::process::id());
        assert!(LearnerStats::plausible(&m.values));
        assert_eq!(LearnerStats::decode(&m.values), l);
        assert_eq!(LearnerStats::slot("mean_q"), Some(3));
        let e = EvalStats {
            is_final: true,
            success_rate: Fraction(0.5),
            ..Default::default()
        };
        assert_eq!(EvalStats::decode(&e.encode()), e);
    }

    #[test]
    fn each_field_takes_only_the_values_its_kind_can_have() {
        let with = |name: &str, v: f64| {
            let mut values = [0.0; STATS_VALUES];
            values[ActorStats::slot(name).unwrap_or(STATS_VALUES - 1)] = v;
            ActorStats::plausible(&values)
        };
        assert!(with("env_steps", 3e6));
        assert!(!with("env_steps", -1.0));
        assert!(!with("env_steps", 0.5), "a count is whole");
        assert!(with("blocked_s", 0.5));
        assert!(!with("no such field", 1.0), "unused slots stay 0");
        let mut v = [0.0; STATS_VALUES];
        v[2] = 1.5;
        assert!(!EvalStats::plausible(&v), "a success rate above 1");
        v[2] = 0.5;
        v[5] = 0.5;
        assert!(!EvalStats::plausible(&v), "final is 0 or 1");
        let mut v = [0.0; STATS_VALUES];
        v[LearnerStats::slot("mean_q").unwrap_or(0)] = -12.5;
        assert!(LearnerStats::plausible(&v));
        v[LearnerStats::slot("loss").unwrap_or(0)] = -1.0;
        assert!(!LearnerStats::plausible(&v));
    }
}
