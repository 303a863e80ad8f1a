//! Networks, the DQN update, policy snapshots and the learner process.

pub mod checkpoint;
pub mod dqn;
pub mod nets;
pub mod service;

pub use nets::{Mlp, PolicyNet};
