//! A trained arm policy scored on many fresh test episodes after its run:
//! a tighter figure than an epoch's 50 episodes, and, for PickAndPlace,
//! split by where the goal lies, which tells pushing from carrying; for
//! every object task, split by how far the goal starts from the object,
//! which tells a short push or strike from a long one.

use anyhow::{Result, bail};
use protocol::config::EnvKind;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Successes among some episodes, with a 95 % interval for the rate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Share {
    pub episodes: usize,
    pub successes: usize,
    pub success: f64,
    /// Wilson score interval: sound near 0 and 1, where the normal one is not.
    pub interval_95: [f64; 2],
}

impl Share {
    pub fn of(successes: usize, episodes: usize) -> Share {
        let (n, z) = (episodes as f64, 1.96_f64);
        if episodes == 0 {
            return Share {
                episodes,
                successes,
                success: 0.0,
                interval_95: [0.0, 1.0],
            };
        }
        let p = successes as f64 / n;
        let centre = (p + z * z / (2.0 * n)) / (1.0 + z * z / n);
        let half = z / (1.0 + z * z / n) * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt();
        Share {
            episodes,
            successes,
            success: p,
            interval_95: [(centre - half).max(0.0), (centre + half).min(1.0)],
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Evaluation {
    /// The task's name, or a Gymnasium run's env id.
    pub task: String,
    pub run_seed: u64,
    pub all: Share,
    /// Present when some goals lay on the table and some in the air.
    pub goal_on_the_table: Option<Share>,
    pub goal_in_the_air: Option<Share>,
    /// Object tasks: by the goal's distance from the object at reset, in the
    /// table plane, in bins of `DISTANCE_BIN_CM`; bins no episode fell in are left out.
    pub by_goal_distance: Option<Vec<DistanceBin>>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DistanceBin {
    pub from_m: f64,
    pub to_m: f64,
    #[serde(flatten)]
    pub share: Share,
}

pub const DISTANCE_BIN_CM: usize = 10;

/// The goal's distance from the object in the table plane (x, y); an
/// object task's achieved goal is the object's position.
fn goal_distance(obs: &sim::Obs) -> f64 {
    let object = &obs.achieved_goal[..2];
    let goal = &obs.desired_goal[..2];
    (goal[0] as f64 - object[0] as f64).hypot(goal[1] as f64 - object[1] as f64)
}

/// The bin of a distance in metres: `floor(distance / DISTANCE_BIN_CM cm)`.
fn distance_bin(distance_m: f64) -> usize {
    (distance_m * 100.0 / DISTANCE_BIN_CM as f64) as usize
}

/// (episodes, successes) per bin as the non-empty bins; bounds in metres
/// made by one division, so that they print as 0.3, not 0.30000000000000004.
fn distance_bins(counts: &[(usize, usize)]) -> Vec<DistanceBin> {
    counts
        .iter()
        .enumerate()
        .filter(|(_, c)| c.0 > 0)
        .map(|(i, &(episodes, successes))| DistanceBin {
            from_m: (i * DISTANCE_BIN_CM) as f64 / 100.0,
            to_m: ((i + 1) * DISTANCE_BIN_CM) as f64 / 100.0,
            share: Share::of(successes, episodes),
        })
        .collect()
}

/// Plays `episodes` deterministic episodes of the checkpoint's policy from
/// the run's checkpoint test stream (fresh against training and every
/// epoch's test episodes); an episode counts as a success when its final
/// step is one, as in the evaluator.
pub fn evaluate_policy(config: &Path, checkpoint: &Path, episodes: usize) -> Result<Evaluation> {
    let cfg = crate::trained::run_config(config)?;
    evaluate_policy_with(&cfg, checkpoint, episodes, &|training| {
        crate::service::native_env(&cfg, training)
    })
}

/// [`evaluate_policy`] over the environments `make` makes: the simulator's,
/// or a Gymnasium env's through the Python bridge (`python -m
/// hindsight.actor --evaluate`). Played as the evaluator plays (greedy
/// actions, one episode at a time).
pub fn evaluate_policy_with(
    cfg: &protocol::RunConfig,
    checkpoint: &Path,
    episodes: usize,
    make: crate::service::MakeEnv,
) -> Result<Evaluation> {
    if episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let mut net = crate::trained::load_net(cfg, checkpoint)?;
    let mut stepper = crate::service::test_stepper(cfg, cfg.shape().dims, make)?;
    let splits = has_object(cfg);
    // (episodes, successes) with the goal on the table, then in the air.
    let mut by_goal = [(0usize, 0usize); 2];
    let mut by_distance: Vec<(usize, usize)> = Vec::new();
    for i in 0..episodes as u64 {
        let seed = crate::seeds::checkpoint_test_episode(cfg.run.seed, i);
        stepper.reset_all(&[seed]);
        let at_reset = stepper.obs(0);
        let side = &mut by_goal[(splits && goal_in_the_air(at_reset)) as usize];
        let bin = splits.then(|| distance_bin(goal_distance(at_reset)));
        let success = crate::service::play_greedy(&mut stepper, &mut net, 0);
        side.0 += 1;
        side.1 += success as usize;
        if let Some(bin) = bin {
            if by_distance.len() <= bin {
                by_distance.resize(bin + 1, (0, 0));
            }
            by_distance[bin].0 += 1;
            by_distance[bin].1 += success as usize;
        }
    }
    let [table, air] = by_goal;
    let split = table.0 > 0 && air.0 > 0;
    Ok(Evaluation {
        task: match cfg.env.kind.native().and_then(sim::Task::of) {
            Some(task) => task.name().to_string(),
            None if cfg.env.kind == EnvKind::Gymnasium => cfg.env.id.clone(),
            None => cfg.env.kind.to_string(),
        },
        run_seed: cfg.run.seed,
        all: Share::of(table.1 + air.1, episodes),
        goal_on_the_table: split.then(|| Share::of(table.1, table.0)),
        goal_in_the_air: split.then(|| Share::of(air.1, air.0)),
        by_goal_distance: splits.then(|| distance_bins(&by_distance)),
    })
}

/// Whether the goal is an object's position, which the splits are about:
/// our object tasks, and a Gymnasium env with 3-D goals and more to observe
/// than the gripper (Fetch's Push, Slide and PickAndPlace, not Reach).
fn has_object(cfg: &protocol::RunConfig) -> bool {
    match (cfg.env.kind.native().and_then(sim::Task::of), cfg.env.spec) {
        (Some(task), _) => task.has_object(),
        (None, Some(spec)) => {
            cfg.env.kind == EnvKind::Gymnasium && spec.goal_dim == 3 && spec.obs_dim > 10
        }
        (None, None) => false,
    }
}

/// The goal above the object as it rests at reset (the achieved goal of
/// an object task is the object's position).
fn goal_in_the_air(obs: &sim::Obs) -> bool {
    obs.desired_goal[2] > obs.achieved_goal[2] + 0.001
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_interval_brackets_the_rate_and_stays_inside_0_1() {
        let s = Share::of(50, 100);
        assert!((s.interval_95[0] - 0.404).abs() < 0.002, "{s:?}");
        assert!((s.interval_95[1] - 0.596).abs() < 0.002, "{s:?}");
        let all = Share::of(100, 100);
        assert!((all.interval_95[1] - 1.0).abs() < 1e-12, "{all:?}");
        assert!(
            all.interval_95[0] > 0.95 && all.interval_95[0] < 0.97,
            "{all:?}"
        );
        let none = Share::of(0, 20);
        assert_eq!(none.interval_95[0], 0.0);
        assert!(none.interval_95[1] > 0.1, "{none:?}");
    }

    #[test]
    fn goal_distance_is_in_the_table_plane_and_bins_skip_the_empty() {
        let mut obs = sim::Obs {
            observation: vec![0.0; 25],
            achieved_goal: vec![0.0; 3],
            desired_goal: vec![0.0; 3],
        };
        obs.achieved_goal.copy_from_slice(&[1.0, 0.5, 0.42]);
        // 0.3 m ahead and 0.4 m to the side, lifted: 0.5 m in the plane.
        obs.desired_goal.copy_from_slice(&[1.3, 0.9, 0.7]);
        assert!((goal_distance(&obs) - 0.5).abs() < 1e-6);
        let bins = distance_bins(&[(3, 1), (0, 0), (2, 2)]);
        assert_eq!(bins.len(), 2);
        assert_eq!((bins[0].from_m, bins[0].to_m), (0.0, 0.1));
        assert_eq!(bins[0].share.successes, 1);
        assert_eq!((bins[1].from_m, bins[1].to_m), (0.2, 0.3));
        assert_eq!(
            (distance_bin(0.0), distance_bin(0.0999), distance_bin(0.31)),
            (0, 0, 3)
        );
        assert_eq!(bins[1].share.episodes, 2);
    }
}
