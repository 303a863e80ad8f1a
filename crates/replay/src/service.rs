//! The replay process: takes episodes from actors, answers the learner's
//! batch requests as the rate limiter allows, publishes its counters.

use crate::snapshot::{self, Counters, Snapshotter};
use crate::{Normalizer, RateLimiter, Relabel, Store, store::BatchOut, store::Episode};
use anyhow::Result;
use protocol::transport::{self, Delivery, Domain};
use protocol::{
    BatchHeader, BatchRequest, PROTOCOL_VERSION, RejectCounter, RunConfig, STATS_VALUES, Source,
    replay_stats as rs,
};
use rand::{SeedableRng, rngs::SmallRng};
use std::collections::VecDeque;
use std::time::{Duration, Instant};

/// Batch requests replay keeps waiting at most: a learner keeps
/// `learner.prefetch` (at most 8) in flight, a restarted one a few more.
const MAX_PENDING: usize = 64;

struct Pending {
    req: BatchRequest,
    since: Instant,
}

/// Serves the run until it stops; with `snapshot_dir`, snapshots the store
/// there every `replay.snapshot_every_s` (and on the way out), and starts
/// from the snapshot it finds there.
pub fn run(cfg: &RunConfig, snapshot_dir: Option<&std::path::Path>) -> Result<()> {
    let env = cfg.env.kind.make(cfg.env.bits);
    let protocol::RunShape { spec, dims } = cfg.shape();
    let domain = Domain::join(&cfg.domain(), cfg.run.run_id, "replay")?;
    let rp = &cfg.replay;
    let inbox = rp.inbox_episodes;
    let episodes = (0..cfg.run.actors as u32)
        .map(|a| domain.episode_subscriber(a, inbox))
        .collect::<Result<Vec<_>>>()?;
    let mut next_inbox = 0usize;
    let mut local: Vec<VecDeque<(Episode, Instant)>> =
        (0..cfg.run.actors).map(|_| VecDeque::new()).collect();
    let requests = domain.request_subscriber()?;
    let max_batch = cfg.learner.batch_size.max(1);
    let batches = domain.batch_publisher(protocol::batch_len(&dims, max_batch))?;
    let stats = domain.stats_publisher()?;
    let wake = domain.listener(transport::REPLAY_WAKE)?;
    let wake_learner = domain.notifier(transport::LEARNER_WAKE)?;
    let wake_actors = domain.notifier(transport::ACTOR_WAKE)?;

    let mut store = Store::new(dims, rp.capacity);
    let mut limiter = RateLimiter::new(rp.samples_per_insert, rp.min_size, rp.error_band);
    let mut norm = Normalizer::new(dims.obs, dims.goal, rp.norm_clip_obs, rp.norm_eps);
    let relabel = Relabel {
        strategy: rp.strategy,
        future_p: cfg.future_p(),
        terminal_on_success: spec.terminate_on_success,
    };
    let reward = |a: &[f32], d: &[f32]| env.compute_reward(a, d);
    let mut rng = SmallRng::seed_from_u64(cfg.run.seed ^ 0x5eed_0001);
    let mut rejects = RejectCounter::default();
    let mut pending: VecDeque<Pending> = VecDeque::new();
    let mut sampled: u64 = 0;
    let mut served: u64 = 0;
    let mut dropped_batches: u64 = 0;
    let snapshot_path = snapshot_dir.map(|d| d.join(protocol::run_folder::REPLAY_SNAPSHOT));
    let mut restored_transitions = 0u64;
    if let Some(path) = snapshot_path.as_deref().filter(|p| p.exists()) {
        let t = Instant::now();
        // A snapshot that is not this run's, or damaged, stops the replay
        // with a message naming it, rather than a run that silently starts over.
        let r = snapshot::load(
            path,
            &snapshot::Expect {
                run_id: cfg.run.run_id,
                dims,
                value_bound: spec.value_bound,
                discrete_actions: spec.discrete_actions,
                capacity: rp.capacity,
                norm: &norm,
            },
        )?;
        store = r.store;
        norm = r.norm;
        limiter.restore(r.limiter.0, r.limiter.1);
        (sampled, served, dropped_batches) = (
            r.counters.sampled,
            r.counters.served,
            r.counters.dropped_batches,
        );
        restored_transitions = store.len() as u64;
        tracing::info!(
            path = %path.display(),
            episodes = store.episodes(),
            transitions = store.len(),
            inserted = store.inserted_transitions(),
            ms = t.elapsed().as_millis() as u64,
            "replay snapshot restored"
        );
    }
    let mut snapshots =
        snapshot_path.map(|p| Snapshotter::new(p, Duration::from_secs_f64(rp.snapshot_every_s)));
    let mut insert_wait = Duration::ZERO;
    let mut sample_wait = Duration::ZERO;
    let mut last_stats = Instant::now();
    let mut seq = 0u64;
    let stats_every = Duration::from_millis(cfg.run.stats_interval_ms);
    tracing::info!(run = cfg.run.run_id, capacity = rp.capacity, strategy = ?rp.strategy, "replay ready");

    let mut running = true;
    while running {
        running = domain.keep_running();
        let mut progressed = false;

        // Episodes, one actor's inbox after the other. An inbox is emptied
        // whole (it holds at most `inbox` episodes per publisher) once its
        // local queue is empty; emptying whole keeps a second publisher on
        // the same inbox from starving behind the first.
        let mut took_any = false;
        let n = episodes.len();
        for _ in 0..n {
            let i = next_inbox;
            if local[i].is_empty() {
                // Bounded: the inbox's two publishers' worth, so a flood
                // on one inbox cannot keep replay from the rest of its work.
                for _ in 0..2 * cfg.replay.inbox_episodes {
                    match episodes[i].receive() {
                        Ok(Some(sample)) => {
                            took_any = true;
                            let h = sample.user_header();
                            match protocol::validate_episode(
                                h,
                                sample.payload(),
                                &dims,
                                cfg.run.run_id,
                            ) {
                                Ok(_) if h.flags & protocol::EPISODE_TEST != 0 => {} // scored, never stored
                                Ok(view) => match protocol::validate_actions(
                                    view.actions,
                                    spec.discrete_actions,
                                )
                                .and_then(|()| protocol::validate_values(&view, spec.value_bound))
                                {
                                    Ok(()) => local[i]
                                        .push_back((Episode::from_view(&view), Instant::now())),
                                    Err(r) => rejects.record("episode", r),
                                },
                                Err(r) => rejects.record("episode", r),
                            }
                        }
                        Ok(None) => break,
                        Err(e) => {
                            tracing::warn!("episode receive failed: {e:?}");
                            break;
                        }
                    }
                }
            }
            let Some((ep, _)) = local[i].front() else {
                next_inbox = (i + 1) % n;
                continue;
            };
            if !limiter.can_insert(ep.steps) {
                break;
            }
            let (ep, since) = local[i].pop_front().expect("front exists");
            next_inbox = (i + 1) % n;
            insert_wait += since.elapsed();
            limiter.inserted(ep.steps);
            store.insert(ep);
            let last = store.episodes() - 1;
            store.for_each_relabeled_step(&mut rng, last, &relabel, |o, g| norm.add(o, g));
            progressed = true;
        }
        if took_any {
            // Room in the inbox again: actors blocked on a full one retry.
            let _ = wake_actors.notify();
        }

        // Batch requests: a few a poll, and only as many waiting as a
        // learner keeps in flight (with room), so a flood neither starves
        // the loop nor grows the queue.
        for _ in 0..MAX_PENDING {
            match requests.receive() {
                Ok(Some(s)) => {
                    match protocol::validate_request(
                        s.payload(),
                        cfg.run.run_id,
                        cfg.run.learner_id,
                        max_batch,
                    ) {
                        Ok(()) if pending.len() >= MAX_PENDING => {
                            rejects.record("batch request", protocol::Reject::Range)
                        }
                        Ok(()) => pending.push_back(Pending {
                            req: *s.payload(),
                            since: Instant::now(),
                        }),
                        Err(r) => rejects.record("batch request", r),
                    }
                }
                Ok(None) => break,
                Err(e) => {
                    tracing::warn!("request receive failed: {e:?}");
                    break;
                }
            }
        }
        while let Some(p) = pending.front() {
            let b = p.req.batch_size as usize;
            if !limiter.can_sample(b) {
                break;
            }
            let p = pending.pop_front().expect("front exists");
            sample_wait += p.since.elapsed();
            let header = BatchHeader {
                protocol_version: PROTOCOL_VERSION,
                batch_size: b as u32,
                run_id: cfg.run.run_id,
                seq: p.req.seq,
                request_sent_ns: p.req.sent_ns,
                env_steps: store.inserted_transitions(),
                episodes: store.inserted_episodes,
                stored: store.len() as u64,
                obs_dim: dims.obs as u32,
                goal_dim: dims.goal as u32,
                act_dim: dims.act as u32,
                payload_len: protocol::batch_len(&dims, b) as u32,
            };
            let sent = transport::send_slice_with(
                &batches,
                header,
                protocol::batch_len(&dims, b),
                |buf| {
                    let (mut out, norm_out) = BatchOut::split(&dims, b, buf);
                    store.sample_batch(&mut rng, b, &relabel, &reward, &mut out);
                    norm.write(norm_out);
                },
            )?;
            limiter.sampled(b);
            sampled += b as u64;
            served += 1;
            if !matches!(sent, Delivery::Delivered(_)) {
                dropped_batches += 1;
            }
            let _ = wake_learner.notify();
            progressed = true;
        }

        // Also once more on the way out, so that the run's totals are exact.
        if last_stats.elapsed() >= stats_every || !running {
            last_stats = Instant::now();
            let mut v = [0.0; STATS_VALUES];
            v[rs::INSERTED_TRANSITIONS] = store.inserted_transitions() as f64;
            v[rs::INSERTED_EPISODES] = store.inserted_episodes as f64;
            v[rs::STORED_TRANSITIONS] = store.len() as f64;
            v[rs::EVICTED_EPISODES] = store.evicted_episodes as f64;
            v[rs::SAMPLED_TRANSITIONS] = sampled as f64;
            v[rs::BATCHES_SERVED] = served as f64;
            v[rs::REJECTED] = rejects.total() as f64;
            v[rs::QUEUE_DEPTH] = local.iter().map(VecDeque::len).sum::<usize>() as f64;
            v[rs::INSERT_WAIT_S] = insert_wait.as_secs_f64();
            v[rs::SAMPLE_WAIT_S] = sample_wait.as_secs_f64();
            v[rs::PENDING_REQUESTS] = pending.len() as f64;
            v[rs::DROPPED_BATCHES] = dropped_batches as f64;
            if let Some(s) = &snapshots {
                v[rs::SNAPSHOTS] = s.written as f64;
                v[rs::SNAPSHOT_FAILURES] = s.failed as f64;
            }
            v[rs::RESTORED_TRANSITIONS] = restored_transitions as f64;
            seq += 1;
            let _ = transport::send_value(
                &stats,
                transport::stats_msg(cfg.run.run_id, Source::Replay, 0, seq, v),
            );
        }

        let counters = Counters {
            sampled,
            served,
            dropped_batches,
        };
        let encode = || snapshot::encode(cfg.run.run_id, &store, &norm, &limiter, &counters);
        if let Some(s) = &mut snapshots {
            if running {
                s.tick(encode);
            } else {
                s.finish(encode)?;
            }
        }

        if !progressed && running {
            transport::wait_for(&wake, Duration::from_millis(50));
        }
    }
    tracing::info!(
        inserted = store.inserted_transitions(),
        episodes = store.inserted_episodes,
        sampled,
        rejected = rejects.total(),
        "replay stopping"
    );
    Ok(())
}
