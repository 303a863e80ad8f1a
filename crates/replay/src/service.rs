//! The replay process: takes episodes from actors, answers the learner's
//! batch requests as the rate limiter allows, publishes its counters.
//!
//! [`Replay`] holds the service's state; one turn of its loop is a row of
//! named steps: take episodes, take requests, serve batches, publish
//! stats, snapshot.

use crate::snapshot::{self, Counters, Snapshotter};
use crate::{Normalizer, RateLimiter, Relabel, Store, store::Episode};
use anyhow::Result;
use protocol::transport::{self, Delivery, Domain, Listener, Notifier, Publisher, Subscriber};
use protocol::transport::{SlicePublisher, SliceSubscriber};
use protocol::{
    BatchHeader, BatchOut, BatchRequest, Dims, EpisodeHeader, RejectCounter, ReplayStats,
    RunConfig, Stats, StatsMsg,
};
use rand::{SeedableRng, rngs::SmallRng};
use std::collections::VecDeque;
use std::path::Path;
use std::time::{Duration, Instant};

/// Batch requests replay keeps waiting at most: a learner keeps
/// `learner.prefetch` (at most 8) in flight, a restarted one a few more.
const MAX_PENDING: usize = 64;

/// The longest the replay waits for a wake-up with nothing to do.
const IDLE_WAIT: Duration = Duration::from_millis(5);

/// How far from the newest episode id taken from an inbox a resent copy
/// or one ahead of a missing one can be: an actor keeps far fewer than
/// this unacknowledged. Further off is a restarted actor (ids start from
/// the clock in nanoseconds).
const ORDER_WINDOW: u64 = 1 << 16;

/// How often the replay tells an actor whose episodes it holds back (for
/// the rate limiter) that it has them, so that it does not send them again.
const KEEPALIVE_ACK: Duration = Duration::from_millis(500);

/// Where an episode stands among those taken from its inbox before, by
/// its id (an actor's ids rise by one per episode, and start anew far
/// from the last ones when it restarts).
#[derive(Debug, PartialEq, Eq)]
enum Order {
    /// The one after the newest taken, the first, or a restarted actor's.
    Next,
    /// At or below the newest taken: a copy sent again.
    Copy,
    /// Beyond the next: one before it went missing (on a link that went
    /// down, say). Taking it would acknowledge the missing one too; its
    /// actor sends both again, in order.
    Ahead,
}

fn order(newest_taken: Option<u64>, id: u64) -> Order {
    match newest_taken {
        Some(n) if id <= n && n - id < ORDER_WINDOW => Order::Copy,
        Some(n) if id > n.saturating_add(1) && id - n < ORDER_WINDOW => Order::Ahead,
        _ => Order::Next,
    }
}

/// Wall seconds of the replay's loop per activity (`ReplayStats`).
#[derive(Default)]
struct Spent {
    receive: Duration,
    insert: Duration,
    normalizer: Duration,
    sample: Duration,
    snapshot: Duration,
    idle: Duration,
}

struct Pending {
    req: BatchRequest,
    since: Instant,
}

/// The replay's ports in its run's domain.
struct Ports {
    /// One inbox per training actor.
    episodes: Vec<SliceSubscriber<EpisodeHeader>>,
    requests: Subscriber<BatchRequest>,
    batches: SlicePublisher<BatchHeader>,
    stats: Publisher<StatsMsg>,
    acks: Publisher<protocol::InboxAck>,
    wake: Listener,
    wake_learner: Notifier,
    wake_actors: Notifier,
}

impl Ports {
    fn open(domain: &Domain, cfg: &RunConfig, dims: &Dims) -> Result<Self> {
        let inbox = cfg.replay.inbox_episodes;
        Ok(Ports {
            episodes: (0..cfg.run.actors as u32)
                .map(|a| domain.episode_subscriber(a, inbox))
                .collect::<Result<Vec<_>>>()?,
            requests: domain.request_subscriber()?,
            batches: domain
                .batch_publisher(protocol::batch_len(dims, cfg.learner.batch_size.max(1)))?,
            stats: domain.stats_publisher()?,
            acks: domain.ack_publisher()?,
            wake: domain.listener(transport::REPLAY_WAKE)?,
            wake_learner: domain.notifier(transport::LEARNER_WAKE)?,
            wake_actors: domain.notifier(transport::ACTOR_WAKE)?,
        })
    }
}

/// What the replay holds and counts.
struct Replay<'a> {
    cfg: &'a RunConfig,
    spec: protocol::config::EnvSpec,
    dims: Dims,
    ports: Ports,
    store: Store,
    limiter: RateLimiter,
    norm: Normalizer,
    relabel: Relabel,
    rng: SmallRng,
    rejects: RejectCounter,
    /// Episodes taken from each actor's inbox, waiting for the limiter.
    local: Vec<VecDeque<(Episode, Instant)>>,
    /// Per inbox, the newest episode id taken from it (see `InboxAck`),
    /// and when it was last acknowledged.
    newest_taken: Vec<Option<u64>>,
    acked_at: Vec<Instant>,
    out_of_order: u64,
    next_inbox: usize,
    pending: VecDeque<Pending>,
    counters: Counters,
    restored_transitions: u64,
    snapshots: Option<Snapshotter>,
    insert_wait: Duration,
    sample_wait: Duration,
    spent: Spent,
    last_stats: Instant,
    stats_seq: u64,
    /// Last: fields drop in order, and the domain's node must outlive
    /// its ports (leaving the domain counts who is still in it).
    domain: Domain,
}

/// Serves the run until it stops; with `snapshot_dir`, snapshots the store
/// there every `replay.snapshot_every_s` (and on the way out), and starts
/// from the snapshot it finds there.
pub fn run(cfg: &RunConfig, snapshot_dir: Option<&Path>) -> Result<()> {
    let mut replay = Replay::start(cfg, snapshot_dir)?;
    let mut running = true;
    while running {
        running = replay.domain.keep_running();
        let mut progressed = replay.take_episodes();
        replay.keep_acks_alive();
        replay.take_requests();
        progressed |= replay.serve()?;
        // Also once more on the way out, so that the run's totals are exact.
        replay.publish_stats(!running);
        let t = Instant::now();
        replay.snapshot(running)?;
        replay.spent.snapshot += t.elapsed();
        if !progressed && running {
            // Not long: an episode that came over a link may arrive after
            // the wake-up its actor sent for it.
            let t = Instant::now();
            transport::wait_for(&replay.ports.wake, IDLE_WAIT);
            replay.spent.idle += t.elapsed();
        }
    }
    tracing::info!(
        inserted = replay.store.inserted_transitions(),
        episodes = replay.store.inserted_episodes,
        sampled = replay.counters.sampled,
        rejected = replay.rejects.total(),
        "replay stopping"
    );
    Ok(())
}

impl<'a> Replay<'a> {
    fn start(cfg: &'a RunConfig, snapshot_dir: Option<&Path>) -> Result<Self> {
        let protocol::RunShape { spec, dims } = cfg.shape();
        let domain = Domain::join(&cfg.domain(), cfg.run.run_id, "replay")?;
        let ports = Ports::open(&domain, cfg, &dims)?;
        let rp = &cfg.replay;
        let snapshot_path = snapshot_dir.map(|d| d.join(protocol::run_folder::REPLAY_SNAPSHOT));
        let mut replay = Replay {
            cfg,
            spec,
            dims,
            domain,
            ports,
            store: Store::new(dims, rp.capacity),
            limiter: RateLimiter::new(rp.samples_per_insert, rp.min_size, rp.error_band),
            norm: Normalizer::of(cfg),
            relabel: Relabel {
                strategy: rp.strategy,
                future_p: cfg.future_p(),
                terminal_on_success: spec.terminate_on_success,
            },
            rng: SmallRng::seed_from_u64(cfg.run.seed ^ 0x5eed_0001),
            rejects: RejectCounter::default(),
            local: (0..cfg.run.actors).map(|_| VecDeque::new()).collect(),
            newest_taken: vec![None; cfg.run.actors],
            acked_at: vec![Instant::now(); cfg.run.actors],
            out_of_order: 0,
            next_inbox: 0,
            pending: VecDeque::new(),
            counters: Counters::default(),
            restored_transitions: 0,
            snapshots: None,
            insert_wait: Duration::ZERO,
            sample_wait: Duration::ZERO,
            spent: Spent::default(),
            last_stats: Instant::now(),
            stats_seq: 0,
        };
        if let Some(path) = snapshot_path.as_deref().filter(|p| p.exists()) {
            replay.restore(path)?;
        }
        replay.snapshots = snapshot_path
            .map(|p| Snapshotter::new(p, Duration::from_secs_f64(rp.snapshot_every_s)));
        tracing::info!(run = cfg.run.run_id, capacity = rp.capacity, strategy = ?rp.strategy, "replay ready");
        Ok(replay)
    }

    /// Starts from the snapshot at `path`. One that is not this run's, or
    /// damaged, stops the replay with a message naming it, rather than a
    /// run that silently starts over.
    fn restore(&mut self, path: &Path) -> Result<()> {
        let t = Instant::now();
        let r = snapshot::load_for(self.cfg, path)?;
        self.store = r.store;
        self.norm = r.norm;
        self.limiter.restore(r.limiter.0, r.limiter.1);
        self.counters = r.counters;
        self.restored_transitions = self.store.len() as u64;
        tracing::info!(
            path = %path.display(),
            episodes = self.store.episodes(),
            transitions = self.store.len(),
            inserted = self.store.inserted_transitions(),
            ms = t.elapsed().as_millis() as u64,
            "replay snapshot restored"
        );
        Ok(())
    }

    /// Episodes, one actor's inbox after the other, inserted as the limiter
    /// allows. An inbox is emptied whole (it holds at most `inbox` episodes
    /// per publisher) once its local queue is empty; emptying whole keeps a
    /// second publisher on the same inbox from starving behind the first.
    /// Whether any was inserted.
    fn take_episodes(&mut self) -> bool {
        let mut took_any = false;
        let mut inserted = false;
        let n = self.ports.episodes.len();
        for _ in 0..n {
            let i = self.next_inbox;
            if self.local[i].is_empty() {
                let t = Instant::now();
                took_any |= self.drain_inbox(i);
                self.spent.receive += t.elapsed();
            }
            let Some((ep, _)) = self.local[i].front() else {
                self.next_inbox = (i + 1) % n;
                continue;
            };
            if !self.limiter.can_insert(ep.steps) {
                break;
            }
            let Some((ep, since)) = self.local[i].pop_front() else {
                break;
            };
            self.next_inbox = (i + 1) % n;
            self.insert_wait += since.elapsed();
            self.insert(ep);
            inserted = true;
        }
        if took_any {
            // Room in the inbox again: actors blocked on a full one retry.
            let _ = self.ports.wake_actors.notify();
        }
        inserted
    }

    /// Moves what inbox `i` holds, checked, into its local queue; whether
    /// anything arrived. Bounded: the inbox's two publishers' worth, so a
    /// flood on one inbox cannot keep replay from the rest of its work.
    fn drain_inbox(&mut self, i: usize) -> bool {
        let mut took_any = false;
        for _ in 0..2 * self.cfg.replay.inbox_episodes {
            let sample = match self.ports.episodes[i].receive() {
                Ok(Some(sample)) => sample,
                Ok(None) => break,
                Err(e) => {
                    tracing::warn!("episode receive failed: {e:?}");
                    break;
                }
            };
            took_any = true;
            let h = sample.user_header();
            let checked =
                protocol::validate_episode(h, sample.payload(), &self.dims, self.cfg.run.run_id)
                    .and_then(|view| {
                        protocol::validate_actions(view.actions, self.spec.discrete_actions)?;
                        protocol::validate_values(&view, self.spec.value_bound)?;
                        // Started by the launcher, the replay holds every
                        // actor's channel key: an episode in actor i's inbox
                        // counts only under actor i's.
                        let keys = protocol::auth::keys();
                        if !keys.channels.is_empty() {
                            let payload = [protocol::auth::payload_bytes(sample.payload())];
                            match keys.channel_of(i as u32) {
                                Some(key) if protocol::auth::is_tagged(h, &payload, key) => {}
                                _ => return Err(protocol::Reject::Unauthenticated),
                            }
                        }
                        Ok(view)
                    });
            match checked {
                Ok(_) if h.flags & protocol::EPISODE_TEST != 0 => {} // a test episode: never stored
                Ok(_) if order(self.newest_taken[i], h.episode_id) != Order::Next => {
                    self.out_of_order += 1
                }
                Ok(view) => {
                    self.newest_taken[i] = Some(h.episode_id);
                    self.local[i].push_back((Episode::from_view(&view), Instant::now()));
                }
                Err(r) => self.rejects.record("episode", r),
            }
        }
        if took_any {
            self.ack(i);
        }
        took_any
    }

    /// Tells actor `i` the newest episode taken from its inbox.
    fn ack(&mut self, i: usize) {
        if let Some(id) = self.newest_taken[i] {
            let mut ack = protocol::InboxAck::new(self.cfg.run.run_id, i as u32, id);
            if let Some(key) = protocol::auth::keys().channel_of(i as u32) {
                protocol::auth::tag(&mut ack, &[], key);
            }
            let _ = transport::send_value(&self.ports.acks, ack);
            self.acked_at[i] = Instant::now();
        }
    }

    /// Acknowledges again, every `KEEPALIVE_ACK`, to each actor whose
    /// episodes wait in the local queue: its inbox is not emptied, nor
    /// acknowledged, until they are inserted.
    fn keep_acks_alive(&mut self) {
        for i in 0..self.local.len() {
            if !self.local[i].is_empty() && self.acked_at[i].elapsed() >= KEEPALIVE_ACK {
                self.ack(i);
            }
        }
    }

    fn insert(&mut self, ep: Episode) {
        let t = Instant::now();
        self.limiter.inserted(ep.steps);
        self.store.insert(ep);
        let inserted = Instant::now();
        self.spent.insert += inserted - t;
        let last = self.store.episodes() - 1;
        let norm = &mut self.norm;
        self.store
            .for_each_relabeled_step(&mut self.rng, last, &self.relabel, |o, g| norm.add(o, g));
        self.spent.normalizer += inserted.elapsed();
    }

    /// Batch requests: a few a poll, and only as many waiting as a learner
    /// keeps in flight (with room), so a flood neither starves the loop nor
    /// grows the queue.
    fn take_requests(&mut self) {
        let (run, max_batch) = (&self.cfg.run, self.cfg.learner.batch_size.max(1));
        for _ in 0..MAX_PENDING {
            let s = match self.ports.requests.receive() {
                Ok(Some(s)) => s,
                Ok(None) => break,
                Err(e) => {
                    tracing::warn!("request receive failed: {e:?}");
                    break;
                }
            };
            let checked =
                protocol::validate_request(s.payload(), run.run_id, run.learner_id, max_batch)
                    .and_then(|()| match &protocol::auth::keys().batch {
                        // The learner's learner id is readable by any process of
                        // the user; its key is not.
                        Some(key) if !protocol::auth::is_tagged(s.payload(), &[], key) => {
                            Err(protocol::Reject::Unauthenticated)
                        }
                        _ => Ok(()),
                    });
            match checked {
                Ok(()) if self.pending.len() >= MAX_PENDING => self
                    .rejects
                    .record("batch request", protocol::Reject::Range),
                Ok(()) => self.pending.push_back(Pending {
                    req: *s.payload(),
                    since: Instant::now(),
                }),
                Err(r) => self.rejects.record("batch request", r),
            }
        }
    }

    /// Answers waiting requests as far as the limiter allows; whether any was.
    fn serve(&mut self) -> Result<bool> {
        let mut served = false;
        while let Some(p) = self.pending.front() {
            let b = p.req.batch_size as usize;
            if !self.limiter.can_sample(b) {
                break;
            }
            let Some(p) = self.pending.pop_front() else {
                break;
            };
            self.sample_wait += p.since.elapsed();
            let t = Instant::now();
            let sent = self.send_batch(&p.req)?;
            self.spent.sample += t.elapsed();
            self.limiter.sampled(b);
            self.counters.sampled += b as u64;
            self.counters.served += 1;
            if !matches!(sent, Delivery::Delivered(_)) {
                self.counters.dropped_batches += 1;
            }
            let _ = self.ports.wake_learner.notify();
            served = true;
        }
        Ok(served)
    }

    /// Samples the batch `req` asks for straight into the outgoing sample.
    fn send_batch(&mut self, req: &BatchRequest) -> Result<Delivery> {
        let (d, b) = (self.dims, req.batch_size as usize);
        let header = BatchHeader {
            env_steps: self.store.inserted_transitions(),
            episodes: self.store.inserted_episodes,
            stored: self.store.len() as u64,
            ..BatchHeader::answering(req, &d)
        };
        let goal_reward = self.spec.reward;
        let reward = |a: &[f32], g: &[f32]| goal_reward.of(a, g);
        let (store, rng, relabel, norm) = (&self.store, &mut self.rng, &self.relabel, &self.norm);
        transport::send_slice_sealed(
            &self.ports.batches,
            header,
            header.payload_len as usize,
            |buf| {
                let (mut out, norm_out) = BatchOut::split(&d, b, buf);
                store.sample_batch(rng, b, relabel, &reward, &mut out);
                norm.write(norm_out);
            },
            |h, payload| {
                if let Some(key) = &protocol::auth::keys().batch {
                    protocol::auth::tag(h, &[protocol::auth::payload_bytes(payload)], key);
                }
            },
        )
    }

    /// Every `run.stats_interval_ms`, or now with `now`.
    fn publish_stats(&mut self, now: bool) {
        if !now && self.last_stats.elapsed() < Duration::from_millis(self.cfg.run.stats_interval_ms)
        {
            return;
        }
        self.last_stats = Instant::now();
        let (written, failed) = self
            .snapshots
            .as_ref()
            .map_or((0, 0), |s| (s.written, s.failed));
        let stats = ReplayStats {
            inserted_transitions: self.store.inserted_transitions(),
            inserted_episodes: self.store.inserted_episodes,
            stored_transitions: self.store.len() as u64,
            evicted_episodes: self.store.evicted_episodes,
            sampled_transitions: self.counters.sampled,
            batches_served: self.counters.served,
            rejected: self.rejects.total(),
            queue_depth: self.local.iter().map(VecDeque::len).sum::<usize>() as u64,
            insert_wait_s: self.insert_wait.as_secs_f64(),
            sample_wait_s: self.sample_wait.as_secs_f64(),
            pending_requests: self.pending.len() as u64,
            dropped_batches: self.counters.dropped_batches,
            snapshots: written,
            snapshot_failures: failed,
            restored_transitions: self.restored_transitions,
            out_of_order_episodes: self.out_of_order,
            receive_s: self.spent.receive.as_secs_f64(),
            insert_s: self.spent.insert.as_secs_f64(),
            normalizer_s: self.spent.normalizer.as_secs_f64(),
            sample_s: self.spent.sample.as_secs_f64(),
            snapshot_s: self.spent.snapshot.as_secs_f64(),
            idle_s: self.spent.idle.as_secs_f64(),
        };
        self.stats_seq += 1;
        let msg = stats.message(self.cfg.run.run_id, 0, self.stats_seq);
        let _ = transport::send_value(&self.ports.stats, msg);
    }

    /// Hands the store to the snapshot writer when one is due; on the way
    /// out (`running` false), writes the last one and waits for it.
    fn snapshot(&mut self, running: bool) -> Result<()> {
        let Some(s) = &mut self.snapshots else {
            return Ok(());
        };
        let (store, norm, limiter, counters) =
            (&self.store, &self.norm, &self.limiter, &self.counters);
        let encode = || snapshot::encode(self.cfg.run.run_id, store, norm, limiter, counters);
        if running {
            s.tick(encode);
            Ok(())
        } else {
            s.finish(encode)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_episode_is_taken_in_order_or_sent_again() {
        let t = 1_800_000_000_000_000_000u64;
        assert_eq!(order(None, t), Order::Next, "the first episode of an inbox");
        assert_eq!(order(Some(t), t + 1), Order::Next, "the next one");
        assert_eq!(order(Some(t + 15), t), Order::Copy, "sent again");
        assert_eq!(order(Some(t), t), Order::Copy, "sent again, the newest");
        assert_eq!(
            order(Some(t), t + 2),
            Order::Ahead,
            "one before it is missing"
        );
        assert_eq!(
            order(Some(t), t - 10_000_000_000),
            Order::Next,
            "ids from a clock ten seconds behind: a restart on another host"
        );
        assert_eq!(
            order(Some(t), t + 5_000_000),
            Order::Next,
            "a restart 5 ms later"
        );
        assert_eq!(order(Some(u64::MAX), 3), Order::Next);
    }
}
