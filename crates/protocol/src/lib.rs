//! Everything two hindsight processes must agree on: the run configuration,
//! the message layouts that cross shared memory, the service names of a run's
//! iceoryx2 domain, and the validation of whatever arrives.

pub mod auth;
pub mod config;
pub mod hosts;
pub mod messages;
pub mod run_folder;
pub mod stats;
pub mod tensorfile;

#[cfg(test)]
mod proptests;
pub mod transport;

pub use config::{Backend, RunConfig, RunShape};
pub use messages::*;
pub use stats::*;

/// Bumped whenever a message layout or its meaning changes.
pub const PROTOCOL_VERSION: u32 = 6;

/// Monotonic nanoseconds, comparable between processes on one host
/// (CLOCK_MONOTONIC is system-wide), used for latency figures.
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime only writes into the timespec we own.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Logs to stderr at the level given by `RUST_LOG` (default `info`).
pub fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .try_init();
}

/// FNV-1a, for layout hashes that both ends compute from the same text.
pub fn fnv1a(text: &str) -> u64 {
    let mut h: u64 = 0xcbf29ce484222325;
    for b in text.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x100000001b3);
    }
    h
}
