//! One restart policy, shared by a head's supervisor and an actor host's
//! (`join`): a process that dies is started again after a delay that
//! doubles with every failure in a row, and given up after `MAX_RESTARTS`
//! in a row; one that lived `HEALTHY` or longer starts a fresh series.

use std::process::{Child, ExitStatus};
use std::time::{Duration, Instant};

/// Restarts of one process before the run is given up.
pub(crate) const MAX_RESTARTS: u32 = 20;
/// First restart delay; it doubles with every failure in a row, up to MAX_DELAY.
pub(crate) const FIRST_DELAY: Duration = Duration::from_millis(250);
pub(crate) const MAX_DELAY: Duration = Duration::from_secs(30);
/// A process that lived this long before it died starts a fresh series of delays.
pub(crate) const HEALTHY: Duration = Duration::from_secs(60);

/// A supervised process: its live child, if any, and its restart history.
pub(crate) struct Proc {
    pub child: Option<Child>,
    /// Restarts over the whole run.
    pub restarts: u32,
    /// Failures in a row, for the restart delay.
    pub in_a_row: u32,
    pub started: Instant,
    /// When a restart is due (after its back-off delay).
    pub restart_at: Option<Instant>,
    /// It exited 0 before the run ended (restarted unless the run ends soon).
    pub done_early: bool,
}

impl Proc {
    /// A process just started, with its restart counts so far.
    pub(crate) fn started(child: Child, restarts: u32, in_a_row: u32) -> Proc {
        Proc {
            child: Some(child),
            restarts,
            in_a_row,
            started: Instant::now(),
            restart_at: None,
            done_early: false,
        }
    }

    /// Books a failed exit: schedules the restart after its back-off and
    /// returns the delay, or None when it has failed MAX_RESTARTS times in a
    /// row. A process that lived HEALTHY or longer starts a fresh series.
    pub(crate) fn crashed(&mut self) -> Option<Duration> {
        if self.started.elapsed() >= HEALTHY {
            self.in_a_row = 0;
        }
        if self.in_a_row >= MAX_RESTARTS {
            return None;
        }
        self.in_a_row += 1;
        let delay = backoff(self.in_a_row);
        self.restart_at = Some(Instant::now() + delay);
        Some(delay)
    }
}

/// Delay before restart number `n` in a row (1-based).
fn backoff(n: u32) -> Duration {
    let d = FIRST_DELAY.saturating_mul(1u32 << n.saturating_sub(1).min(16));
    d.min(MAX_DELAY)
}

/// How a child's exit is read: 0 means it says its work is done; every
/// process exits 130 when a signal stopped it, and non-zero on failure.
pub(crate) fn said_done(s: &ExitStatus) -> bool {
    s.success()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn exited(lived: Duration) -> Proc {
        Proc {
            child: None,
            restarts: 0,
            in_a_row: 0,
            started: Instant::now() - lived,
            restart_at: None,
            done_early: false,
        }
    }

    #[test]
    fn crashes_in_a_row_back_off_and_give_up_at_the_limit() {
        let mut p = exited(Duration::ZERO);
        let mut delays = Vec::new();
        while let Some(d) = p.crashed() {
            delays.push(d);
            assert!(p.restart_at.is_some());
        }
        assert_eq!(delays.len(), MAX_RESTARTS as usize);
        assert_eq!(delays[0], FIRST_DELAY);
        assert_eq!(delays[1], FIRST_DELAY * 2);
        assert!(delays.windows(2).all(|w| w[1] >= w[0]));
        assert_eq!(*delays.last().unwrap(), MAX_DELAY);
    }

    #[test]
    fn a_process_that_lived_long_enough_starts_a_fresh_series() {
        let mut p = exited(HEALTHY);
        p.in_a_row = MAX_RESTARTS;
        assert_eq!(p.crashed(), Some(FIRST_DELAY));
        assert_eq!(p.in_a_row, 1);
    }
}
