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
    decode(TensorFile::open(path)?, path)
}

/// [`load`] of bytes already read (`path` names them in errors).
pub fn load_bytes(path: &Path, bytes: Vec<u8>) -> Result<Loaded> {
    decode(TensorFile::from_bytes(path, bytes)?, path)
}

fn decode(f: TensorFile, path: &Path) -> Result<Loaded> {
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
        || sizes.iter().any(|&n| n == 0 || n > 1 << 16)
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
    let finite = |v: &[f32]| v.iter().all(|x| x.is_finite());
    let stds_positive = os.iter().chain(&gs).all(|s| s.is_finite() && *s > 0.0);
    if !(finite(&weights) && finite(&om) && finite(&gm) && stds_positive) {
        anyhow::bail!(
            "checkpoint {} holds weights or a normaliser that are not finite",
            path.display()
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

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Written once (a file write with its fsyncs), copied for each case.
    fn checkpoint_bytes() -> Vec<u8> {
        static BYTES: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
        BYTES.get_or_init(write_checkpoint).clone()
    }

    fn write_checkpoint() -> Vec<u8> {
        let sizes = [3, 4, 1];
        let weights: Vec<f32> = (0..crate::net::n_weights(&sizes))
            .map(|i| i as f32 / 7.0)
            .collect();
        let norm = [0.0, 0.5, 1.0, 2.0, 0.1, 3.0];
        let dir = std::env::temp_dir().join(format!("hs-policy-ckpt-{}", std::process::id()));
        let path = dir.join("policy.safetensors");
        Checkpoint {
            head: crate::net::Head::Tanh,
            sizes: &sizes,
            layout_hash: 9,
            version: 4,
            env_steps: 100,
            updates: 8,
            norm: &norm,
            obs_dim: 2,
            weights: &weights,
        }
        .save(&path)
        .unwrap();
        let bytes = std::fs::read(&path).unwrap();
        std::fs::remove_dir_all(dir).unwrap();
        bytes
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(10_000))]

        /// Cut short or with a byte changed anywhere, a policy checkpoint
        /// is refused or read back unchanged; never a panic.
        #[test]
        fn a_damaged_policy_checkpoint_is_refused_never_a_panic(
            at in any::<prop::sample::Index>(),
            xor in 1u8..,
            truncate in any::<bool>(),
        ) {
            let good = load_bytes(Path::new("p"), checkpoint_bytes()).unwrap();
            let mut bytes = checkpoint_bytes();
            let i = at.index(bytes.len());
            if truncate {
                bytes.truncate(i);
            } else {
                bytes[i] ^= xor;
            }
            if let Ok(l) = load_bytes(Path::new("p"), bytes) {
                prop_assert!(!truncate);
                prop_assert_eq!(l, good);
            }
        }

        /// Metadata forged with a checksum to match: refused where it
        /// contradicts the tensors, never a panic.
        #[test]
        fn forged_policy_metadata_is_refused_never_a_panic(
            key in prop::sample::select(vec!["kind", "sizes", "layout_hash", "version", "env_steps"]),
            value in "[\\[\\], 0-9a-z-]{0,24}",
        ) {
            let bytes = tensorfile::rewrite_meta(&checkpoint_bytes(), |m| {
                m.insert(key.to_string(), value.clone());
            })
            .unwrap();
            if let Ok(l) = load_bytes(Path::new("p"), bytes) {
                prop_assert_eq!(l.weights.len(), crate::net::n_weights(&l.sizes));
                prop_assert_eq!(l.sizes[0], l.obs_dim + l.goal_dim);
            }
        }
    }
}
