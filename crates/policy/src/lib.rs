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
use protocol::{Algo, Backend, Dims, RunConfig};

/// The device a process computes on, by `learner.backend`.
pub fn device_of(backend: Backend) -> Result<Device> {
    match backend {
        Backend::Flex => Ok(Device::flex()),
        #[cfg(feature = "ndarray")]
        #[allow(deprecated)]
        // burn 0.22 deprecates ndarray in favour of flex; still supported
        Backend::Ndarray => Ok(Device::ndarray()),
        #[cfg(not(feature = "ndarray"))]
        Backend::Ndarray => bail!(
            "learner.backend = \"ndarray\" needs a build with the ndarray feature (HINDSIGHT_FEATURES=ndarray deploy/launch.sh, or cargo build --release --workspace --features ndarray)"
        ),
    }
}

pub fn device(cfg: &RunConfig) -> Result<Device> {
    device_of(cfg.learner.backend)
}

/// Policy head and output width for a run: DQN's Q values per discrete
/// action, or DDPG's actions. `RunConfig::validate` has already refused an
/// algorithm that does not fit the action space, with the fix; this is the
/// guard for a config that skipped it.
pub fn policy_shape(cfg: &RunConfig) -> Result<(Head, usize)> {
    let spec = cfg.shape().spec;
    match (cfg.learner.algo, spec.discrete_actions) {
        (Algo::Dqn, Some(n)) => Ok((Head::QValues, n)),
        (Algo::Ddpg, None) => Ok((Head::Tanh, spec.act_dim)),
        (algo, _) => bail!(
            "learner.algo {algo} does not fit the action space of env {}",
            cfg.env.kind
        ),
    }
}

/// The policy network a run's actors and evaluator act with, before its
/// first snapshot: the run's layout, normalised as the run says.
pub fn acting_net(cfg: &RunConfig) -> Result<(Dims, PolicyNet)> {
    let dims = cfg.shape().dims;
    let (head, n_out) = policy_shape(cfg)?;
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
