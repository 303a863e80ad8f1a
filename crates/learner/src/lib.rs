//! Networks, the DQN and DDPG updates, policy snapshots and the learner process.

pub mod algo;
pub mod bench;
pub mod checkpoint;
pub mod ddpg;
pub mod dqn;
pub mod guard;
pub mod nets;
pub mod service;

pub use algo::{Algorithm, UpdateStats};
pub use nets::{Head, Mlp, PolicyNet};
