//! Policy checkpoints as safetensors: readable from numpy or PyTorch
//! (`safetensors.numpy.load_file`). Tensors: `weights` (flat, in the order
//! snapshots carry them), `obs_mean`, `obs_std`, `goal_mean`, `goal_std`;
//! metadata: network kind (`dqn` or `ddpg-actor`), layer sizes, layout hash,
//! policy version, env steps, updates.

use anyhow::{Context, Result};
use protocol::tensorfile::{self, Part, TensorFile};
use std::collections::HashMap;
use std::path::Path;

pub struct Checkpoint<'a> {
    pub head: crate::net::Head,
    pub sizes: &'a [usize],
    pub layout_hash: u64,
    pub version: u64,
    pub env_steps: u64,
    pub updates: u64,
    /// `obs_mean | obs_std | goal_mean | goal_std`.
    pub norm: &'a [f32],
    pub obs_dim: usize,
    pub weights: &'a [f32],
}

impl Checkpoint<'_> {
    pub fn save(&self, path: &Path) -> Result<()> {
        let o = self.obs_dim;
        let g = (self.norm.len() - 2 * o) / 2;
        let parts = [
            Part::f32s("weights", self.weights),
            Part::f32s("obs_mean", &self.norm[..o]),
            Part::f32s("obs_std", &self.norm[o..2 * o]),
            Part::f32s("goal_mean", &self.norm[2 * o..2 * o + g]),
            Part::f32s("goal_std", &self.norm[2 * o + g..]),
        ];
        let meta = HashMap::from([
            ("kind".to_string(), self.head.name().to_string()),
            ("sizes".to_string(), format!("{:?}", self.sizes)),
            ("layout_hash".to_string(), self.layout_hash.to_string()),
            ("version".to_string(), self.version.to_string()),
            ("env_steps".to_string(), self.env_steps.to_string()),
            ("updates".to_string(), self.updates.to_string()),
        ]);
        tensorfile::save(path, &parts, meta)
    }
}

/// A checkpoint read back: enough to rebuild the policy it holds.
#[derive(Debug, Clone, PartialEq)]
pub struct Loaded {
    pub head: crate::net::Head,
    pub sizes: Vec<usize>,
    pub layout_hash: u64,
    pub version: u64,
    pub env_steps: u64,
    /// `obs_mean | obs_std | goal_mean | goal_std`.
    pub norm: Vec<f32>,
    pub obs_dim: usize,
    pub goal_dim: usize,
    pub weights: Vec<f32>,
}

/// Reads a checkpoint written by [`Checkpoint::save`], checking that its
/// parts agree with each other.
pub fn load(path: &Path) -> Result<Loaded> {
    let f = TensorFile::open(path)?;
    let kind = f.meta("kind")?;
    let head = crate::net::Head::parse(kind)
        .ok_or_else(|| anyhow::anyhow!("checkpoint kind {kind:?} is unknown"))?;
    let sizes: Vec<usize> = f
        .meta("sizes")?
        .trim_matches(|c| c == '[' || c == ']')
        .split(',')
        .map(|v| v.trim().parse::<usize>())
        .collect::<Result<_, _>>()
        .context("checkpoint sizes are not a list of integers")?;
    let weights = f.f32s("weights")?;
    let (om, os) = (f.f32s("obs_mean")?, f.f32s("obs_std")?);
    let (gm, gs) = (f.f32s("goal_mean")?, f.f32s("goal_std")?);
    let (obs_dim, goal_dim) = (om.len(), gm.len());
    if sizes.len() < 2
        || sizes[0] != obs_dim + goal_dim
        || os.len() != obs_dim
        || gs.len() != goal_dim
        || weights.len() != crate::net::n_weights(&sizes)
    {
        anyhow::bail!(
            "checkpoint {} is inconsistent: sizes {sizes:?}, {} weights, {obs_dim} + {goal_dim} inputs",
            path.display(),
            weights.len()
        );
    }
    let num = |k: &str| f.num(k);
    Ok(Loaded {
        head,
        layout_hash: num("layout_hash")?,
        version: num("version")?,
        env_steps: num("env_steps")?,
        sizes,
        norm: [om, os, gm, gs].concat(),
        obs_dim,
        goal_dim,
        weights,
    })
}
