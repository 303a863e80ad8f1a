//! CPU time and context switches of the processes a launcher started, read
//! from `/proc` (Linux): what `hindsight profile` shows per process.

use crate::outputs::{CpuTime, ProcessCpu};
use std::collections::HashMap;

/// The kinds of process the launcher counts apart.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Kind {
    Replay,
    Learner,
    Actor,
    Evaluator,
}

impl Kind {
    pub fn of(src: protocol::Source) -> Kind {
        match src {
            protocol::Source::Replay => Kind::Replay,
            protocol::Source::Learner => Kind::Learner,
            protocol::Source::Actor => Kind::Actor,
            protocol::Source::Evaluator => Kind::Evaluator,
        }
    }
}

/// Process `pid`'s CPU time (all its threads, live and ended) and its live
/// threads' context switches; None once it is gone (or on another OS).
pub fn read(pid: u32) -> Option<CpuTime> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name (in parentheses) may hold spaces: fields count from
    // after its closing parenthesis, where field 3 (the state) is first.
    let fields: Vec<&str> = stat
        .get(stat.rfind(')')? + 1..)?
        .split_whitespace()
        .collect();
    let ticks = |i: usize| fields.get(i)?.parse::<u64>().ok();
    let (utime, stime) = (ticks(11)?, ticks(12)?);
    // SAFETY: sysconf reads a constant of the system and has no side effects.
    let per_s = unsafe { libc::sysconf(libc::_SC_CLK_TCK) }.max(1) as f64;
    let mut t = CpuTime {
        cpu_s: (utime + stime) as f64 / per_s,
        ..CpuTime::default()
    };
    // A process's own status counts its main thread only: sum the threads.
    let tasks = std::fs::read_dir(format!("/proc/{pid}/task")).ok()?;
    for task in tasks.flatten() {
        let Ok(status) = std::fs::read_to_string(task.path().join("status")) else {
            continue; // a thread that ended meanwhile
        };
        for line in status.lines() {
            let count = |key: &str| {
                line.strip_prefix(key)
                    .and_then(|v| v.trim().parse::<u64>().ok())
            };
            if let Some(n) = count("voluntary_ctxt_switches:") {
                t.voluntary_switches += n;
            } else if let Some(n) = count("nonvoluntary_ctxt_switches:") {
                t.involuntary_switches += n;
            }
        }
    }
    Some(t)
}

fn at_least(a: CpuTime, b: CpuTime) -> CpuTime {
    CpuTime {
        cpu_s: a.cpu_s.max(b.cpu_s),
        voluntary_switches: a.voluntary_switches.max(b.voluntary_switches),
        involuntary_switches: a.involuntary_switches.max(b.involuntary_switches),
    }
}

/// The launcher's own and its children's CPU time. A child's last reading
/// stays when it is gone (folded into its kind's sum): what it spent after
/// that reading, at most one metrics line's worth, is not counted.
#[derive(Default)]
pub struct CpuBook {
    live: HashMap<u32, (Kind, CpuTime)>,
    gone: HashMap<Kind, CpuTime>,
    launcher: CpuTime,
}

impl CpuBook {
    /// A process the launcher started on this host. One that held its
    /// pid before and was not seen gone yet is folded into its kind first.
    pub fn track(&mut self, kind: Kind, pid: u32) {
        if let Some((old, t)) = self.live.insert(pid, (kind, CpuTime::default())) {
            self.retire(old, t);
        }
    }

    fn retire(&mut self, kind: Kind, t: CpuTime) {
        let sum = self.gone.entry(kind).or_default();
        *sum = sum.plus(t);
    }

    /// Reads every live process again; ones gone are folded into their kind.
    pub fn refresh(&mut self) {
        let mut ended = Vec::new();
        for (pid, (kind, t)) in &mut self.live {
            match read(*pid) {
                // The larger of each: a process read as it exits has fewer
                // live threads to count switches of than a moment before.
                Some(now) => *t = at_least(*t, now),
                None => ended.push((*pid, *kind)),
            }
        }
        for (pid, kind) in ended {
            if let Some((_, t)) = self.live.remove(&pid) {
                self.retire(kind, t);
            }
        }
        if let Some(me) = read(std::process::id()) {
            self.launcher = me;
        }
    }

    /// The totals at the last refresh.
    pub fn totals(&self) -> ProcessCpu {
        let of = |kind: Kind| {
            let live = self.live.values().filter(|(k, _)| *k == kind);
            live.fold(
                self.gone.get(&kind).copied().unwrap_or_default(),
                |a, (_, t)| a.plus(*t),
            )
        };
        ProcessCpu {
            launcher: self.launcher,
            replay: of(Kind::Replay),
            learner: of(Kind::Learner),
            actors: of(Kind::Actor),
            evaluator: of(Kind::Evaluator),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_busy_child_is_read_while_it_lives_and_kept_once_it_is_gone() {
        // A real process that spins until it is killed.
        let mut child = std::process::Command::new("sh")
            .args(["-c", "while :; do :; done"])
            .spawn()
            .expect("sh starts");
        let mut book = CpuBook::default();
        book.track(Kind::Actor, child.id());
        // CPU time counts in clock ticks: wait for the first (on a busy
        // machine the spinner may wait for a core).
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
        while book.totals().actors.cpu_s == 0.0 && std::time::Instant::now() < deadline {
            std::thread::sleep(std::time::Duration::from_millis(50));
            book.refresh();
        }
        let _ = child.kill();
        child.wait().expect("sh ends");
        let spun = book.totals().actors;
        assert!(spun.cpu_s > 0.0, "{spun:?}");
        // Reaped: its /proc entry is gone, its last reading stays.
        assert!(read(child.id()).is_none());
        book.refresh();
        assert_eq!(book.totals().actors, spun);
        assert!(book.live.is_empty());
        assert!(
            read(std::process::id()).is_some(),
            "the launcher reads itself"
        );
    }
}
