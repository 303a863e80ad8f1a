//! The learner process: keeps batch requests in flight, trains on what the
//! replay service sends, publishes policy snapshots, ends the run when the
//! environment-step budget is spent.

use anyhow::{Result, bail};
use iceoryx2::port::update_connections::UpdateConnections;
use policy::snapshot::{PolicyOut, SnapshotInfo};
use protocol::transport::{self, Delivery, Domain};
use protocol::{
    BatchRequest, PROTOCOL_VERSION, RejectCounter, RunConfig, STATS_VALUES, Source,
    learner_stats as ls,
};
use std::time::{Duration, Instant};

/// The training state at `path`, when there is one of this run that fits
/// this configuration; a state of another run is left alone (and will be
/// overwritten), one that does not fit is an error.
fn restorable(
    cfg: &RunConfig,
    layout: u64,
    path: &std::path::Path,
) -> Result<Option<crate::checkpoint::LearnerState>> {
    if !path.exists() {
        return Ok(None);
    }
    let st = crate::checkpoint::LearnerState::load(path)?;
    if st.run_id != cfg.run.run_id {
        tracing::warn!(
            path = %path.display(),
            "learner state of another run (id {}): starting afresh",
            st.run_id
        );
        return Ok(None);
    }
    if st.algo != cfg.learner.algo.name() || st.layout_hash != layout {
        bail!(
            "{} holds a {} learner of another network layout than this run's {}",
            path.display(),
            st.algo,
            cfg.learner.algo
        );
    }
    Ok(Some(st))
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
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
pub fn run(
    cfg: &RunConfig,
    checkpoints: Option<&std::path::Path>,
    env_steps_seen: u64,
) -> Result<()> {
    let protocol::RunShape { spec, dims } = cfg.shape();
    let l = &cfg.learner;
    let mut algo = crate::algo::build(cfg, policy::device(cfg)?)?;
    let sizes = algo.policy_sizes().to_vec();
    let layout = crate::nets::layout_hash(algo.head().name(), &sizes);
    let n_weights = crate::nets::n_weights(&sizes);

    let domain = Domain::join(&cfg.domain(), cfg.run.run_id, "learner")?;
    let policy = PolicyOut {
        publisher: domain.policy_publisher(protocol::policy_len(&dims, n_weights))?,
        run_id: cfg.run.run_id,
        learner_id: cfg.run.learner_id,
        dims,
        layout_hash: layout,
    };
    let requests = domain.request_publisher()?;
    let batches = domain.batch_subscriber()?;
    let stats = domain.stats_publisher()?;
    let wake = domain.listener(transport::LEARNER_WAKE)?;
    let wake_replay = domain.notifier(transport::REPLAY_WAKE)?;
    let wake_actors = domain.notifier(transport::ACTOR_WAKE)?;

    let mut norm = crate::nets::identity_norm(dims.obs, dims.goal);
    let mut version = 0u64;
    let mut env_steps = 0u64;
    let state_path = checkpoints.map(|d| d.join(protocol::run_folder::LEARNER_STATE));
    if let Some(path) = &state_path
        && let Some(st) = restorable(cfg, layout, path)?
    {
        algo.restore(&st.nets, st.updates)?;
        norm.copy_from_slice(&st.norm);
        env_steps = st.env_steps;
        // The learner that wrote this state may have published up to one
        // interval's snapshots after it (and one more): start above them,
        // or actors would ignore the restored policy as old.
        version = st.version + cfg.restore_version_jump();
        tracing::info!(
            path = %path.display(),
            updates = st.updates,
            env_steps,
            version,
            "learner state restored"
        );
    }
    policy.send(
        SnapshotInfo {
            version,
            env_steps,
            updates: algo.updates(),
            final_: false,
        },
        &norm,
        algo.policy_weights(),
    )?;
    let _ = wake_actors.notify();
    tracing::info!(
        run = cfg.run.run_id,
        weights = n_weights,
        version,
        "learner ready, policy published"
    );
    let save_state = |nets: Vec<crate::nets::NetState>,
                      updates,
                      version,
                      env_steps,
                      norm: &[f32]|
     -> Result<()> {
        let Some(path) = &state_path else {
            return Ok(());
        };
        crate::checkpoint::LearnerState {
            algo: l.algo.to_string(),
            run_id: cfg.run.run_id,
            layout_hash: layout,
            version,
            env_steps,
            updates,
            norm: norm.to_vec(),
            nets,
        }
        .save(path)
    };
    let mut guard = crate::guard::Guard::new(algo.as_ref())?;
    let bounds = protocol::BatchBounds {
        discrete_actions: spec.discrete_actions,
        reward_range: spec.reward_range,
        value_bound: spec.value_bound,
    };

    // Where the env-step count stood when this learner began, and how many
    // transitions replay has sampled for it since (a restored learner's
    // predecessor may have taken one checkpoint interval of batches more):
    // together they bound the env steps a batch can truthfully claim.
    let env_steps_base = env_steps.max(env_steps_seen);
    let mut sampled = if env_steps_base > 0 {
        l.checkpoint_every * l.batch_size as u64
    } else {
        0
    } + ((l.prefetch + transport::BATCH_INBOX) * l.batch_size) as u64;
    let mut rejects = RejectCounter::default();
    let mut in_flight = 0usize;
    let mut seq = 0u64;
    let mut last_batch = Instant::now();
    let mut waited = Duration::ZERO;
    let mut latencies: Vec<f64> = Vec::with_capacity(1024);
    let (mut loss_sum, mut actor_loss_sum, mut q_sum, mut n_sum) = (0.0f64, 0.0f64, 0.0f64, 0u64);
    let (mut last_loss, mut last_actor_loss, mut last_q) = (0.0, 0.0, 0.0);
    let mut last_stats = Instant::now();
    let mut stats_seq = 0u64;
    let stats_every = Duration::from_millis(cfg.run.stats_interval_ms);
    let mut finished = false;

    while domain.keep_running() && !finished {
        while in_flight < l.prefetch {
            let req = BatchRequest {
                protocol_version: PROTOCOL_VERSION,
                batch_size: l.batch_size as u32,
                run_id: cfg.run.run_id,
                learner_id: cfg.run.learner_id,
                seq,
                sent_ns: protocol::now_ns(),
            };
            seq += 1;
            if transport::send_value(&requests, req)? != Delivery::Delivered(1) {
                // No replay service (yet): nothing is in flight; ask again after a wait.
                break;
            }
            in_flight += 1;
            let _ = wake_replay.notify();
        }

        let mut got = false;
        // Bounded: a stream of rejected batches cannot keep the learner from
        // its signals and stats.
        for _ in 0..2 * transport::BATCH_INBOX {
            let Some(sample) = batches
                .receive()
                .map_err(|e| anyhow::anyhow!("batch receive: {e:?}"))?
            else {
                break;
            };
            in_flight = in_flight.saturating_sub(1);
            got = true;
            last_batch = Instant::now();
            let h = *sample.user_header();
            let view = match protocol::validate_batch(
                &h,
                sample.payload(),
                &dims,
                cfg.run.run_id,
                l.batch_size,
            ) {
                Ok(v) => v,
                Err(r) => {
                    rejects.record("batch", r);
                    continue;
                }
            };
            if let Err(r) = protocol::validate_batch_values(&view, &bounds) {
                rejects.record("batch", r);
                continue;
            }
            // The env-step count replay can have reached by now; past it the
            // batch would end the run early (or never).
            if h.env_steps > env_steps_base + cfg.env_step_reach(sampled) {
                rejects.record("batch", protocol::Reject::Range);
                continue;
            }
            sampled += l.batch_size as u64;
            if latencies.len() == latencies.capacity() {
                latencies.clear();
            }
            latencies.push(protocol::now_ns().saturating_sub(h.request_sent_ns) as f64 / 1e6);
            norm.copy_from_slice(view.norm);
            env_steps = env_steps.max(h.env_steps);
            let s = algo.update(&view);
            if s.skipped {
                // No weight moved; the schedule below waits for a real update.
                guard.skipped_update(algo.as_mut())?;
                continue;
            }
            guard.good_update();
            loss_sum += s.loss as f64;
            actor_loss_sum += s.actor_loss as f64;
            q_sum += s.mean_q as f64;
            n_sum += 1;
            if algo.updates().is_multiple_of(l.target_update_every) {
                algo.update_target();
            }
            // Before this update's snapshot, so a restored learner's
            // versions start above every one sent after the state.
            // A state that cannot be written costs a restart its progress,
            // not the run: warn and train on.
            // Only a finite state is kept, in memory as the good one to go
            // back to and on disk.
            if l.checkpoint_every > 0 && algo.updates().is_multiple_of(l.checkpoint_every) {
                let (nets, updates) = (algo.state(), algo.updates());
                if guard.checkpoint(algo.as_mut(), &nets, updates)?
                    && let Err(e) = save_state(nets, updates, version, env_steps, &norm)
                {
                    tracing::warn!("learner state not saved: {e:#}");
                }
            }
            if algo.updates().is_multiple_of(l.publish_every) && guard.policy_ok(algo.as_mut())? {
                version += 1;
                policy.send(
                    SnapshotInfo {
                        version,
                        env_steps,
                        updates: algo.updates(),
                        final_: false,
                    },
                    &norm,
                    algo.policy_weights(),
                )?;
                let _ = wake_actors.notify();
            }
            if env_steps >= cfg.run.total_env_steps {
                finished = true;
                break;
            }
            if in_flight < l.prefetch {
                break; // top the requests up before training on
            }
        }

        if last_stats.elapsed() >= stats_every || finished {
            last_stats = Instant::now();
            // Hands the newest snapshot (history) to actors that joined since
            // the last send; without it a late joiner waits for the next one.
            if let Err(e) = policy.publisher.update_connections() {
                tracing::warn!("policy connections: {e:?}");
            }
            let _ = wake_actors.notify();
            if n_sum > 0 {
                last_loss = loss_sum / n_sum as f64;
                last_actor_loss = actor_loss_sum / n_sum as f64;
                last_q = q_sum / n_sum as f64;
                (loss_sum, actor_loss_sum, q_sum, n_sum) = (0.0, 0.0, 0.0, 0);
            }
            let mut sorted = latencies.clone();
            sorted.sort_by(|a, b| a.total_cmp(b));
            let mut v = [0.0; STATS_VALUES];
            v[ls::UPDATES] = algo.updates() as f64;
            v[ls::POLICY_VERSION] = version as f64;
            v[ls::LOSS] = last_loss;
            v[ls::MEAN_Q] = last_q;
            v[ls::ACTOR_LOSS] = last_actor_loss;
            v[ls::ENV_STEPS] = env_steps as f64;
            v[ls::REJECTED] = rejects.total() as f64;
            v[ls::WAIT_S] = waited.as_secs_f64();
            v[ls::BATCH_LATENCY_P50_MS] = percentile(&sorted, 0.5);
            v[ls::BATCH_LATENCY_P99_MS] = percentile(&sorted, 0.99);
            v[ls::NONFINITE_SKIPPED] = guard.skipped as f64;
            v[ls::ROLLBACKS] = guard.rollbacks as f64;
            stats_seq += 1;
            let _ = transport::send_value(
                &stats,
                transport::stats_msg(cfg.run.run_id, Source::Learner, 0, stats_seq, v),
            );
        }

        if !got && !finished {
            let t = Instant::now();
            transport::wait_for(&wake, Duration::from_millis(100));
            waited += t.elapsed();
            // Requests die with a restarted replay service: ask again.
            if last_batch.elapsed() > Duration::from_secs(5) && in_flight > 0 {
                in_flight = 0;
                last_batch = Instant::now();
            }
        }
    }

    if finished {
        // The final policy and state are finite: the last good ones if need be.
        guard.policy_ok(algo.as_mut())?;
        version += 1;
        policy.send(
            SnapshotInfo {
                version,
                env_steps,
                updates: algo.updates(),
                final_: true,
            },
            &norm,
            algo.policy_weights(),
        )?;
        let _ = wake_actors.notify();
        tracing::info!(
            env_steps,
            updates = algo.updates(),
            version,
            "budget spent, final policy published"
        );
        let (nets, updates) = (algo.state(), algo.updates());
        if guard.checkpoint(algo.as_mut(), &nets, updates)?
            && let Err(e) = save_state(nets, updates, version, env_steps, &norm)
        {
            tracing::warn!("learner state not saved: {e:#}");
        }
        if let Some(dir) = checkpoints {
            let path = dir.join(protocol::run_folder::FINAL_POLICY);
            let updates = algo.updates();
            crate::checkpoint::Checkpoint {
                head: algo.head(),
                sizes: &sizes,
                layout_hash: layout,
                version,
                env_steps,
                updates,
                norm: &norm,
                obs_dim: dims.obs,
                weights: algo.policy_weights(),
            }
            .save(&path)?;
            tracing::info!(path = %path.display(), "checkpoint written");
        }
        // Give subscribers a moment to take the final snapshot before the publisher goes.
        domain.sleep(Duration::from_millis(500));
    }
    Ok(())
}
