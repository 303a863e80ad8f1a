//! The launcher: starts a run's processes, restarts those that die,
//! aggregates their stats into one metrics line per epoch, and tears
//! everything down (processes and shared memory) when the run ends.

pub mod bench;
pub mod curve;
pub mod metrics;
pub mod sweep;

use anyhow::{Context, Result, bail};
use metrics::Aggregator;
use protocol::RunConfig;
use protocol::transport::{self, Domain};
use std::collections::HashMap;
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// A run folder's files, by name.
pub const CONFIG: &str = "config.toml";
pub const METRICS: &str = "metrics.jsonl";
pub const SUMMARY: &str = "summary.json";
pub const CURVE: &str = "curve.png";

/// How a launch ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    Finished,
    Interrupted,
    Failed,
}

pub struct LaunchOptions {
    pub preset: String,
    pub overrides: Vec<String>,
    pub run_dir: Option<PathBuf>,
    pub runs_root: PathBuf,
    pub bin_dir: Option<PathBuf>,
    pub quiet: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
enum Role {
    Replay,
    Learner,
    Actor(u32),
    Evaluator,
}

impl Role {
    fn name(self) -> String {
        match self {
            Role::Replay => "replay".into(),
            Role::Learner => "learner".into(),
            Role::Actor(i) => format!("actor-{i}"),
            Role::Evaluator => "evaluator".into(),
        }
    }
}

struct Proc {
    child: Option<Child>,
    restarts: u32,
}

struct Spawner {
    bin_dir: PathBuf,
    run_dir: PathBuf,
    config: PathBuf,
    learner_threads: usize,
}

impl Spawner {
    /// `incarnation`: how often this role was restarted before.
    fn spawn(&self, role: Role, incarnation: u32) -> Result<Child> {
        let (bin, extra): (&str, Vec<String>) = match role {
            Role::Replay => ("replay", vec![]),
            Role::Learner => (
                "learner",
                vec![
                    "--checkpoint-dir".into(),
                    self.run_dir.join("checkpoints").display().to_string(),
                ],
            ),
            Role::Actor(i) => (
                "actor",
                vec![
                    "--id".into(),
                    i.to_string(),
                    "--incarnation".into(),
                    incarnation.to_string(),
                ],
            ),
            Role::Evaluator => ("actor", vec!["--test".into()]),
        };
        let exe = self.bin_dir.join(bin);
        let log = OpenOptions::new().create(true).append(true).open(
            self.run_dir
                .join("logs")
                .join(format!("{}.log", role.name())),
        )?;
        let threads = if role == Role::Learner {
            self.learner_threads
        } else {
            1
        };
        let mut cmd = Command::new(&exe);
        cmd.arg("--config")
            .arg(&self.config)
            .args(&extra)
            .stdin(Stdio::null())
            .stdout(log.try_clone()?)
            .stderr(log)
            // A capped number of threads per process, so they do not fight
            // over the cores: one each, learner.threads for the learner.
            .env("RAYON_NUM_THREADS", threads.to_string())
            .env("MATMUL_NUM_THREADS", "1");
        // SAFETY: prctl is async-signal-safe; it makes the child die with us,
        // so no process outlives the launcher, even after a kill -9.
        unsafe {
            cmd.pre_exec(|| {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
                Ok(())
            });
        }
        let child = cmd
            .spawn()
            .with_context(|| format!("cannot start {}", exe.display()))?;
        std::fs::write(
            self.run_dir.join("pids").join(role.name()),
            child.id().to_string(),
        )?;
        Ok(child)
    }
}

fn random_run_id() -> u64 {
    let mut b = [0u8; 8];
    if let Ok(mut f) = File::open("/dev/urandom") {
        use std::io::Read;
        let _ = f.read_exact(&mut b);
    }
    // TOML integers are signed 64-bit: keep the id within 63 bits.
    (u64::from_le_bytes(b) ^ (std::process::id() as u64) << 16 ^ protocol::now_ns())
        & (i64::MAX as u64)
}

fn default_bin_dir() -> Result<PathBuf> {
    if let Ok(d) = std::env::var("HINDSIGHT_BIN_DIR") {
        return Ok(d.into());
    }
    let exe = std::env::current_exe()?;
    Ok(exe.parent().context("binary has no folder")?.to_path_buf())
}

fn timestamp() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let (days, rem) = (secs / 86_400, secs % 86_400);
    // Civil date from days since 1970-01-01 (Howard Hinnant's algorithm).
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + (m <= 2) as i64;
    format!(
        "{y:04}{m:02}{d:02}-{:02}{:02}{:02}",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

fn stop_all(procs: &mut HashMap<Role, Proc>) {
    for p in procs.values_mut() {
        if let Some(c) = &p.child {
            // SAFETY: plain kill(2) on a child we started and have not reaped.
            unsafe { libc::kill(c.id() as i32, libc::SIGTERM) };
        }
    }
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        let mut alive = 0;
        for p in procs.values_mut() {
            if let Some(c) = &mut p.child {
                match c.try_wait() {
                    Ok(Some(_)) => p.child = None,
                    _ => alive += 1,
                }
            }
        }
        if alive == 0 {
            return;
        }
        if Instant::now() > deadline {
            for p in procs.values_mut() {
                if let Some(mut c) = p.child.take() {
                    let _ = c.kill();
                    let _ = c.wait();
                }
            }
            return;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn exited_cleanly(s: &ExitStatus) -> bool {
    s.success()
}

/// Runs one training run to its end. Returns how it ended and its folder.
pub fn launch(opts: &LaunchOptions) -> Result<(Outcome, PathBuf)> {
    let mut cfg = RunConfig::load(&opts.preset, &opts.overrides)?;
    // A run killed outright (launcher included) could not clean up: do it now.
    for d in transport::remove_stale_domains() {
        eprintln!(
            "removed the shared memory of a dead run ({})",
            d.trim_end_matches('_')
        );
    }
    cfg.run.run_id = random_run_id();
    let run_dir = match &opts.run_dir {
        Some(d) => d.clone(),
        None => opts
            .runs_root
            .join(format!("{}-{}", cfg.run.name, timestamp())),
    };
    std::fs::create_dir_all(run_dir.join("logs"))?;
    std::fs::create_dir_all(run_dir.join("pids"))?;
    let config_path = run_dir.join(CONFIG);
    std::fs::write(&config_path, cfg.to_toml())?;
    let bin_dir = match &opts.bin_dir {
        Some(d) => d.clone(),
        None => default_bin_dir()?,
    };
    for b in ["replay", "learner", "actor"] {
        if !bin_dir.join(b).is_file() {
            bail!(
                "{} is missing: build first with `cargo build --release`",
                bin_dir.join(b).display()
            );
        }
    }
    let domain_name = cfg.domain();
    let result = supervise(&cfg, &run_dir, &config_path, &bin_dir, opts.quiet);
    // Whatever happened, leave nothing of this run in shared memory.
    let removed = transport::remove_domain_files(&domain_name);
    if removed > 0 {
        tracing::debug!(removed, "removed leftover iceoryx2 files");
    }
    result.map(|o| (o, run_dir))
}

fn supervise(
    cfg: &RunConfig,
    run_dir: &Path,
    config: &Path,
    bin_dir: &Path,
    quiet: bool,
) -> Result<Outcome> {
    let domain = Domain::join(&cfg.domain(), cfg.run.run_id, "launcher")?;
    let stats = domain.stats_subscriber()?;
    let spawner = Spawner {
        bin_dir: bin_dir.to_path_buf(),
        run_dir: run_dir.to_path_buf(),
        config: config.to_path_buf(),
        learner_threads: cfg.learner.threads,
    };
    let mut metrics = File::create(run_dir.join(METRICS))?;
    let mut agg = Aggregator::new(cfg);
    let mut curve = Vec::new();

    let mut roles = vec![Role::Replay, Role::Learner];
    roles.extend((0..cfg.run.actors as u32).map(Role::Actor));
    roles.push(Role::Evaluator);
    let mut procs: HashMap<Role, Proc> = HashMap::new();
    for &r in &roles {
        let child = spawner.spawn(r, 0);
        match child {
            Ok(c) => {
                procs.insert(
                    r,
                    Proc {
                        child: Some(c),
                        restarts: 0,
                    },
                );
            }
            Err(e) => {
                stop_all(&mut procs);
                return Err(e);
            }
        }
    }
    if !quiet {
        println!(
            "run {} ({}): {} actors x {} envs, budget {} env steps, folder {}",
            cfg.run.name,
            cfg.domain().trim_end_matches('_'),
            cfg.run.actors,
            cfg.run.envs_per_actor,
            cfg.run.total_env_steps,
            run_dir.display()
        );
    }

    let mut learner_done: Option<Instant> = None;
    let mut outcome = None;
    while outcome.is_none() {
        if !domain.sleep(Duration::from_millis(100)) {
            outcome = Some(Outcome::Interrupted);
            break;
        }
        while let Ok(Some(s)) = stats.receive() {
            if let Some(line) = agg.take(s.payload()) {
                writeln!(metrics, "{}", line.json)?;
                metrics.flush()?;
                curve.push(line.point);
                if let Err(e) = curve::draw(cfg, &curve, &run_dir.join(CURVE)) {
                    // A missing picture must not end a run.
                    tracing::warn!("cannot draw {CURVE}: {e:#}");
                }
                if !quiet {
                    println!("{}", line.progress);
                }
                if line.final_ && learner_done.is_some() {
                    outcome = Some(Outcome::Finished);
                }
            }
        }
        for &r in &roles {
            let p = procs.get_mut(&r).expect("every role has a slot");
            let Some(c) = &mut p.child else { continue };
            let Ok(Some(status)) = c.try_wait() else {
                continue;
            };
            p.child = None;
            match r {
                Role::Learner if exited_cleanly(&status) => {
                    learner_done = Some(Instant::now());
                    if agg.final_seen() {
                        outcome = Some(Outcome::Finished);
                    }
                }
                Role::Evaluator | Role::Actor(_) if exited_cleanly(&status) => {}
                _ if learner_done.is_some() => {}
                _ => {
                    if p.restarts >= 20 {
                        eprintln!(
                            "{} keeps failing ({status}); giving up; see {}",
                            r.name(),
                            run_dir
                                .join("logs")
                                .join(format!("{}.log", r.name()))
                                .display()
                        );
                        outcome = Some(Outcome::Failed);
                        continue;
                    }
                    p.restarts += 1;
                    if r == Role::Learner {
                        // It goes on from the training state in checkpoints/.
                        agg.learner_restarts += 1;
                    } else {
                        agg.restarts += 1;
                    }
                    eprintln!(
                        "{} exited ({status}); restarting it (restart {}; see {})",
                        r.name(),
                        p.restarts,
                        run_dir
                            .join("logs")
                            .join(format!("{}.log", r.name()))
                            .display()
                    );
                    p.child = Some(spawner.spawn(r, p.restarts)?);
                }
            }
        }
        if let Some(t) = learner_done
            && outcome.is_none()
            && t.elapsed() > Duration::from_secs(120)
        {
            eprintln!("the evaluator sent no final report within 120 s of the learner finishing");
            outcome = Some(Outcome::Failed);
        }
    }
    stop_all(&mut procs);
    // The processes' last words: their final counters.
    while let Ok(Some(s)) = stats.receive() {
        agg.take(s.payload());
    }
    drop(stats);
    let outcome = outcome.unwrap_or(Outcome::Failed);
    let totals = agg.totals(&format!("{outcome:?}").to_lowercase());
    std::fs::write(
        run_dir.join(SUMMARY),
        serde_json::to_string_pretty(&totals)? + "\n",
    )?;
    if !quiet {
        println!("run {:?}: {}", outcome, agg.summary());
    }
    Ok(outcome)
}
