//! The learner process: keeps batch requests in flight, trains on what the
//! replay service sends, publishes policy snapshots, ends the run when the
//! environment-step budget is spent.
//!
//! [`Learner`] holds the training state; one turn of its loop is a row of
//! named steps: request batches, train on what arrived, publish stats.

use crate::Algorithm;
use crate::guard::Guard;
use anyhow::{Context, Result, bail};
use iceoryx2::port::update_connections::UpdateConnections;
use policy::snapshot::{PolicyOut, SnapshotInfo};
use protocol::transport::SliceSubscriber;
use protocol::transport::{self, Delivery, Domain, Listener, Notifier, Publisher};
use protocol::{
    BatchBounds, BatchHeader, BatchRequest, Dims, LearnerStats, RejectCounter, RunConfig, Signed,
    Stats, StatsMsg,
};
use std::path::Path;
use std::time::{Duration, Instant};

/// The training state at `path`, when there is one, trusting nothing in
/// it: it must be this run's (a state of another run is refused, never
/// overwritten), of this algorithm and network layout, of finite values,
/// and count no more env steps than the run can take.
fn restorable(
    cfg: &RunConfig,
    layout: u64,
    path: &std::path::Path,
) -> Result<Option<crate::checkpoint::LearnerState>> {
    if !path.exists() {
        return Ok(None);
    }
    let st = crate::checkpoint::LearnerState::load(path)?;
    let p = path.display();
    if st.run_id != cfg.run.run_id {
        bail!(
            "{p} is the learner state of another run (id {}), not of this run ({})",
            st.run_id,
            cfg.run.run_id
        );
    }
    if st.algo != cfg.learner.algo || st.layout_hash != layout {
        bail!(
            "{p} holds a {} learner of another network layout than this run's {}",
            st.algo,
            cfg.learner.algo
        );
    }
    let dims = cfg.shape().dims;
    if st.norm.len() != 2 * (dims.obs + dims.goal) || !st.norm.iter().all(|v| v.is_finite()) {
        bail!("{p} holds a normaliser that does not fit this run");
    }
    if !st
        .nets
        .iter()
        .all(|n| n.weights.iter().all(|w| w.is_finite()))
    {
        bail!("{p} holds weights that are not finite");
    }
    if st.env_steps > cfg.env_step_ceiling() {
        bail!(
            "{p} claims {} env steps, more than this run can take ({}): a forged or damaged counter",
            st.env_steps,
            cfg.env_step_ceiling()
        );
    }
    Ok(Some(st))
}

/// What `hindsight launch --resume` checks of a run's learner state before
/// it starts any process: all a learner checks when it restores it
/// ([`restorable`]), and that its networks take it. Returns its (env
/// steps, updates), or None where the run has none yet.
pub fn check_state(cfg: &RunConfig, path: &Path) -> Result<Option<(u64, u64)>> {
    let mut algo = algos::build(cfg, policy::device(cfg)?)?;
    let layout = policy::net::layout_hash(algo.head().name(), algo.policy_sizes());
    let Some(st) = restorable(cfg, layout, path)? else {
        return Ok(None);
    };
    algo.restore(&st.nets, st.updates)
        .with_context(|| format!("{} does not fit this run's networks", path.display()))?;
    Ok(Some((st.env_steps, st.updates)))
}

/// The first multiple of `every` above `steps`; never when `every` is 0.
fn next_multiple(steps: u64, every: u64) -> u64 {
    if every == 0 {
        return u64::MAX;
    }
    (steps / every).saturating_add(1).saturating_mul(every)
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

/// The learner's ports in its run's domain.
struct Ports {
    policy: PolicyOut,
    requests: Publisher<BatchRequest>,
    batches: SliceSubscriber<BatchHeader>,
    stats: Publisher<StatsMsg>,
    wake: Listener,
    wake_replay: Notifier,
    wake_actors: Notifier,
}

/// Loss means over one stats interval; the last interval's stay when an
/// interval has no update.
#[derive(Default)]
struct Losses {
    sum: (f64, f64, f64),
    n: u64,
    last: (f64, f64, f64),
}

impl Losses {
    fn add(&mut self, s: &crate::UpdateStats) {
        self.sum.0 += s.loss as f64;
        self.sum.1 += s.actor_loss as f64;
        self.sum.2 += s.mean_q as f64;
        self.n += 1;
    }

    /// (loss, actor loss, mean Q) since the last call.
    fn take(&mut self) -> (f64, f64, f64) {
        if self.n > 0 {
            let n = self.n as f64;
            self.last = (self.sum.0 / n, self.sum.1 / n, self.sum.2 / n);
            *self = Losses {
                last: self.last,
                ..Default::default()
            };
        }
        self.last
    }
}

/// Wall seconds of the learner's loop per activity (`LearnerStats`).
#[derive(Default)]
struct Spent {
    check: Duration,
    update: Duration,
    polyak: Duration,
    publish: Duration,
    checkpoint: Duration,
}

struct Learner<'a> {
    cfg: &'a RunConfig,
    dims: Dims,
    bounds: BatchBounds,
    algo: Box<dyn Algorithm>,
    guard: Guard,
    layout: u64,
    checkpoints: Option<&'a Path>,
    ports: Ports,
    norm: Vec<f32>,
    version: u64,
    env_steps: u64,
    /// Where the env-step count stood when this learner began.
    env_steps_base: u64,
    /// Transitions replay has sampled for this learner (plus one
    /// checkpoint interval's worth a restored learner's predecessor may
    /// have taken): with `env_steps_base`, they bound the env steps a
    /// batch can truthfully claim.
    sampled: u64,
    rejects: RejectCounter,
    in_flight: usize,
    /// The seqs of the requests sent and not yet answered, oldest first
    /// (at most [`OUTSTANDING_KEPT`]): a batch is taken only as the answer
    /// to one of them, once.
    outstanding: std::collections::VecDeque<u64>,
    seq: u64,
    last_batch: Instant,
    waited: Duration,
    spent: Spent,
    latencies: Vec<f64>,
    losses: Losses,
    last_stats: Instant,
    /// When the newest snapshot last went out.
    policy_sent: Instant,
    stats_seq: u64,
    finished: bool,
    /// The env steps at which the next policy is kept on the way
    /// (`learner.keep_policy_every`); never when that is 0.
    next_kept_policy: u64,
    /// Last: fields drop in order, and the domain's node must outlive
    /// its ports (leaving the domain counts who is still in it).
    domain: Domain,
}

/// Trains until the budget is spent; with `checkpoints`, writes the final
/// policy there as `policy-final.safetensors`, keeps the training state
/// there (every `learner.checkpoint_every` updates and at the end), and
/// goes on from that state when it finds one of this run at start.
///
/// `env_steps_seen`: the env steps the run's replay had reached when this
/// learner was started, as far as its starter knows (the launcher passes
/// the replay's last report); a batch may claim up to the larger of that
/// and the restored state's count, plus what this learner's own sampling
/// lets the replay add.
/// How long the learner lets its newest snapshot stand before it sends it
/// again (`resend_policy`).
const POLICY_RESEND: Duration = Duration::from_secs(1);

/// How many unanswered requests the learner remembers: far more than it
/// keeps in flight (`learner.prefetch`) and re-sends after a replay's death.
const OUTSTANDING_KEPT: usize = 256;

pub fn run(cfg: &RunConfig, checkpoints: Option<&Path>, env_steps_seen: u64) -> Result<()> {
    let mut learner = Learner::start(cfg, checkpoints, env_steps_seen)?;
    while learner.domain.keep_running() && !learner.finished {
        learner.request_batches()?;
        let got = learner.train_on_batches()?;
        learner.publish_stats();
        learner.resend_policy()?;
        if !got && !learner.finished {
            learner.wait();
        }
    }
    if learner.finished {
        learner.finish()?;
    }
    Ok(())
}

impl<'a> Learner<'a> {
    fn start(
        cfg: &'a RunConfig,
        checkpoints: Option<&'a Path>,
        env_steps_seen: u64,
    ) -> Result<Self> {
        let protocol::RunShape { spec, dims } = cfg.shape();
        let l = &cfg.learner;
        let algo = algos::build(cfg, policy::device(cfg)?)?;
        let sizes = algo.policy_sizes().to_vec();
        let layout = policy::net::layout_hash(algo.head().name(), &sizes);
        let n_weights = policy::net::n_weights(&sizes);
        let domain = Domain::join(&cfg.domain(), cfg.run.run_id, "learner")?;
        let ports = Ports {
            policy: PolicyOut {
                publisher: domain.policy_publisher(protocol::policy_len(&dims, n_weights))?,
                run_id: cfg.run.run_id,
                learner_id: cfg.run.learner_id,
                dims,
                layout_hash: layout,
                last: None,
            },
            requests: domain.request_publisher()?,
            batches: domain.batch_subscriber()?,
            stats: domain.stats_publisher()?,
            wake: domain.listener(transport::LEARNER_WAKE)?,
            wake_replay: domain.notifier(transport::REPLAY_WAKE)?,
            wake_actors: domain.notifier(transport::ACTOR_WAKE)?,
        };
        let guard = Guard::new(algo.as_ref())?;
        let mut learner = Learner {
            cfg,
            dims,
            bounds: BatchBounds {
                discrete_actions: spec.discrete_actions,
                reward_range: spec.reward_range,
                value_bound: spec.value_bound,
            },
            algo,
            guard,
            layout,
            checkpoints,
            domain,
            ports,
            norm: policy::net::identity_norm(dims.obs, dims.goal),
            version: 0,
            env_steps: 0,
            env_steps_base: 0,
            sampled: ((l.prefetch + transport::BATCH_INBOX) * l.batch_size) as u64,
            rejects: RejectCounter::default(),
            in_flight: 0,
            outstanding: std::collections::VecDeque::new(),
            // A learner started again must not take the answers to its
            // predecessor's requests still queued at the replay for its own.
            seq: (protocol::now_ns() ^ (std::process::id() as u64) << 32) >> 1,
            last_batch: Instant::now(),
            waited: Duration::ZERO,
            spent: Spent::default(),
            latencies: Vec::with_capacity(1024),
            losses: Losses::default(),
            last_stats: Instant::now(),
            policy_sent: Instant::now(),
            stats_seq: 0,
            finished: false,
            next_kept_policy: u64::MAX,
        };
        learner.restore()?;
        // A restored learner keeps the next one after what it resumed at
        // (the ones before are already in the run folder).
        learner.next_kept_policy = next_multiple(learner.env_steps, l.keep_policy_every);
        learner.env_steps_base = learner.env_steps.max(env_steps_seen);
        if learner.env_steps_base > 0 {
            learner.sampled += l.checkpoint_every * l.batch_size as u64;
        }
        learner.send_policy(false)?;
        tracing::info!(
            run = cfg.run.run_id,
            weights = n_weights,
            version = learner.version,
            "learner ready, policy published"
        );
        Ok(learner)
    }

    fn state_path(&self) -> Option<std::path::PathBuf> {
        self.checkpoints
            .map(|d| d.join(protocol::run_folder::LEARNER_STATE))
    }

    /// Goes on from the training state in the run folder, when there is one
    /// of this run.
    fn restore(&mut self) -> Result<()> {
        let Some(path) = self.state_path() else {
            return Ok(());
        };
        let Some(st) = restorable(self.cfg, self.layout, &path)? else {
            return Ok(());
        };
        self.algo.restore(&st.nets, st.updates)?;
        // The restored state is the first good one to go back to, not the
        // fresh networks the guard was built with.
        self.guard = Guard::new(self.algo.as_ref())?;
        self.norm.copy_from_slice(&st.norm);
        self.env_steps = st.env_steps;
        // The learner that wrote this state may have published up to one
        // interval's snapshots after it (and one more): start above them,
        // or actors would ignore the restored policy as old.
        self.version = st.version + self.cfg.restore_version_jump();
        tracing::info!(
            path = %path.display(),
            updates = st.updates,
            env_steps = self.env_steps,
            version = self.version,
            "learner state restored"
        );
        Ok(())
    }

    /// Publishes the current policy as version `self.version` (callers
    /// count it up first) and wakes the actors.
    fn send_policy(&mut self, final_: bool) -> Result<()> {
        let info = SnapshotInfo {
            version: self.version,
            env_steps: self.env_steps,
            updates: self.algo.updates(),
            final_,
        };
        self.ports
            .policy
            .send(info, &self.norm, self.algo.policy_weights())?;
        self.policy_sent = Instant::now();
        let _ = self.ports.wake_actors.notify();
        Ok(())
    }

    /// Sends the newest snapshot again, as it was, once a second while no
    /// new one goes out (the learner waits for data, say): a receiver
    /// behind a link that joined since has no history to take it from.
    /// Receivers that hold it skip it by its version.
    fn resend_policy(&mut self) -> Result<()> {
        if !self.finished && self.policy_sent.elapsed() >= POLICY_RESEND {
            let t = Instant::now();
            self.ports.policy.resend()?;
            self.policy_sent = Instant::now();
            self.spent.publish += t.elapsed();
        }
        Ok(())
    }

    /// Keeps `learner.prefetch` requests in flight.
    fn request_batches(&mut self) -> Result<()> {
        let (run, l) = (&self.cfg.run, &self.cfg.learner);
        while self.in_flight < l.prefetch {
            let mut req = BatchRequest::new(run.run_id, run.learner_id, l.batch_size, self.seq);
            if let Some(key) = &protocol::auth::keys().batch {
                protocol::auth::tag(&mut req, &[], key);
            }
            self.seq += 1;
            if transport::send_value(&self.ports.requests, req)? != Delivery::Delivered(1) {
                // No replay service (yet): nothing is in flight; ask again after a wait.
                break;
            }
            self.in_flight += 1;
            if self.outstanding.len() == OUTSTANDING_KEPT {
                // So old it will not be answered (a replay that died).
                self.outstanding.pop_front();
            }
            self.outstanding.push_back(req.seq);
            let _ = self.ports.wake_replay.notify();
        }
        Ok(())
    }

    /// Trains on the batches that arrived; whether any did. Bounded: a
    /// stream of rejected batches cannot keep the learner from its signals
    /// and stats.
    fn train_on_batches(&mut self) -> Result<bool> {
        let mut got = false;
        for _ in 0..2 * transport::BATCH_INBOX {
            let Some(sample) = self
                .ports
                .batches
                .receive()
                .map_err(|e| anyhow::anyhow!("batch receive: {e:?}"))?
            else {
                break;
            };
            let t = Instant::now();
            let untagged = protocol::auth::keys().batch.as_ref().is_some_and(|key| {
                !protocol::auth::is_tagged(
                    sample.user_header(),
                    &[protocol::auth::payload_bytes(sample.payload())],
                    key,
                )
            });
            self.spent.check += t.elapsed();
            if untagged {
                // Not from the run's replay, however plausible.
                self.rejects
                    .record("batch", protocol::Reject::Unauthenticated);
                continue;
            }
            let seq = sample.user_header().seq;
            let Some(at) = self.outstanding.iter().position(|&s| s == seq) else {
                // Not an answer to this learner: it neither counts as one
                // nor frees a request's place.
                self.rejects.record("batch", protocol::Reject::Unrequested);
                continue;
            };
            self.outstanding.remove(at);
            // Only an answer counts as one: a flood of others must not keep
            // the learner from asking again (`wait`) after a replay's death.
            got = true;
            self.in_flight = self.in_flight.saturating_sub(1);
            self.last_batch = Instant::now();
            if !self.train_on(sample.user_header(), sample.payload())? {
                continue; // refused or skipped: on to the next batch
            }
            if self.finished {
                break;
            }
            if self.in_flight < self.cfg.learner.prefetch {
                break; // top the requests up before training on
            }
        }
        Ok(got)
    }

    /// Checks one batch and, when it passes, trains on it; whether an
    /// update counted (not for a refused batch or a skipped update).
    fn train_on(&mut self, h: &BatchHeader, payload: &[f32]) -> Result<bool> {
        let t = Instant::now();
        let (run, l) = (&self.cfg.run, &self.cfg.learner);
        let checked = protocol::validate_batch(h, payload, &self.dims, run.run_id, l.batch_size)
            .and_then(|view| {
                protocol::validate_batch_values(&view, &self.bounds)?;
                // The env-step count replay can have reached by now; past
                // it the batch would end the run early (or never).
                if h.env_steps > self.env_steps_base + self.cfg.env_step_reach(self.sampled) {
                    return Err(protocol::Reject::Range);
                }
                Ok(view)
            });
        let view = match checked {
            Ok(v) => v,
            Err(r) => {
                self.rejects.record("batch", r);
                self.spent.check += t.elapsed();
                return Ok(false);
            }
        };
        self.sampled += l.batch_size as u64;
        if self.latencies.len() == self.latencies.capacity() {
            self.latencies.clear();
        }
        self.latencies
            .push(protocol::now_ns().saturating_sub(h.request_sent_ns) as f64 / 1e6);
        self.norm.copy_from_slice(view.norm);
        self.env_steps = self.env_steps.max(h.env_steps);
        self.spent.check += t.elapsed();
        let t = Instant::now();
        let s = self.algo.update(&view);
        self.spent.update += t.elapsed();
        if s.skipped {
            // No weight moved; the schedule below waits for a real update.
            self.guard.skipped_update(self.algo.as_mut())?;
            return Ok(false);
        }
        self.guard.good_update();
        self.losses.add(&s);
        self.after_update()?;
        self.finished = self.env_steps >= run.total_env_steps;
        Ok(true)
    }

    /// The schedule after each update: target nets, training state,
    /// policy snapshot.
    fn after_update(&mut self) -> Result<()> {
        let l = &self.cfg.learner;
        let updates = self.algo.updates();
        if updates.is_multiple_of(l.target_update_every) {
            let t = Instant::now();
            self.algo.update_target();
            self.spent.polyak += t.elapsed();
        }
        // Before this update's snapshot, so a restored learner's versions
        // start above every one sent after the state.
        if l.checkpoint_every > 0 && updates.is_multiple_of(l.checkpoint_every) {
            let t = Instant::now();
            self.save_state()?;
            self.spent.checkpoint += t.elapsed();
        }
        // Read again: a state that was not finite rolled the count back.
        let updates = self.algo.updates();
        if updates.is_multiple_of(l.publish_every) {
            let t = Instant::now();
            if self.guard.policy_ok(self.algo.as_mut())? {
                self.version += 1;
                self.send_policy(false)?;
            }
            self.spent.publish += t.elapsed();
        }
        if self.env_steps >= self.next_kept_policy {
            let t = Instant::now();
            self.keep_policy()?;
            self.spent.checkpoint += t.elapsed();
        }
        Ok(())
    }

    /// Writes the current policy (when finite) as the one kept at the
    /// latest multiple of `learner.keep_policy_every` it has passed. One
    /// that cannot be written costs that file, not the run.
    fn keep_policy(&mut self) -> Result<()> {
        let every = self.cfg.learner.keep_policy_every;
        let at = self.env_steps / every * every;
        self.next_kept_policy = next_multiple(self.env_steps, every);
        let Some(dir) = self.checkpoints else {
            return Ok(());
        };
        if !self.guard.policy_ok(self.algo.as_mut())? {
            return Ok(());
        }
        let path = dir.join(protocol::run_folder::kept_policy(at));
        match self.write_policy(&path) {
            Ok(()) => tracing::info!(path = %path.display(), "policy kept"),
            Err(e) => tracing::warn!("policy not kept: {e:#}"),
        }
        Ok(())
    }

    /// The current policy as a checkpoint file (`hindsight render` and
    /// `hindsight evaluate` read it).
    fn write_policy(&mut self, path: &Path) -> Result<()> {
        let sizes = self.algo.policy_sizes().to_vec();
        let (head, updates) = (self.algo.head(), self.algo.updates());
        crate::checkpoint::Checkpoint {
            head,
            sizes: &sizes,
            layout_hash: self.layout,
            version: self.version,
            env_steps: self.env_steps,
            updates,
            norm: &self.norm,
            obs_dim: self.dims.obs,
            weights: self.algo.policy_weights(),
        }
        .save(path)
    }

    /// Keeps the training state, when it is finite: in memory as the good
    /// one to go back to, and on disk. A state that cannot be written costs
    /// a restart its progress, not the run: warn and train on.
    fn save_state(&mut self) -> Result<()> {
        let (nets, updates) = (self.algo.state(), self.algo.updates());
        if !self.guard.checkpoint(self.algo.as_mut(), &nets, updates)? {
            return Ok(());
        }
        let Some(path) = self.state_path() else {
            return Ok(());
        };
        let state = crate::checkpoint::LearnerState {
            algo: self.cfg.learner.algo.clone(),
            run_id: self.cfg.run.run_id,
            layout_hash: self.layout,
            version: self.version,
            env_steps: self.env_steps,
            updates,
            norm: self.norm.clone(),
            nets,
        };
        if let Err(e) = state.save(&path) {
            tracing::warn!("learner state not saved: {e:#}");
        }
        Ok(())
    }

    /// Every `run.stats_interval_ms`, and when the budget is spent.
    fn publish_stats(&mut self) {
        let every = Duration::from_millis(self.cfg.run.stats_interval_ms);
        if self.last_stats.elapsed() < every && !self.finished {
            return;
        }
        self.last_stats = Instant::now();
        // Hands the newest snapshot (history) to actors that joined since
        // the last send; without it a late joiner waits for the next one.
        if let Err(e) = self.ports.policy.publisher.update_connections() {
            tracing::warn!("policy connections: {e:?}");
        }
        let _ = self.ports.wake_actors.notify();
        let (loss, actor_loss, mean_q) = self.losses.take();
        let mut sorted = self.latencies.clone();
        sorted.sort_by(|a, b| a.total_cmp(b));
        let (backward_thread_s, adam_thread_s) = algos::shared::step_thread_seconds();
        let s = |d: Duration| d.as_secs_f64();
        let stats = LearnerStats {
            updates: self.algo.updates(),
            policy_version: self.version,
            loss,
            mean_q: Signed(mean_q),
            env_steps: self.env_steps,
            rejected: self.rejects.total(),
            wait_s: self.waited.as_secs_f64(),
            batch_latency_p50_ms: percentile(&sorted, 0.5),
            batch_latency_p99_ms: percentile(&sorted, 0.99),
            actor_loss: Signed(actor_loss),
            nonfinite_skipped: self.guard.skipped,
            rollbacks: self.guard.rollbacks,
            check_s: s(self.spent.check),
            update_s: s(self.spent.update),
            polyak_s: s(self.spent.polyak),
            publish_s: s(self.spent.publish),
            checkpoint_s: s(self.spent.checkpoint),
            backward_thread_s,
            adam_thread_s,
        };
        self.stats_seq += 1;
        let msg = stats.message(self.cfg.run.run_id, 0, self.stats_seq);
        let _ = transport::send_value(&self.ports.stats, msg);
    }

    /// Waits for a batch; requests die with a restarted replay service, so
    /// after 5 s without one it asks again.
    fn wait(&mut self) {
        let t = Instant::now();
        transport::wait_for(&self.ports.wake, Duration::from_millis(100));
        self.waited += t.elapsed();
        if self.last_batch.elapsed() > Duration::from_secs(5) && self.in_flight > 0 {
            self.in_flight = 0;
            self.last_batch = Instant::now();
        }
    }

    /// The budget is spent: the final policy (finite: the last good one if
    /// need be), the training state and the policy checkpoint.
    fn finish(&mut self) -> Result<()> {
        self.guard.policy_ok(self.algo.as_mut())?;
        self.version += 1;
        self.send_policy(true)?;
        tracing::info!(
            env_steps = self.env_steps,
            updates = self.algo.updates(),
            version = self.version,
            "budget spent, final policy published"
        );
        self.save_state()?;
        if let Some(dir) = self.checkpoints {
            let path = dir.join(protocol::run_folder::FINAL_POLICY);
            self.write_policy(&path)?;
            tracing::info!(path = %path.display(), "checkpoint written");
        }
        // Give subscribers a moment to take the final snapshot before the publisher goes.
        self.domain.sleep(Duration::from_millis(500));
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::next_multiple;

    #[test]
    fn policies_are_kept_at_each_multiple_after_where_a_learner_starts() {
        assert_eq!(next_multiple(0, 100_000), 100_000);
        assert_eq!(next_multiple(99_999, 100_000), 100_000);
        // Exactly at one: that one was kept by the learner that got there.
        assert_eq!(next_multiple(100_000, 100_000), 200_000);
        assert_eq!(next_multiple(250_000, 100_000), 300_000);
        assert_eq!(next_multiple(5, 0), u64::MAX);
        assert_eq!(next_multiple(u64::MAX - 1, 1_000), u64::MAX);
    }
}
