//! What acting needs, for the actors and the evaluator as for the learner
//! that trains: the policy network and its flat form, its head, greedy
//! action selection, the compute device, policy checkpoints, and policy
//! snapshots, sent by the learner and taken by everyone who acts.

pub mod checkpoint;
pub mod net;
pub mod snapshot;

pub use net::{Head, Mlp, PolicyNet};

use anyhow::{Result, bail};
use burn::tensor::Device;
use protocol::{Dims, RunConfig};

/// The device a process computes on, by `learner.backend`: "flex" (pure
/// Rust, the default) or "ndarray" (when built with the `ndarray` feature,
/// which is on by default).
pub fn device_named(name: &str) -> Result<Device> {
    match name {
        "flex" => Ok(Device::flex()),
        #[cfg(feature = "ndarray")]
        #[allow(deprecated)]
        // burn 0.22 deprecates ndarray in favour of flex; still supported
        "ndarray" => Ok(Device::ndarray()),
        #[cfg(not(feature = "ndarray"))]
        "ndarray" => bail!(
            "learner.backend = \"ndarray\" needs a build with the ndarray feature (cargo build --features ndarray)"
        ),
        other => bail!("learner.backend {other:?} is unknown (known: \"flex\", \"ndarray\")"),
    }
}

pub fn device(cfg: &RunConfig) -> Result<Device> {
    device_named(&cfg.learner.backend)
}

/// The run's message dimensions and its environment's spec.
pub fn dims(cfg: &RunConfig) -> Result<(Dims, sim::EnvSpec)> {
    let env = sim::make_env(&cfg.env.kind, cfg.env.bits)?;
    let s = env.spec();
    Ok((
        Dims {
            obs: s.obs_dim,
            goal: s.goal_dim,
            act: s.act_dim,
            max_steps: s.max_steps,
        },
        s,
    ))
}

/// Policy head and output width for a run: DQN's Q values per discrete
/// action, or DDPG's actions. `RunConfig::validate` has already refused an
/// algorithm that does not fit the action space, with the fix; this is the
/// guard for a config that skipped it.
pub fn policy_shape(cfg: &RunConfig, spec: &sim::EnvSpec) -> Result<(Head, usize)> {
    match (cfg.learner.algo.as_str(), spec.discrete_actions) {
        ("dqn", Some(n)) => Ok((Head::QValues, n)),
        ("ddpg", None) => Ok((Head::Tanh, spec.act_dim)),
        (algo, _) => bail!(
            "learner.algo {algo:?} does not fit the action space of env {}",
            cfg.env.kind
        ),
    }
}

/// The policy network a run's actors and evaluator act with, before its
/// first snapshot: the run's layout, normalised as the run says.
pub fn acting_net(cfg: &RunConfig) -> Result<(Dims, PolicyNet)> {
    let (dims, spec) = dims(cfg)?;
    let (head, n_out) = policy_shape(cfg, &spec)?;
    let net = PolicyNet::new(
        (dims.obs, dims.goal),
        &cfg.learner.hidden,
        n_out,
        head,
        cfg.learner.normalize.then_some(cfg.learner.norm_clip),
        device(cfg)?.without_autodiff(),
    );
    Ok((dims, net))
}
