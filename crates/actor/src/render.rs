//! A trained policy's episodes as a PNG sheet or an animated GIF: what the agent does.

use crate::trained::TrainedArmPolicy;
use anyhow::{Context, Result};
use std::path::Path;

/// Plays one deterministic episode from `seed` with the policy in
/// `checkpoint` (trained by the run whose `config.toml` is given) and
/// writes the sheet to `out`; returns whether the episode ended in success.
pub fn render_policy(
    config: &Path,
    checkpoint: &Path,
    seed: u64,
    columns: usize,
    out: &Path,
) -> Result<bool> {
    let mut policy = TrainedArmPolicy::load(config, checkpoint)?;
    sim::render::render_episode(policy.task, seed, columns, out, |obs| policy.act(obs))
        .with_context(|| format!("cannot write {}", out.display()))
}

/// Plays `episodes` fresh test episodes (the checkpoint test stream that
/// `hindsight evaluate` scores from) with the policy in `checkpoint` and
/// writes them as one looping GIF to `out`; returns each episode's success.
pub fn animate_policy(
    config: &Path,
    checkpoint: &Path,
    episodes: usize,
    out: &Path,
) -> Result<Vec<bool>> {
    anyhow::ensure!(episodes > 0, "--episodes must be at least 1");
    let mut policy = TrainedArmPolicy::load(config, checkpoint)?;
    let seeds: Vec<u64> = (0..episodes as u64)
        .map(|i| crate::seeds::checkpoint_test_episode(policy.cfg.run.seed, i))
        .collect();
    sim::animate::animate_episodes(policy.task, &seeds, out, |obs| policy.act(obs))
        .with_context(|| format!("cannot write {}", out.display()))
}
