//! The replay service: stores whole episodes, relabels goals in hindsight
//! when it samples, paces learner against actors with a rate limiter, and
//! keeps the normaliser statistics.

pub mod limiter;
pub mod normalizer;
pub mod service;
pub mod snapshot;
pub mod store;

pub use limiter::RateLimiter;
pub use normalizer::Normalizer;
pub use store::{Relabel, Store};
