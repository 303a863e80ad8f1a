//! The experiment tools: what a researcher runs over many runs or beside
//! them. Each starts runs through `crate::run` and reads what they wrote
//! through `crate::outputs`.

pub mod bench;
pub mod compare;
pub mod profile;
pub mod soak;
pub mod sweep;
