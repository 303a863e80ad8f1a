//! Policy checkpoints as safetensors: readable from numpy or PyTorch
//! (`safetensors.numpy.load_file`). Tensors: `weights` (flat, in the order
//! snapshots carry them), `obs_mean`, `obs_std`, `goal_mean`, `goal_std`;
//! metadata: network kind (`dqn` or `ddpg-actor`), layer sizes, layout hash,
//! policy version, env steps, updates.
//!
//! The learner's training state (every network, the target networks, the
//! optimiser states) goes to a second file, [`STATE_FILE`], written every
//! `learner.checkpoint_every` updates, so that a restarted learner goes on
//! where the last one left off.

use anyhow::{Context, Result};
use protocol::tensorfile::{self, Dtype, Part, TensorFile};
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

/// Reads a checkpoint written by [`Checkpoint::save`], checking that its
/// parts agree with each other.
pub fn load(path: &Path) -> Result<Loaded> {
    let f = TensorFile::open(path)?;
    let kind = f.meta("kind")?;
    let head = crate::Head::parse(kind)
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
        || weights.len() != crate::nets::n_weights(&sizes)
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

/// The learner's training state file in a checkpoint folder.
pub const STATE_FILE: &str = "learner-state.safetensors";
const STATE_FORMAT: &str = "hindsight-learner-state-1";

/// What a restarted learner needs to go on training.
#[derive(Debug, Clone, PartialEq)]
pub struct LearnerState {
    pub algo: String,
    pub run_id: u64,
    pub layout_hash: u64,
    /// The last policy version published before this state was written.
    pub version: u64,
    pub env_steps: u64,
    pub updates: u64,
    /// `obs_mean | obs_std | goal_mean | goal_std` the networks were trained with.
    pub norm: Vec<f32>,
    pub nets: Vec<crate::nets::NetState>,
}

impl LearnerState {
    /// Written durably and atomically (see [`tensorfile::write_atomic`]): a
    /// learner killed while writing leaves the previous state whole.
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut parts = vec![Part::f32s("norm", &self.norm)];
        let mut meta = HashMap::from([
            ("format".to_string(), STATE_FORMAT.to_string()),
            ("algo".to_string(), self.algo.clone()),
            ("run_id".to_string(), self.run_id.to_string()),
            ("layout_hash".to_string(), self.layout_hash.to_string()),
            ("version".to_string(), self.version.to_string()),
            ("env_steps".to_string(), self.env_steps.to_string()),
            ("updates".to_string(), self.updates.to_string()),
        ]);
        let names: Vec<&str> = self.nets.iter().map(|n| n.name.as_str()).collect();
        meta.insert("nets".into(), names.join(","));
        for n in &self.nets {
            parts.push(Part::f32s(&format!("{}.weights", n.name), &n.weights));
            if let Some(o) = &n.optim {
                parts.push(Part::raw(&format!("{}.optim", n.name), o.clone()));
            }
            let ids: Vec<String> = n.ids.iter().map(u64::to_string).collect();
            meta.insert(format!("{}.ids", n.name), ids.join(","));
        }
        tensorfile::save(path, &parts, meta)
    }

    /// Reads a state written by [`LearnerState::save`].
    pub fn load(path: &Path) -> Result<LearnerState> {
        let f = TensorFile::open(path)?;
        let get = |k: &str| f.meta(k).map(str::to_string);
        if get("format")? != STATE_FORMAT {
            anyhow::bail!(
                "{} is not a learner state of this version ({STATE_FORMAT})",
                path.display()
            );
        }
        let num = |k: &str| f.num(k);
        let mut nets = Vec::new();
        for name in get("nets")?.split(',').filter(|n| !n.is_empty()) {
            let ids = get(&format!("{name}.ids"))?
                .split(',')
                .map(|v| v.parse::<u64>())
                .collect::<Result<Vec<_>, _>>()
                .with_context(|| format!("parameter ids of {name}"))?;
            let optim = f
                .bytes_opt(&format!("{name}.optim"), Dtype::U8)?
                .map(<[u8]>::to_vec);
            nets.push(crate::nets::NetState {
                name: name.to_string(),
                weights: f.f32s(&format!("{name}.weights"))?,
                ids,
                optim,
            });
        }
        Ok(LearnerState {
            algo: get("algo")?,
            run_id: num("run_id")?,
            layout_hash: num("layout_hash")?,
            version: num("version")?,
            env_steps: num("env_steps")?,
            updates: num("updates")?,
            norm: f.f32s("norm")?,
            nets,
        })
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
        assert_eq!(gs.data(), Part::f32s("", &[4.0, 5.0]).bytes.as_slice());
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
