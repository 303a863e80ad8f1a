//! A trained arm policy read back from a run's checkpoint: what `render`
//! draws and `evaluate` scores.

use anyhow::{Result, bail};
use policy::PolicyNet;
use protocol::RunConfig;
use sim::{Obs, Task};
use std::path::Path;

/// An arm task's policy read back from a run's checkpoint, acting
/// deterministically (no exploration), as the evaluator does.
pub struct TrainedArmPolicy {
    pub cfg: RunConfig,
    pub task: Task,
    net: PolicyNet,
}

impl TrainedArmPolicy {
    /// The policy in `checkpoint`, trained by the run whose `config.toml`
    /// is given; refused when either is missing or they do not fit.
    pub fn load(config: &Path, checkpoint: &Path) -> Result<Self> {
        if !config.is_file() {
            bail!(
                "{} does not exist: give the folder of a finished run",
                config.display()
            );
        }
        let cfg = RunConfig::load(&config.display().to_string(), &[])?;
        let Some(task) = cfg.env.kind.task() else {
            bail!(
                "this command plays the arm tasks; this run's env.kind is {}",
                cfg.env.kind
            );
        };
        let ck = policy::checkpoint::load(checkpoint)?;
        let hidden = &ck.sizes[1..ck.sizes.len() - 1];
        let n_out = *ck.sizes.last().expect("checked by load");
        let mut net = PolicyNet::new(
            (ck.obs_dim, ck.goal_dim),
            hidden,
            n_out,
            ck.head,
            cfg.learner.normalize.then_some(cfg.learner.norm_clip),
            policy::device(&cfg)?.without_autodiff(),
        );
        if net.layout_hash() != ck.layout_hash || n_out != 4 {
            bail!(
                "checkpoint {} does not hold a policy for {} (sizes {:?})",
                checkpoint.display(),
                task.name(),
                ck.sizes
            );
        }
        net.load(&ck.norm, &ck.weights);
        Ok(TrainedArmPolicy { cfg, task, net })
    }

    pub fn act(&mut self, obs: &Obs) -> [f32; 4] {
        let a = self.net.forward(&obs.observation, &obs.desired_goal, 1);
        [a[0], a[1], a[2], a[3]]
    }
}
