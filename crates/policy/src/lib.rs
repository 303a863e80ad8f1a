//! What acting needs, for the actors and the evaluator as for the learner
//! that trains: the policy network and its flat form, its head (how an
//! action is drawn from its outputs), the compute device, policy
//! checkpoints, and policy snapshots, sent by the learner and taken by
//! everyone who acts. Which network a run acts with is its algorithm's to
//! say (`algos::acting_net`).

pub mod checkpoint;
pub mod net;
pub mod snapshot;

pub use net::{Explore, Head, Mlp, PolicyNet};

use anyhow::Result;
use burn::tensor::Device;
use protocol::{Backend, RunConfig};

/// The device a process computes on, by `learner.backend`.
pub fn device_of(backend: Backend) -> Result<Device> {
    match backend {
        Backend::Flex => Ok(Device::flex()),
        #[cfg(feature = "ndarray")]
        #[allow(deprecated)]
        // burn 0.22 deprecates ndarray in favour of flex; still supported
        Backend::Ndarray => Ok(Device::ndarray()),
        #[cfg(not(feature = "ndarray"))]
        Backend::Ndarray => anyhow::bail!(
            "learner.backend = \"ndarray\" needs a build with the ndarray feature (HINDSIGHT_FEATURES=ndarray deploy/launch.sh, or cargo build --release --workspace --features ndarray)"
        ),
    }
}

pub fn device(cfg: &RunConfig) -> Result<Device> {
    device_of(cfg.learner.backend)
}
