//! A trained policy's episode as a PNG sheet: what the agent does.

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
