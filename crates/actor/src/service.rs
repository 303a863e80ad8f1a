//! The actor and evaluator processes.

use crate::stepper::{Explore, Finished, Stepper};
use anyhow::Result;
use policy::snapshot::PolicyIn;
use protocol::transport::{self, Delivery, Domain, SliceSubscriber};
use protocol::{
    Dims, PolicyHeader, RejectCounter, RunConfig, STATS_VALUES, Source, actor_stats as st,
    eval_stats as ev,
};
use std::collections::VecDeque;
use std::time::{Duration, Instant};

fn setup(
    cfg: &RunConfig,
    name: &str,
) -> Result<(Domain, Dims, PolicyIn, SliceSubscriber<PolicyHeader>)> {
    let (dims, net) = policy::acting_net(cfg)?;
    let domain = Domain::join(&cfg.domain(), cfg.run.run_id, name)?;
    let sub = domain.policy_subscriber()?;
    Ok((domain, dims, PolicyIn::new(net), sub))
}

fn envs(cfg: &RunConfig, n: usize) -> Vec<Box<dyn sim::GoalEnv>> {
    (0..n).map(|_| cfg.env.kind.make(cfg.env.bits)).collect()
}

/// A training actor: explores, publishes every episode, waits when replay is
/// full. `incarnation` counts the launcher's restarts of this actor.
pub fn run_actor(cfg: &RunConfig, id: u32, incarnation: u32) -> Result<()> {
    let (domain, dims, mut cur, policy_sub) = setup(cfg, &format!("actor-{id}"))?;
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
    let stats = domain.stats_publisher()?;
    let wake = domain.listener(transport::ACTOR_WAKE)?;
    let wake_replay = domain.notifier(transport::REPLAY_WAKE)?;
    let seed = crate::seeds::training_stream(cfg.run.seed, id, incarnation);
    let mut stepper = Stepper::new(
        envs(cfg, cfg.run.envs_per_actor),
        dims,
        cfg.run.run_id,
        id,
        seed,
        false,
    );
    let mut rejects = RejectCounter::default();
    let mut pending: VecDeque<Finished> = VecDeque::new();
    let mut finished = Vec::new();
    let (mut episodes, mut successes, mut published) = (0u64, 0u64, 0u64);
    let mut blocked = Duration::ZERO;
    let mut last_stats = Instant::now();
    let mut seq = 0u64;
    let stats_every = Duration::from_millis(cfg.run.stats_interval_ms);
    tracing::info!(
        id,
        envs = stepper.len(),
        "actor waiting for the first policy"
    );

    let mut running = true;
    while running {
        cur.poll(&policy_sub, &dims, cfg, &mut rejects)?;
        running = domain.keep_running() && !cur.is_final();
        if cur.is_final() {
            tracing::info!(id, "final policy received; actor done");
        }
        let Some(version) = cur.version() else {
            transport::wait_for(&wake, Duration::from_millis(100));
            continue;
        };

        if !running {
            // fall through to the last stats message
        } else if let Some(ep) = pending.front() {
            match transport::send_slice(&publisher, ep.header, &ep.payload)? {
                Delivery::Delivered(_) => {
                    pending.pop_front();
                    published += 1;
                    let _ = wake_replay.notify();
                }
                Delivery::Full | Delivery::NoReceiver => {
                    // Backpressure: keep the episode and wait for replay to make room.
                    let t = Instant::now();
                    transport::wait_for(&wake, Duration::from_millis(50));
                    blocked += t.elapsed();
                }
            }
        } else {
            let explore = Explore {
                random_eps: cfg.actor.random_eps,
                noise_std: cfg.actor.noise_std,
            };
            stepper.step(&mut cur.net, version, explore, &mut finished, true);
            for f in finished.drain(..) {
                episodes += 1;
                successes += f.success as u64;
                pending.push_back(f);
            }
        }

        if last_stats.elapsed() >= stats_every || !running {
            last_stats = Instant::now();
            let mut v = [0.0; STATS_VALUES];
            v[st::ENV_STEPS] = stepper.env_steps as f64;
            v[st::EPISODES] = episodes as f64;
            v[st::SUCCESSES] = successes as f64;
            v[st::POLICY_VERSION] = version as f64;
            v[st::REJECTED] = rejects.total() as f64;
            v[st::BLOCKED_S] = blocked.as_secs_f64();
            v[st::PUBLISHED] = published as f64;
            v[st::POLICY_LATENCY_MS] = cur.latency_ms;
            seq += 1;
            let _ = transport::send_value(
                &stats,
                transport::stats_msg(cfg.run.run_id, Source::Actor, id, seq, v),
            );
        }
    }
    Ok(())
}

/// The evaluator: at every epoch boundary the policy crosses, plays
/// `eval_episodes` deterministic episodes, drawn fresh for that epoch from
/// the test seeds, and reports the share whose final step is a success.
/// Exits after the final policy.
pub fn run_evaluator(cfg: &RunConfig) -> Result<()> {
    let (domain, dims, mut cur, policy_sub) = setup(cfg, "evaluator")?;
    let stats = domain.stats_publisher()?;
    let wake = domain.listener(transport::ACTOR_WAKE)?;
    let mut stepper = Stepper::new(
        envs(cfg, 1),
        dims,
        cfg.run.run_id,
        u32::MAX,
        cfg.run.seed,
        true,
    );
    let mut rejects = RejectCounter::default();
    let mut next_epoch = 1u64;
    let mut seq = 0u64;
    let mut done = Vec::new();
    let mut episodes = 0u64;
    while domain.keep_running() {
        cur.poll(&policy_sub, &dims, cfg, &mut rejects)?;
        let Some(version) = cur.version() else {
            transport::wait_for(&wake, Duration::from_millis(100));
            continue;
        };
        let epoch = cur.env_steps() / cfg.run.epoch_env_steps;
        if epoch < next_epoch && !cur.is_final() {
            transport::wait_for(&wake, Duration::from_millis(100));
            continue;
        }
        let mut wins = 0usize;
        for i in 0..cfg.run.eval_episodes {
            stepper.reset_all(&[crate::seeds::test_episode(cfg.run.seed, epoch, i as u64)]);
            done.clear();
            while done.is_empty() {
                stepper.step(&mut cur.net, version, Explore::NONE, &mut done, false);
            }
            wins += done[0].success as usize;
            episodes += 1;
        }
        let rate = wins as f64 / cfg.run.eval_episodes as f64;
        let mut v = [0.0; STATS_VALUES];
        v[ev::EPOCH] = epoch as f64;
        v[ev::ENV_STEPS] = cur.env_steps() as f64;
        v[ev::SUCCESS_RATE] = rate;
        v[ev::POLICY_VERSION] = version as f64;
        v[ev::EPISODES] = episodes as f64;
        v[ev::FINAL] = cur.is_final() as u8 as f64;
        v[ev::REJECTED] = rejects.total() as f64;
        v[ev::UPDATES] = cur.updates() as f64;
        seq += 1;
        transport::send_value(
            &stats,
            transport::stats_msg(cfg.run.run_id, Source::Evaluator, 0, seq, v),
        )?;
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
