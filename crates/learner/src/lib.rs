//! The learner process: trains the run's algorithm (the `algos` crate) on
//! replay's minibatches, guards its weights, saves its state and
//! publishes policy snapshots.

pub mod bench;
pub mod checkpoint;
pub mod guard;
pub mod peak;
pub mod service;

pub use algos::{Algorithm, Head, Mlp, PolicyNet, UpdateStats};
