//! The actor and evaluator processes.

use crate::stepper::{Explore, Finished, Stepper};
use anyhow::{Context, Result};
use policy::snapshot::PolicyIn;
use protocol::transport::{self, Delivery, Domain, Listener, Notifier, Publisher, Subscriber};
use protocol::transport::{SlicePublisher, SliceSubscriber};
use protocol::{
    ActorStats, Dims, EpisodeHeader, EvalStats, Fraction, InboxAck, PolicyHeader, RejectCounter,
    RunConfig, Stats, StatsMsg,
};
use std::collections::VecDeque;
use std::time::{Duration, Instant};

fn setup(
    cfg: &RunConfig,
    name: &str,
) -> Result<(Domain, Dims, PolicyIn, SliceSubscriber<PolicyHeader>)> {
    let (dims, net) = algos::acting_net(cfg)?;
    let domain = Domain::join(&cfg.domain(), cfg.run.run_id, name)?;
    let sub = domain.policy_subscriber()?;
    Ok((domain, dims, PolicyIn::new(net, cfg), sub))
}

/// Makes an actor's environments: a training actor's (`true`) or a test
/// one (`false`). The simulator's are [`native_env`]; the Python bridge
/// brings Gymnasium's.
pub type MakeEnv<'a> = &'a dyn Fn(bool) -> Result<Box<dyn sim::GoalEnv>>;

/// The simulator's environment of the run's kind.
pub fn native_env(cfg: &RunConfig, training: bool) -> Result<Box<dyn sim::GoalEnv>> {
    let settings = cfg.env.native(training);
    settings.map(|s| sim::make(&s)).with_context(|| {
        format!(
            "env.kind \"{}\" is stepped through Python: its actors run as `{} -m hindsight.actor`",
            cfg.env.kind, cfg.env.python
        )
    })
}

fn training_envs(n: usize, make: MakeEnv) -> Result<Vec<Box<dyn sim::GoalEnv>>> {
    (0..n).map(|_| make(true)).collect()
}

/// A training actor's ports, stepper and counters.
struct Actor<'a> {
    cfg: &'a RunConfig,
    id: u32,
    dims: Dims,
    cur: PolicyIn,
    policy_sub: SliceSubscriber<PolicyHeader>,
    publisher: SlicePublisher<EpisodeHeader>,
    stats: Publisher<StatsMsg>,
    wake: Listener,
    wake_replay: Notifier,
    stepper: Stepper,
    rejects: RejectCounter,
    /// Finished episodes replay has not taken yet (backpressure).
    pending: VecDeque<Finished>,
    finished: Vec<Finished>,
    /// Behind a link: what was sent and not acknowledged yet.
    window: Option<AckWindow>,
    /// The newest episode id delivered, so that a resent one is not
    /// counted as published twice.
    newest_sent: Option<u64>,
    episodes: u64,
    successes: u64,
    published: u64,
    blocked: Duration,
    last_stats: Instant,
    stats_seq: u64,
    /// Last: fields drop in order, and the domain's node must outlive
    /// its ports (leaving the domain counts who is still in it).
    domain: Domain,
}

/// The episodes an actor behind a link has sent and the replay has not
/// acknowledged (`InboxAck`). Locally a full inbox pushes back on the
/// actor; across a link the link takes every episode at once, so the
/// actor keeps at most `window_size` in flight itself, and sends again
/// what is not acknowledged within `RESEND_AFTER` (lost with a link that
/// went down). The replay acknowledges only episodes taken in order, and
/// again every half second while it holds an actor's episodes back, so
/// silence means lost.
struct AckWindow {
    acks: Subscriber<InboxAck>,
    unacked: VecDeque<Finished>,
    /// Acknowledgements came, or episodes went out, at this time.
    moved: Instant,
    resent: u64,
}

/// Episodes an actor behind a link keeps unacknowledged at most: half its
/// inbox, so that the inbox has room for what else arrives (a copy sent
/// again after an outage, a stranger's message to be rejected) and the
/// link never has to drop an episode for want of room.
pub fn window_size(cfg: &RunConfig) -> usize {
    (cfg.replay.inbox_episodes / 2).max(1)
}

/// How long an actor behind a link waits for an acknowledgement before it
/// sends its unacknowledged episodes again.
const RESEND_AFTER: Duration = Duration::from_secs(2);

impl AckWindow {
    /// Takes the acknowledgements waiting and lets go of the episodes they
    /// cover; then, after `RESEND_AFTER` without any, hands back every
    /// unacknowledged episode to be sent again, oldest first.
    fn update(
        &mut self,
        cfg: &RunConfig,
        id: u32,
        rejects: &mut RejectCounter,
        pending: &mut VecDeque<Finished>,
    ) {
        let mut newest = None;
        for _ in 0..1024 {
            let Ok(Some(s)) = self.acks.receive() else {
                break;
            };
            let a = s.payload();
            let ours = a.actor_id == id;
            let checked =
                protocol::validate_ack(a, cfg.run.run_id, cfg.run.actors).and_then(|()| {
                    // Another actor's is its own to check; ours must bear our
                    // channel's tag: a forged one would let episodes go unsent.
                    match &protocol::auth::keys().channel {
                        Some(key) if ours && !protocol::auth::is_tagged(a, &[], key) => {
                            Err(protocol::Reject::Unauthenticated)
                        }
                        _ => Ok(()),
                    }
                });
            match checked {
                Ok(()) if ours => newest = newest.max(Some(a.episode_id)),
                Ok(()) => {}
                Err(r) => rejects.record("episode acknowledgement", r),
            }
        }
        if let Some(newest) = newest {
            while self
                .unacked
                .front()
                .is_some_and(|e| e.header.episode_id <= newest)
            {
                self.unacked.pop_front();
            }
            // Any word from the replay: it has what is still unacknowledged
            // and holds it back (for its rate limiter), or lets go of it now.
            self.moved = Instant::now();
        }
        if !self.unacked.is_empty() && self.moved.elapsed() >= RESEND_AFTER {
            let n = self.unacked.len();
            tracing::warn!(
                episodes = n,
                "no acknowledgement from the replay for {} s: sending the unacknowledged episodes again",
                RESEND_AFTER.as_secs()
            );
            self.resent += n as u64;
            while let Some(e) = self.unacked.pop_back() {
                pending.push_front(e);
            }
            self.moved = Instant::now();
        }
    }
}

/// A training actor: explores, publishes every episode, waits when replay is
/// full. `incarnation` counts the launcher's restarts of this actor;
/// `remote`: it is behind a link (see `AckWindow`).
pub fn run_actor(cfg: &RunConfig, id: u32, incarnation: u32, remote: bool) -> Result<()> {
    run_actor_with(cfg, id, incarnation, remote, &|training| {
        native_env(cfg, training)
    })
}

/// [`run_actor`] over the environments `make` makes.
pub fn run_actor_with(
    cfg: &RunConfig,
    id: u32,
    incarnation: u32,
    remote: bool,
    make: MakeEnv,
) -> Result<()> {
    let mut actor = Actor::start(cfg, id, incarnation, remote, make)?;
    let mut running = true;
    while running {
        actor
            .cur
            .poll(&actor.policy_sub, &actor.dims, cfg, &mut actor.rejects)?;
        running = actor.domain.keep_running() && !actor.cur.is_final();
        if actor.cur.is_final() {
            tracing::info!(id, "final policy received; actor done");
        }
        let Some(version) = actor.cur.version() else {
            transport::wait_for(&actor.wake, Duration::from_millis(100));
            continue;
        };
        if running {
            actor.act(version)?;
        }
        // Also once more on the way out, so that the run's totals are exact.
        actor.publish_stats(version, !running);
    }
    Ok(())
}

impl<'a> Actor<'a> {
    fn start(
        cfg: &'a RunConfig,
        id: u32,
        incarnation: u32,
        remote: bool,
        make: MakeEnv,
    ) -> Result<Self> {
        let (domain, dims, cur, policy_sub) = setup(cfg, &format!("actor-{id}"))?;
        if id as usize >= cfg.run.actors {
            anyhow::bail!(
                "actor id {id} is out of range: this run has run.actors = {} (ids 0..{})",
                cfg.run.actors,
                cfg.run.actors
            );
        }
        let publisher = domain.episode_publisher(
            id,
            cfg.replay.inbox_episodes,
            protocol::episode_len(&dims, dims.max_steps),
        )?;
        let seed = crate::seeds::training_stream(cfg.run.seed, id, incarnation);
        let envs = training_envs(cfg.run.envs_per_actor, make)?;
        let stepper = Stepper::new(envs, dims, cfg.run.run_id, id, seed, false);
        tracing::info!(
            id,
            envs = stepper.len(),
            remote,
            "actor waiting for the first policy"
        );
        let window = if remote {
            Some(AckWindow {
                acks: domain.ack_subscriber()?,
                unacked: VecDeque::new(),
                moved: Instant::now(),
                resent: 0,
            })
        } else {
            None
        };
        Ok(Actor {
            cfg,
            id,
            stats: domain.stats_publisher()?,
            wake: domain.listener(transport::ACTOR_WAKE)?,
            wake_replay: domain.notifier(transport::REPLAY_WAKE)?,
            domain,
            dims,
            cur,
            policy_sub,
            publisher,
            stepper,
            rejects: RejectCounter::default(),
            pending: VecDeque::new(),
            finished: Vec::new(),
            window,
            newest_sent: None,
            episodes: 0,
            successes: 0,
            published: 0,
            blocked: Duration::ZERO,
            last_stats: Instant::now(),
            stats_seq: 0,
        })
    }

    /// Offers the oldest finished episode to replay, or, with none waiting,
    /// steps every env once.
    fn act(&mut self, version: u64) -> Result<()> {
        let in_flight = match &mut self.window {
            Some(w) => {
                w.update(self.cfg, self.id, &mut self.rejects, &mut self.pending);
                w.unacked.len()
            }
            None => 0,
        };
        if let Some(ep) = self.pending.front() {
            let room = in_flight < window_size(self.cfg);
            let delivery = if room {
                transport::send_slice(&self.publisher, ep.header, &ep.payload)?
            } else {
                Delivery::Full
            };
            match delivery {
                Delivery::Delivered(_) => {
                    let ep = self.pending.pop_front().expect("the front was just sent");
                    let id = ep.header.episode_id;
                    if self.newest_sent.is_none_or(|n| id > n) {
                        self.newest_sent = Some(id);
                        self.published += 1;
                    }
                    if let Some(w) = &mut self.window {
                        w.unacked.push_back(ep);
                        w.moved = Instant::now();
                    }
                    let _ = self.wake_replay.notify();
                }
                Delivery::Full | Delivery::NoReceiver => {
                    // Backpressure: keep the episode and wait for replay to make room.
                    let t = Instant::now();
                    // Behind a link a wake-up may cross before the
                    // acknowledgement it is about: look again soon.
                    let wait = if self.window.is_some() { 2 } else { 50 };
                    transport::wait_for(&self.wake, Duration::from_millis(wait));
                    self.blocked += t.elapsed();
                }
            }
            return Ok(());
        }
        let explore = Explore {
            random_eps: self.cfg.actor.random_eps,
            noise_std: self.cfg.actor.noise_std,
            sample: true,
        };
        self.stepper.step(
            &mut self.cur.net,
            version,
            explore,
            &mut self.finished,
            true,
        );
        for mut f in self.finished.drain(..) {
            self.episodes += 1;
            self.successes += f.success as u64;
            if let Some(key) = &protocol::auth::keys().channel {
                protocol::auth::tag(
                    &mut f.header,
                    &[protocol::auth::payload_bytes(&f.payload)],
                    key,
                );
            }
            self.pending.push_back(f);
        }
        Ok(())
    }

    /// Every `run.stats_interval_ms`, or now with `now`.
    fn publish_stats(&mut self, version: u64, now: bool) {
        let every = Duration::from_millis(self.cfg.run.stats_interval_ms);
        if !now && self.last_stats.elapsed() < every {
            return;
        }
        self.last_stats = Instant::now();
        let (p50, p99) = self.cur.latency_percentiles();
        let stats = ActorStats {
            env_steps: self.stepper.env_steps,
            episodes: self.episodes,
            successes: self.successes,
            policy_version: version,
            rejected: self.rejects.total(),
            blocked_s: self.blocked.as_secs_f64(),
            published: self.published,
            policy_latency_ms: self.cur.latency_ms,
            policy_latency_p50_ms: p50,
            policy_latency_p99_ms: p99,
            resent: self.window.as_ref().map_or(0, |w| w.resent),
            unacked: self.window.as_ref().map_or(0, |w| w.unacked.len() as u64),
        };
        self.stats_seq += 1;
        let msg = stats.message(self.cfg.run.run_id, self.id, self.stats_seq);
        let _ = transport::send_value(&self.stats, msg);
    }
}

/// The evaluator: at every epoch boundary the policy crosses, plays
/// `eval_episodes` deterministic episodes, drawn fresh for that epoch from
/// the test seeds, and reports the share whose final step is a success.
/// Exits after the final policy.
pub fn run_evaluator(cfg: &RunConfig) -> Result<()> {
    run_evaluator_with(cfg, &|training| native_env(cfg, training))
}

/// [`run_evaluator`] over the environment `make` makes.
pub fn run_evaluator_with(cfg: &RunConfig, make: MakeEnv) -> Result<()> {
    let (domain, dims, mut cur, policy_sub) = setup(cfg, "evaluator")?;
    let stats_out = domain.stats_publisher()?;
    let wake = domain.listener(transport::ACTOR_WAKE)?;
    let mut stepper = test_stepper(cfg, dims, make)?;
    let mut rejects = RejectCounter::default();
    let mut next_epoch = 1u64;
    let mut seq = 0u64;
    let mut episodes = 0u64;
    while domain.keep_running() {
        cur.poll(&policy_sub, &dims, cfg, &mut rejects)?;
        let Some(version) = cur.version() else {
            transport::wait_for(&wake, Duration::from_millis(100));
            continue;
        };
        let mut epoch = cur.env_steps() / cfg.run.epoch_env_steps;
        // A policy of the budget's end that is not the final one comes
        // from the learner's last update, whose final snapshot follows at
        // once: that one is the last epoch's, and no epoch is played twice.
        let budget_spent = cur.env_steps() >= cfg.run.total_env_steps;
        if (epoch < next_epoch || budget_spent) && !cur.is_final() {
            transport::wait_for(&wake, Duration::from_millis(100));
            continue;
        }
        if cur.is_final() {
            // A budget that is not a whole number of epochs ends in a part
            // epoch, after the last whole one played.
            epoch = epoch.max(next_epoch);
        }
        let rate = play_test_episodes(cfg, &mut stepper, &mut cur, version, epoch);
        episodes += cfg.run.eval_episodes as u64;
        let stats = EvalStats {
            epoch,
            env_steps: cur.env_steps(),
            success_rate: Fraction(rate),
            policy_version: version,
            episodes,
            is_final: cur.is_final(),
            rejected: rejects.total(),
            updates: cur.updates(),
        };
        seq += 1;
        transport::send_value(&stats_out, stats.message(cfg.run.run_id, 0, seq))?;
        tracing::info!(
            epoch,
            env_steps = cur.env_steps(),
            success = rate,
            "evaluated"
        );
        next_epoch = epoch + 1;
        if cur.is_final() {
            // Let the launcher read the last report before this port goes.
            domain.sleep(Duration::from_millis(300));
            break;
        }
    }
    Ok(())
}

/// Plays this epoch's test episodes greedily; the share whose final step
/// is a success.
fn play_test_episodes(
    cfg: &RunConfig,
    stepper: &mut Stepper,
    cur: &mut PolicyIn,
    version: u64,
    epoch: u64,
) -> f64 {
    let seeds = (0..cfg.run.eval_episodes as u64)
        .map(|i| crate::seeds::test_episode(cfg.run.seed, epoch, i));
    greedy_wins(stepper, &mut cur.net, version, seeds) as f64 / cfg.run.eval_episodes as f64
}

/// One environment of the run's task in test mode: what the evaluator and
/// `hindsight evaluate` play on.
pub(crate) fn test_stepper(cfg: &RunConfig, dims: Dims, make: MakeEnv) -> Result<Stepper> {
    Ok(Stepper::new(
        vec![make(false)?],
        dims,
        cfg.run.run_id,
        u32::MAX,
        cfg.run.seed,
        true,
    ))
}

/// Plays one greedy episode from each seed; how many ended in success.
pub(crate) fn greedy_wins(
    stepper: &mut Stepper,
    net: &mut policy::PolicyNet,
    version: u64,
    seeds: impl Iterator<Item = u64>,
) -> usize {
    let mut wins = 0;
    for seed in seeds {
        stepper.reset_all(&[seed]);
        wins += play_greedy(stepper, net, version) as usize;
    }
    wins
}

/// Plays the stepper's (single) environment greedily from where it is to
/// its episode's end; whether the final step was a success.
pub(crate) fn play_greedy(
    stepper: &mut Stepper,
    net: &mut policy::PolicyNet,
    version: u64,
) -> bool {
    let mut done = Vec::new();
    while done.is_empty() {
        stepper.step(net, version, Explore::NONE, &mut done, false);
    }
    done[0].success
}
