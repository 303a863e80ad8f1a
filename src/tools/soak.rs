//! `hindsight soak`: a run of a preset (bit flipping by default) while a
//! random process of it is killed with SIGKILL at random intervals, for a
//! stated time; then the run is left to finish (or stopped) and the report
//! says what the faults cost: restarts, rejects, episodes lost, and each
//! process kind's peak resident memory, early and late in the soak, so a
//! leak shows as growth.

use crate::outputs::{PeakRss, SoakReport, Summary, read_json, write_json};
use anyhow::{Context, Result, bail};
use protocol::run_folder::RunFolder;
use rand::{Rng, SeedableRng, rngs::SmallRng};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

pub struct SoakOptions {
    pub preset: String,
    pub overrides: Vec<String>,
    pub run_dir: PathBuf,
    /// How long processes are killed for.
    pub duration: Duration,
    /// Mean seconds between two kills (exponentially distributed).
    pub kill_every_s: f64,
    /// After the kills, how long the run may take to finish its budget
    /// before it is stopped.
    pub finish_within: Duration,
    pub seed: u64,
    pub bin_dir: PathBuf,
}

/// The kinds of process a run has, as `pids/` names them.
fn kind_of(role: &str) -> &str {
    if role.starts_with("actor-") {
        "actor"
    } else {
        role
    }
}

fn pids(run_dir: &Path) -> Vec<(String, i32)> {
    let mut v: Vec<(String, i32)> = std::fs::read_dir(RunFolder(run_dir).pids())
        .map(|rd| {
            rd.flatten()
                .filter_map(|e| {
                    let role = e.file_name().to_string_lossy().to_string();
                    let pid = std::fs::read_to_string(e.path())
                        .ok()?
                        .trim()
                        .parse()
                        .ok()?;
                    Some((role, pid))
                })
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

/// Resident memory now, in KiB (`VmRSS` of /proc/PID/status).
fn rss_kib(pid: i32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    s.lines()
        .find(|l| l.starts_with("VmRSS:"))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

/// Per process kind: the largest resident memory seen in the first and in
/// the last quarter of the soak, and overall (KiB).
#[derive(Default, Clone, Copy)]
struct Peaks {
    early: u64,
    late: u64,
    all: u64,
}

/// Runs the soak; returns its report (also written to `RUN_DIR/soak.json`).
pub fn soak(o: &SoakOptions) -> Result<SoakReport> {
    if o.run_dir.exists() {
        bail!(
            "{} exists: a soak starts a run of its own in a new folder",
            o.run_dir.display()
        );
    }
    if !(o.kill_every_s.is_finite() && o.kill_every_s > 0.0) {
        bail!("--kill-every-s must be a positive number of seconds");
    }
    let mut launcher = start_run(o)?;
    let mut rng = SmallRng::seed_from_u64(o.seed);
    let start = Instant::now();
    let mut kills: BTreeMap<String, u64> = BTreeMap::new();
    let mut peaks: BTreeMap<String, Peaks> = BTreeMap::new();
    let next_gap = |rng: &mut SmallRng| {
        // Exponential gaps: kills come at random, sometimes close together.
        let u: f64 = rng.random_range(1e-9..1.0);
        Duration::from_secs_f64(-u.ln() * o.kill_every_s)
    };
    let mut next_kill = start + next_gap(&mut rng);
    let status = loop {
        if let Some(s) = launcher.try_wait()? {
            break Some(s);
        }
        let t = start.elapsed();
        let quarter = if t < o.duration / 4 {
            Some(true)
        } else if t >= o.duration * 3 / 4 && t < o.duration {
            Some(false)
        } else {
            None
        };
        record_memory(&mut peaks, &o.run_dir, quarter);
        if t >= o.duration + o.finish_within {
            // Past the time allowed: stop it like Ctrl-C.
            // SAFETY: kill(2) on the launcher we started.
            unsafe { libc::kill(launcher.id() as i32, libc::SIGINT) };
            break None;
        }
        if t < o.duration && Instant::now() >= next_kill {
            let live = pids(&o.run_dir);
            if !live.is_empty() {
                let (role, pid) = &live[rng.random_range(0..live.len())];
                // SAFETY: kill(2) on a process of the run we started.
                if unsafe { libc::kill(*pid, libc::SIGKILL) } == 0 {
                    *kills.entry(kind_of(role).to_string()).or_default() += 1;
                }
            }
            next_kill = Instant::now() + next_gap(&mut rng);
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    let status = match status {
        Some(s) => s,
        None => launcher.wait()?,
    };
    let report = report(o, &status, start.elapsed(), kills, &peaks);
    write_json(&RunFolder(&o.run_dir).soak(), &report)?;
    Ok(report)
}

/// The soak's run: `hindsight launch` of the preset, which stopping the
/// soak (Ctrl-C, SIGTERM, a crash) stops too.
fn start_run(o: &SoakOptions) -> Result<std::process::Child> {
    let mut cmd = Command::new(o.bin_dir.join("hindsight"));
    cmd.args(["launch", "--preset", &o.preset, "--quiet", "--run-dir"])
        .arg(&o.run_dir)
        .arg("--bin-dir")
        .arg(&o.bin_dir)
        .stdin(Stdio::null());
    for s in &o.overrides {
        cmd.arg("--set").arg(s);
    }
    crate::run::supervisor::dies_with_parent(&mut cmd, libc::SIGTERM);
    cmd.spawn().context("cannot start the launcher")
}

/// Each live process's resident memory into its kind's peaks: `quarter`
/// says whether now is in the soak's first (true) or last (false) quarter.
fn record_memory(peaks: &mut BTreeMap<String, Peaks>, run_dir: &Path, quarter: Option<bool>) {
    for (role, pid) in pids(run_dir) {
        if let Some(kib) = rss_kib(pid) {
            let p = peaks.entry(kind_of(&role).to_string()).or_default();
            p.all = p.all.max(kib);
            match quarter {
                Some(true) => p.early = p.early.max(kib),
                Some(false) => p.late = p.late.max(kib),
                None => {}
            }
        }
    }
}

/// The report of a soak that ended with `status` after `wall`.
fn report(
    o: &SoakOptions,
    status: &std::process::ExitStatus,
    wall: Duration,
    kills: BTreeMap<String, u64>,
    peaks: &BTreeMap<String, Peaks>,
) -> SoakReport {
    let summary = read_json::<Summary>(&RunFolder(&o.run_dir).summary()).ok();
    let n = |f: fn(&Summary) -> u64| summary.as_ref().map_or(0, f);
    let mib = |v: u64| (v as f64 / 1024.0 * 10.0).round() / 10.0;
    SoakReport {
        preset: o.preset.clone(),
        overrides: o.overrides.clone(),
        soak_s: o.duration.as_secs_f64(),
        wall_s: wall.as_secs_f64(),
        kill_every_s: o.kill_every_s,
        launcher_exit: status.code(),
        outcome: summary.as_ref().map(|s| s.outcome),
        kills,
        restarts: summary.as_ref().map(|s| s.restarts).unwrap_or_default(),
        rejected: n(|s| s.rejected),
        env_steps: n(|s| s.env_steps),
        actor_env_steps: n(|s| s.actor_env_steps),
        published_episodes: n(|s| s.published_episodes),
        stored_episodes: n(|s| s.episodes),
        lost_episodes: n(|s| s.replay_lost_episodes),
        lost_transitions: n(|s| s.replay_lost_transitions),
        replay_snapshots: n(|s| s.replay_snapshots),
        final_test_success: summary.as_ref().and_then(|s| s.final_test_success),
        peak_rss_mib: peaks
            .iter()
            .map(|(k, p)| {
                let peak = PeakRss {
                    first_quarter: mib(p.early),
                    last_quarter: mib(p.late),
                    all: mib(p.all),
                };
                (k.clone(), peak)
            })
            .collect(),
    }
}
