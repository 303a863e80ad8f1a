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
        let cfg = run_config(config)?;
        let Some(task) = cfg.env.kind.native().and_then(Task::of) else {
            bail!(
                "this command plays the arm tasks; this run's env.kind is {}",
                cfg.env.kind
            );
        };
        let net = load_net(&cfg, checkpoint)?;
        Ok(TrainedArmPolicy { cfg, task, net })
    }

    pub fn act(&mut self, obs: &Obs) -> [f32; 4] {
        let a = self.net.forward(&obs.observation, &obs.desired_goal, 1);
        [a[0], a[1], a[2], a[3]]
    }
}

/// The configuration of a finished run, from its `config.toml`.
pub fn run_config(config: &Path) -> Result<RunConfig> {
    if !config.is_file() {
        bail!(
            "{} does not exist: give the folder of a finished run",
            config.display()
        );
    }
    RunConfig::load(&config.display().to_string(), &[])
}

/// The acting network in `checkpoint`, refused unless it is the one the
/// run's configuration makes (sizes, head and layout).
pub fn load_net(cfg: &RunConfig, checkpoint: &Path) -> Result<PolicyNet> {
    let ck = policy::checkpoint::load(checkpoint)?;
    let (_, mut net) = algos::acting_net(cfg)?;
    if net.layout_hash() != ck.layout_hash {
        bail!(
            "checkpoint {} does not hold a policy of this run's {} network (sizes {:?})",
            checkpoint.display(),
            cfg.env.kind,
            ck.sizes
        );
    }
    net.load(&ck.norm, &ck.weights);
    Ok(net)
}
