//! What the learner process needs of a learning algorithm, and the choice
//! of algorithm a run configuration makes.

use crate::nets::{Head, NetState};
use crate::{ddpg::Ddpg, dqn::Dqn};
use anyhow::Result;
use burn::tensor::Device;
use protocol::{BatchView, RunConfig};

pub struct UpdateStats {
    /// The Q (critic) loss.
    pub loss: f32,
    /// DDPG's actor loss; 0 for DQN.
    pub actor_loss: f32,
    pub mean_q: f32,
    /// A loss was not finite: no weight moved and the update was not counted.
    pub skipped: bool,
}

pub trait Algorithm {
    /// One gradient step on a batch; none where a loss is not finite.
    fn update(&mut self, batch: &BatchView) -> UpdateStats;
    /// One Polyak step of the target networks.
    fn update_target(&mut self);
    /// The policy network's weights, flat, for a snapshot.
    fn policy_weights(&mut self) -> &[f32];
    /// Layer sizes of the policy network.
    fn policy_sizes(&self) -> &[usize];
    fn head(&self) -> Head;
    fn updates(&self) -> u64;
    /// Everything training needs to go on from here: networks, target
    /// networks and optimiser states.
    fn state(&self) -> Vec<NetState>;
    /// Puts a saved [`state`](Algorithm::state) back; counting goes on from `updates`.
    fn restore(&mut self, nets: &[NetState], updates: u64) -> Result<()>;
}

/// The algorithm a run trains with, its networks new.
pub fn build(cfg: &RunConfig, device: Device) -> Result<Box<dyn Algorithm>> {
    let l = &cfg.learner;
    let dims = cfg.shape().dims;
    Ok(match policy::policy_shape(cfg)? {
        (Head::QValues, n) => Box::new(Dqn::new(dims.obs, dims.goal, n, l, cfg.run.seed, device)),
        (Head::Tanh, a) => Box::new(Ddpg::new((dims.obs, dims.goal, a), l, cfg.run.seed, device)),
    })
}
