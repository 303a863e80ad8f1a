//! Policy checkpoints as safetensors: readable from numpy or PyTorch
//! (`safetensors.numpy.load_file`). Tensors: `weights` (flat, in the order
//! snapshots carry them), `obs_mean`, `obs_std`, `goal_mean`, `goal_std`;
//! metadata: network kind (`dqn` or `ddpg-actor`), layer sizes, layout hash,
//! policy version, env steps, updates.

use anyhow::{Context, Result};
use safetensors::tensor::{Dtype, TensorView};
use std::collections::HashMap;
use std::path::Path;

pub struct Checkpoint<'a> {
    pub head: crate::Head,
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

fn bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

impl Checkpoint<'_> {
    pub fn save(&self, path: &Path) -> Result<()> {
        let o = self.obs_dim;
        let g = (self.norm.len() - 2 * o) / 2;
        let parts: Vec<(&str, Vec<u8>, usize)> = vec![
            ("weights", bytes(self.weights), self.weights.len()),
            ("obs_mean", bytes(&self.norm[..o]), o),
            ("obs_std", bytes(&self.norm[o..2 * o]), o),
            ("goal_mean", bytes(&self.norm[2 * o..2 * o + g]), g),
            ("goal_std", bytes(&self.norm[2 * o + g..]), g),
        ];
        let views: Vec<(&str, TensorView)> = parts
            .iter()
            .map(|(n, b, len)| Ok((*n, TensorView::new(Dtype::F32, vec![*len], b)?)))
            .collect::<Result<_, safetensors::SafeTensorError>>()
            .map_err(|e| anyhow::anyhow!("{e:?}"))?;
        let meta = HashMap::from([
            ("kind".to_string(), self.head.name().to_string()),
            ("sizes".to_string(), format!("{:?}", self.sizes)),
            ("layout_hash".to_string(), self.layout_hash.to_string()),
            ("version".to_string(), self.version.to_string()),
            ("env_steps".to_string(), self.env_steps.to_string()),
            ("updates".to_string(), self.updates.to_string()),
        ]);
        let data =
            safetensors::serialize(views, Some(meta)).map_err(|e| anyhow::anyhow!("{e:?}"))?;
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir)?;
        }
        std::fs::write(path, data).with_context(|| format!("cannot write {}", path.display()))
    }
}

/// A checkpoint read back: enough to rebuild the policy it holds.
#[derive(Debug, Clone, PartialEq)]
pub struct Loaded {
    pub head: crate::Head,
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

fn floats(st: &safetensors::SafeTensors, name: &str) -> Result<Vec<f32>> {
    let t = st
        .tensor(name)
        .map_err(|e| anyhow::anyhow!("checkpoint has no tensor {name:?}: {e:?}"))?;
    if t.dtype() != Dtype::F32 {
        anyhow::bail!("checkpoint tensor {name:?} is {:?}, not F32", t.dtype());
    }
    Ok(t.data()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect())
}

/// Reads a checkpoint written by [`Checkpoint::save`], checking that its
/// parts agree with each other.
pub fn load(path: &Path) -> Result<Loaded> {
    let data = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let st = safetensors::SafeTensors::deserialize(&data)
        .map_err(|e| anyhow::anyhow!("{} is not a safetensors file: {e:?}", path.display()))?;
    let (_, meta) =
        safetensors::SafeTensors::read_metadata(&data).map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let meta = meta.metadata().clone().unwrap_or_default();
    let get = |k: &str| {
        meta.get(k)
            .cloned()
            .ok_or_else(|| anyhow::anyhow!("checkpoint metadata lacks {k:?}"))
    };
    let head = match get("kind")?.as_str() {
        "dqn" => crate::Head::QValues,
        "ddpg-actor" => crate::Head::Tanh,
        other => anyhow::bail!("checkpoint kind {other:?} is unknown"),
    };
    let sizes: Vec<usize> = get("sizes")?
        .trim_matches(|c| c == '[' || c == ']')
        .split(',')
        .map(|v| v.trim().parse::<usize>())
        .collect::<Result<_, _>>()
        .context("checkpoint sizes are not a list of integers")?;
    let weights = floats(&st, "weights")?;
    let (om, os) = (floats(&st, "obs_mean")?, floats(&st, "obs_std")?);
    let (gm, gs) = (floats(&st, "goal_mean")?, floats(&st, "goal_std")?);
    let (obs_dim, goal_dim) = (om.len(), gm.len());
    if sizes.len() < 2
        || sizes[0] != obs_dim + goal_dim
        || os.len() != obs_dim
        || gs.len() != goal_dim
        || weights.len() != crate::nets::n_weights(&sizes)
    {
        anyhow::bail!(
            "checkpoint {} is inconsistent: sizes {sizes:?}, {} weights, {obs_dim} + {goal_dim} inputs",
            path.display(),
            weights.len()
        );
    }
    let num = |k: &str| -> Result<u64> { get(k)?.parse().with_context(|| format!("metadata {k}")) };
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

    #[test]
    fn saved_checkpoint_reads_back() {
        let dir = std::env::temp_dir().join(format!("hs-ckpt-{}", std::process::id()));
        let path = dir.join("policy.safetensors");
        let norm = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0];
        let weights = [0.5f32; 4];
        Checkpoint {
            head: crate::Head::Tanh,
            sizes: &[3, 1],
            layout_hash: 9,
            version: 4,
            env_steps: 100,
            updates: 8,
            norm: &norm,
            obs_dim: 1,
            weights: &weights,
        }
        .save(&path)
        .unwrap();
        let data = std::fs::read(&path).unwrap();
        let st = safetensors::SafeTensors::deserialize(&data).unwrap();
        assert_eq!(st.tensor("weights").unwrap().shape(), &[4]);
        let gs = st.tensor("goal_std").unwrap();
        assert_eq!(gs.data(), bytes(&[4.0, 5.0]).as_slice());
        let (_, meta) = safetensors::SafeTensors::read_metadata(&data).unwrap();
        assert_eq!(meta.metadata().as_ref().unwrap()["version"], "4");
        assert_eq!(meta.metadata().as_ref().unwrap()["kind"], "ddpg-actor");
        let back = load(&path).unwrap();
        assert_eq!(back.head, crate::Head::Tanh);
        assert_eq!((back.obs_dim, back.goal_dim), (1, 2));
        assert_eq!(back.norm, norm);
        assert_eq!(back.weights, weights);
        std::fs::write(&path, b"not a checkpoint").unwrap();
        assert!(load(&path).is_err());
        std::fs::remove_dir_all(dir).unwrap();
    }
}
