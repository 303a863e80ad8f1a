//! Actors step environments with the newest policy and publish whole
//! episodes; in test mode (the evaluator) they score deterministic episodes
//! at every epoch and never store them.

pub mod cli;
pub mod evaluate;
pub mod render;
pub mod seeds;
pub mod service;
pub mod stepper;
pub mod trained;
