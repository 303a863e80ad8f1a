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

/// One reading of a process: its CPU time (all its threads, live and
/// ended), when it started (clock ticks since boot: a pid taken over by
/// another process reads another start) and each live thread's context
/// switches (voluntary, involuntary).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Reading {
    pub cpu_s: f64,
    pub start_ticks: u64,
    pub threads: HashMap<u32, (u64, u64)>,
}

/// Process `pid` now; None once it is gone (or on another OS).
pub fn read(pid: u32) -> Option<Reading> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name (in parentheses) may hold spaces: fields count from
    // after its closing parenthesis, where field 3 (the state) is first.
    let fields: Vec<&str> = stat
        .get(stat.rfind(')')? + 1..)?
        .split_whitespace()
        .collect();
    let ticks = |i: usize| fields.get(i)?.parse::<u64>().ok();
    let (utime, stime, start_ticks) = (ticks(11)?, ticks(12)?, ticks(19)?);
    // SAFETY: sysconf reads a constant of the system and has no side effects.
    let per_s = unsafe { libc::sysconf(libc::_SC_CLK_TCK) }.max(1) as f64;
    let mut r = Reading {
        cpu_s: (utime + stime) as f64 / per_s,
        start_ticks,
        threads: HashMap::new(),
    };
    // A process's own status counts its main thread only: read each thread.
    let tasks = std::fs::read_dir(format!("/proc/{pid}/task")).ok()?;
    for task in tasks.flatten() {
        let Some(tid) = task.file_name().to_str().and_then(|t| t.parse().ok()) else {
            continue;
        };
        let Ok(status) = std::fs::read_to_string(task.path().join("status")) else {
            continue; // a thread that ended meanwhile
        };
        let mut switches = (0, 0);
        for line in status.lines() {
            let count = |key: &str| {
                line.strip_prefix(key)
                    .and_then(|v| v.trim().parse::<u64>().ok())
            };
            if let Some(n) = count("voluntary_ctxt_switches:") {
                switches.0 = n;
            } else if let Some(n) = count("nonvoluntary_ctxt_switches:") {
                switches.1 = n;
            }
        }
        r.threads.insert(tid, switches);
    }
    Some(r)
}

/// What was seen of one process over its readings: its CPU time, and each
/// thread's switches as last read, threads that ended since included.
#[derive(Debug, Clone, Default)]
struct Seen {
    cpu_s: f64,
    start_ticks: Option<u64>,
    threads: HashMap<u32, (u64, u64)>,
}

impl Seen {
    fn update(&mut self, now: Reading) {
        self.cpu_s = self.cpu_s.max(now.cpu_s);
        self.start_ticks = Some(now.start_ticks);
        for (tid, (v, i)) in now.threads {
            let t = self.threads.entry(tid).or_default();
            *t = (t.0.max(v), t.1.max(i));
        }
    }

    fn time(&self) -> CpuTime {
        CpuTime {
            cpu_s: self.cpu_s,
            voluntary_switches: self.threads.values().map(|t| t.0).sum(),
            involuntary_switches: self.threads.values().map(|t| t.1).sum(),
        }
    }
}

/// The launcher's own and its children's CPU time. A child's last reading
/// stays when it is gone (folded into its kind's sum): what it spent after
/// that reading is not counted, which `refresh` often keeps small.
#[derive(Default)]
pub struct CpuBook {
    live: HashMap<u32, (Kind, Seen)>,
    gone: HashMap<Kind, CpuTime>,
    launcher: Seen,
    refreshed: Option<std::time::Instant>,
}

impl CpuBook {
    /// A process the launcher started on this host. One that held its
    /// pid before and was not seen gone yet is folded into its kind first.
    pub fn track(&mut self, kind: Kind, pid: u32) {
        if let Some((old, seen)) = self.live.insert(pid, (kind, Seen::default())) {
            self.retire(old, &seen);
        }
    }

    fn retire(&mut self, kind: Kind, seen: &Seen) {
        let sum = self.gone.entry(kind).or_default();
        *sum = sum.plus(seen.time());
    }

    /// Refreshes when the last refresh is half a second old: often enough
    /// that a process that ends between two metrics lines loses at most
    /// that much of its CPU time, seldom enough to cost nothing.
    pub fn refresh_now_and_then(&mut self) {
        if self
            .refreshed
            .is_none_or(|t| t.elapsed() >= std::time::Duration::from_millis(500))
        {
            self.refresh();
        }
    }

    /// Reads every live process again; ones gone (or whose pid another
    /// process has taken) are folded into their kind.
    pub fn refresh(&mut self) {
        let mut ended = Vec::new();
        for (pid, (kind, seen)) in &mut self.live {
            match read(*pid) {
                Some(now) if seen.start_ticks.is_none_or(|s| s == now.start_ticks) => {
                    seen.update(now)
                }
                _ => ended.push((*pid, *kind)),
            }
        }
        for (pid, kind) in ended {
            if let Some((_, seen)) = self.live.remove(&pid) {
                self.retire(kind, &seen);
            }
        }
        if let Some(me) = read(std::process::id()) {
            self.launcher.update(me);
        }
        self.refreshed = Some(std::time::Instant::now());
    }

    /// The totals at the last refresh.
    pub fn totals(&self) -> ProcessCpu {
        let of = |kind: Kind| {
            let live = self.live.values().filter(|(k, _)| *k == kind);
            live.fold(
                self.gone.get(&kind).copied().unwrap_or_default(),
                |a, (_, seen)| a.plus(seen.time()),
            )
        };
        ProcessCpu {
            launcher: self.launcher.time(),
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

    #[test]
    fn a_thread_that_ends_keeps_its_switches_and_a_taken_pid_is_not_counted() {
        let me = std::process::id();
        let mut book = CpuBook::default();
        book.track(Kind::Learner, me);
        // A thread that sleeps, switching voluntarily each time, then ends.
        let sleeper = std::thread::spawn(|| {
            for _ in 0..20 {
                std::thread::sleep(std::time::Duration::from_millis(1));
            }
        });
        std::thread::sleep(std::time::Duration::from_millis(5));
        book.refresh();
        sleeper.join().unwrap();
        let with_it = book.totals().learner;
        assert!(with_it.voluntary_switches > 0, "{with_it:?}");
        book.refresh();
        let after = book.totals().learner;
        assert!(
            after.voluntary_switches >= with_it.voluntary_switches,
            "an ended thread's switches stay: {with_it:?} then {after:?}"
        );
        // The pid now reads another start: another process has it, and what
        // was seen of the first one is kept, not merged with the newcomer.
        book.live.get_mut(&me).unwrap().1.start_ticks = Some(u64::MAX);
        book.refresh();
        assert!(book.live.is_empty());
        assert_eq!(book.totals().learner.cpu_s, after.cpu_s);
    }
}
