//! The learner's training state (every network, the target networks, the
//! optimiser states) in `checkpoints/learner-state.safetensors`
//! ([`protocol::run_folder::LEARNER_STATE`]), written every
//! `learner.checkpoint_every` updates, so that a restarted learner goes on
//! where the last one left off. Policy checkpoints (what actors load) are
//! the policy crate's; they are re-exported here.

use anyhow::{Context, Result};
use protocol::tensorfile::{self, Dtype, Part, TensorFile};
use std::collections::HashMap;
use std::path::Path;

pub use policy::checkpoint::{Checkpoint, Loaded, load};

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
    pub nets: Vec<algos::NetState>,
}

impl LearnerState {
    /// Written durably and atomically (see [`tensorfile::write_atomic`]): a
    /// learner killed while writing leaves the previous state whole, and
    /// the state before stays beside it as the last good copy.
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
        tensorfile::write_keeping_previous(path, &tensorfile::encode(&parts, meta)?)
    }

    /// Reads a state written by [`LearnerState::save`].
    pub fn load(path: &Path) -> Result<LearnerState> {
        Self::decode(TensorFile::open(path)?, path)
    }

    /// [`LearnerState::load`] of bytes already read (`path` names them in errors).
    pub fn from_bytes(path: &Path, bytes: Vec<u8>) -> Result<LearnerState> {
        Self::decode(TensorFile::from_bytes(path, bytes)?, path)
    }

    fn decode(f: TensorFile, path: &Path) -> Result<LearnerState> {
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
            // A state of no parameters (SAC's temperature) has none.
            let ids = get(&format!("{name}.ids"))?;
            let ids: Result<Vec<u64>, _> = if ids.is_empty() {
                Ok(Vec::new())
            } else {
                ids.split(',').map(str::parse).collect()
            };
            let ids = ids.with_context(|| format!("parameter ids of {name}"))?;
            let optim = f
                .bytes_opt(&format!("{name}.optim"), Dtype::U8)?
                .map(<[u8]>::to_vec);
            nets.push(algos::NetState {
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

    /// Every algorithm's training state, written to a file and read back,
    /// restores into fresh networks of the same run (SAC's temperature is a
    /// state without parameter ids).
    #[test]
    fn every_algorithm_s_state_reads_back_through_its_file() {
        let dir = std::env::temp_dir().join(format!("hs-state-algos-{}", std::process::id()));
        for (preset, algo) in [
            ("bitflip15", "dqn"),
            ("reach", "ddpg"),
            ("reach", "td3"),
            ("reach", "sac"),
        ] {
            let set = [
                format!("learner.algo={algo}"),
                "learner.hidden=[8]".to_string(),
            ];
            let path = format!(
                "{}/../../deploy/presets/{preset}.toml",
                env!("CARGO_MANIFEST_DIR")
            );
            let cfg = algos::load(&path, &set).unwrap();
            let trained = algos::build(&cfg, burn::tensor::Device::flex()).unwrap();
            let path = dir.join(format!("{algo}.safetensors"));
            LearnerState {
                algo: algo.into(),
                run_id: 1,
                layout_hash: 2,
                version: 3,
                env_steps: 4,
                updates: 5,
                norm: vec![0.0; 4],
                nets: trained.state(),
            }
            .save(&path)
            .unwrap();
            let back = LearnerState::load(&path).unwrap();
            let mut fresh = algos::build(&cfg, burn::tensor::Device::flex()).unwrap();
            fresh
                .restore(&back.nets, back.updates)
                .unwrap_or_else(|e| panic!("{algo}: {e:#}"));
        }
        std::fs::remove_dir_all(dir).unwrap();
    }

    /// Written once (a file write with its fsyncs), copied for each case.
    fn state_bytes() -> Vec<u8> {
        static BYTES: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
        BYTES.get_or_init(write_state).clone()
    }

    fn write_state() -> Vec<u8> {
        let dir = std::env::temp_dir().join(format!("hs-state-prop-{}", std::process::id()));
        let path = dir.join("learner-state.safetensors");
        LearnerState {
            algo: "ddpg".into(),
            run_id: 5,
            layout_hash: 11,
            version: 3,
            env_steps: 1_000,
            updates: 400,
            norm: vec![0.0, 1.0, 0.5, 2.0],
            nets: vec![algos::NetState {
                name: "actor".into(),
                weights: vec![0.25; 6],
                ids: vec![1, 2],
                optim: Some(vec![7; 5]),
            }],
        }
        .save(&path)
        .unwrap();
        let bytes = std::fs::read(&path).unwrap();
        std::fs::remove_dir_all(dir).unwrap();
        bytes
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(10_000))]

        /// Cut short or with a byte changed anywhere, a learner state is
        /// refused or read back unchanged; never a panic.
        #[test]
        fn a_damaged_learner_state_is_refused_never_a_panic(
            at in proptest::prelude::any::<proptest::sample::Index>(),
            xor in 1u8..,
            truncate in proptest::prelude::any::<bool>(),
        ) {
            let good = LearnerState::from_bytes(Path::new("s"), state_bytes()).unwrap();
            let mut bytes = state_bytes();
            let i = at.index(bytes.len());
            if truncate {
                bytes.truncate(i);
            } else {
                bytes[i] ^= xor;
            }
            if let Ok(st) = LearnerState::from_bytes(Path::new("s"), bytes) {
                proptest::prop_assert!(!truncate);
                proptest::prop_assert_eq!(st, good);
            }
        }

        /// Metadata forged with a checksum to match reads without a panic;
        /// whether it fits the run is the learner's check (`restorable`).
        #[test]
        fn forged_learner_metadata_never_panics(
            key in proptest::sample::select(vec!["nets", "actor.ids", "env_steps", "version", "format"]),
            value in "[,0-9a-z_.-]{0,24}",
        ) {
            let bytes = tensorfile::rewrite_meta(&state_bytes(), |m| {
                m.insert(key.to_string(), value.clone());
            })
            .unwrap();
            let _ = LearnerState::from_bytes(Path::new("s"), bytes);
        }
    }
}
