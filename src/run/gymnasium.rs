//! A run on a Gymnasium goal environment (`env.kind = "gymnasium"`): the
//! launcher probes it with the run's Python before any process starts, and
//! every process then reads the probed spec from `config.toml`.

use anyhow::{Context, Result, bail};
use protocol::RunConfig;
use protocol::config::EnvSpec;
use std::io::Read;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// How long a probe may take: importing MuJoCo and stepping one episode
/// takes seconds; a minute is a hung interpreter.
const PROBE_LIMIT: Duration = Duration::from_secs(120);

/// `PYTHON -m hindsight.bridge probe`: the env's spec (sizes, time limit,
/// its reward declared and checked against its own `compute_reward` on
/// 10,000 pairs), or a refusal that says what to do.
pub fn probe(cfg: &RunConfig) -> Result<EnvSpec> {
    let (python, id) = (&cfg.env.python, &cfg.env.id);
    let mut child = Command::new(python)
        .args(["-m", "hindsight.bridge", "probe", "--id", id, "--seed"])
        .arg(cfg.run.seed.to_string())
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| {
            anyhow::anyhow!(
                "env.python {python:?} cannot be run ({e}): install Python 3.10 or later, or set env.python to an interpreter"
            )
        })?;
    let (mut out, mut err) = (child.stdout.take(), child.stderr.take());
    // Read both pipes while it runs, so that neither fills and stalls it.
    let out = std::thread::spawn(move || {
        let mut s = String::new();
        out.as_mut().map(|o| o.read_to_string(&mut s));
        s
    });
    let err = std::thread::spawn(move || {
        let mut s = String::new();
        err.as_mut().map(|e| e.read_to_string(&mut s));
        s
    });
    let started = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait()? {
            break s;
        }
        if started.elapsed() > PROBE_LIMIT {
            let _ = child.kill();
            let _ = child.wait();
            bail!(
                "probing {id} with {python} took over {} s: stopped",
                PROBE_LIMIT.as_secs()
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let (out, err) = (
        out.join().unwrap_or_default(),
        err.join().unwrap_or_default(),
    );
    if !status.success() {
        let err = err.trim();
        if err.contains("No module named hindsight") || err.contains("No module named 'hindsight'")
        {
            bail!(
                "the Python package hindsight is not installed for {python}: pip install ./python (from this repository), or set env.python to an interpreter that has it"
            );
        }
        if status.code() == Some(2) && !err.contains("Traceback") {
            // The probe's own refusal: one line that says what is wrong.
            bail!("env.id {id}: {err}");
        }
        let tail: Vec<&str> = err.lines().rev().take(30).collect();
        let tail: Vec<&str> = tail.into_iter().rev().collect();
        bail!(
            "probing {id} with {python} failed ({status}):\n{}",
            tail.join("\n")
        );
    }
    let line = out.lines().rev().find(|l| l.starts_with('{')).unwrap_or("");
    serde_json::from_str(line)
        .with_context(|| format!("the probe of {id} answered no spec: {:?}", out.trim()))
}

/// `hindsight evaluate` on a Gymnasium run: the run's Python plays the
/// episodes (`PYTHON -m hindsight.actor --evaluate`, the same scoring as
/// for our tasks) and prints the JSON.
pub fn evaluate(cfg: &RunConfig, config: &Path, checkpoint: &Path, episodes: usize) -> Result<()> {
    let python = &cfg.env.python;
    let status = Command::new(python)
        .args(["-m", "hindsight.actor", "--config"])
        .arg(config)
        .arg("--evaluate")
        .arg(checkpoint)
        .args(["--episodes", &episodes.to_string()])
        .stdin(Stdio::null())
        .status()
        .with_context(|| format!("env.python {python:?} cannot be run"))?;
    if !status.success() {
        bail!("{python} -m hindsight.actor --evaluate failed ({status})");
    }
    Ok(())
}
