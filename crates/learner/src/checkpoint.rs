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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn saved_checkpoint_reads_back() {
        let dir = std::env::temp_dir().join(format!("hs-ckpt-{}", std::process::id()));
        let path = dir.join("policy.safetensors");
        let norm = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0];
        let weights = [0.5f32; 7];
        Checkpoint {
            head: crate::Head::Tanh,
            sizes: &[2, 3],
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
        assert_eq!(st.tensor("weights").unwrap().shape(), &[7]);
        let gs = st.tensor("goal_std").unwrap();
        assert_eq!(gs.data(), bytes(&[4.0, 5.0]).as_slice());
        let (_, meta) = safetensors::SafeTensors::read_metadata(&data).unwrap();
        assert_eq!(meta.metadata().as_ref().unwrap()["version"], "4");
        assert_eq!(meta.metadata().as_ref().unwrap()["kind"], "ddpg-actor");
        std::fs::remove_dir_all(dir).unwrap();
    }
}
