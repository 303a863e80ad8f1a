//! A run: the launcher starts its processes (`launch`), restarts those
//! that die (`supervisor`, with the restart policy of `restart`, which an
//! actor host's `join` shares), aggregates their stats into one metrics
//! line per epoch (`metrics`, `tensorboard`, `curve`, with the processes'
//! CPU time from `cpu`), goes on from an
//! interrupted run (`resume`), and tears everything down (processes and
//! shared memory) when the run ends.

pub mod cpu;
pub mod curve;
pub mod gymnasium;
pub mod join;
pub mod metrics;
mod relay;
pub mod restart;
pub mod resume;
pub(crate) mod supervisor;
pub mod tensorboard;

use anyhow::{Context, Result, bail};
use protocol::RunConfig;
use protocol::transport;
use std::fs::File;
use std::path::PathBuf;

use protocol::run_folder::{CONFIG, RunFolder};

use crate::Outcome;

pub struct LaunchOptions {
    pub preset: String,
    pub overrides: Vec<String>,
    pub run_dir: Option<PathBuf>,
    pub runs_root: PathBuf,
    pub bin_dir: Option<PathBuf>,
    pub quiet: bool,
    /// Go on with the run in `run_dir` (its config, checkpoints, replay
    /// snapshot and metrics) instead of starting one from `preset`.
    pub resume: bool,
    /// Head of a run that spans hosts: actor hosts join it over the network.
    pub head: Option<HeadOptions>,
}

/// A head's link to its actor hosts.
pub struct HeadOptions {
    /// The zenoh endpoint it listens on, `tls/ADDR:PORT`.
    pub listen: String,
    /// Actors this host runs itself (ids `0..local_actors`); the run's
    /// others join from actor hosts. None: all of them.
    pub local_actors: Option<usize>,
    /// The join token; None: a new random one (a resumed run keeps its own).
    pub token: Option<String>,
    /// Plain TCP instead of TLS (`--plain-tcp`).
    pub plain_tcp: bool,
}

/// Where a head keeps its run's join token.
pub const TOKEN_FILE: &str = "link-token";
/// Where a run keeps the secret its keys derive from (this user's only).
pub const KEY_FILE: &str = "run-key";

/// The run's secret: the one a resumed run's first launch made (a run from
/// before keys existed gets one now), else a new one.
fn run_secret(run_dir: &std::path::Path, resume: bool) -> Result<protocol::auth::Secret> {
    let path = run_dir.join(KEY_FILE);
    if resume && let Ok(text) = std::fs::read_to_string(&path) {
        return protocol::auth::Secret::from_hex(&text).with_context(|| {
            format!(
                "{} is damaged: the run's key; remove it to go on with new keys (a host that joined must join again)",
                path.display()
            )
        });
    }
    let secret = protocol::auth::Secret::new()?;
    protocol::hosts::write_secret(&path, &secret.to_hex())?;
    Ok(secret)
}

/// Checks a head's flags against its run, writes the token file, and says
/// how actor hosts join. Returns the link's flags and the local actors.
fn head_link(
    h: &HeadOptions,
    cfg: &RunConfig,
    run_dir: &std::path::Path,
    bin_dir: &std::path::Path,
) -> Result<supervisor::HeadLink> {
    protocol::hosts::check_endpoint("--listen", &h.listen, h.plain_tcp)?;
    let local = h.local_actors.unwrap_or(cfg.run.actors);
    if local > cfg.run.actors {
        bail!(
            "--local-actors {local}: the run has run.actors = {}; the head runs ids 0..K of them",
            cfg.run.actors
        );
    }
    if !bin_dir.join("link").is_file() {
        bail!(
            "{} is missing: a run that spans hosts needs it; build with `cargo build --release -p hindsight-link`",
            bin_dir.join("link").display()
        );
    }
    let path = run_dir.join(TOKEN_FILE);
    let token = match (&h.token, std::fs::read_to_string(&path)) {
        (Some(t), _) => t.clone(),
        (None, Ok(t)) => t.trim().to_string(),
        (None, Err(_)) => protocol::hosts::new_token()?,
    };
    protocol::hosts::check_token(&token).context("--token")?;
    protocol::hosts::write_secret(&path, &token)?;
    let mut args = vec![
        "--listen".into(),
        h.listen.clone(),
        "--token-file".into(),
        path.display().to_string(),
    ];
    // Only the actor hosts' episodes come in: none into a local actor's inbox.
    if local < cfg.run.actors {
        args.push("--actor-ids".into());
        args.push(format!("{local}..{}", cfg.run.actors));
    }
    let security = if h.plain_tcp {
        eprintln!("{}", protocol::hosts::PLAIN_TCP_WARNING);
        args.push("--plain-tcp".into());
        "--plain-tcp".to_string()
    } else {
        let (cert, key) = (run_dir.join(CERT_FILE), run_dir.join(CERT_KEY_FILE));
        let fp = head_certificate(bin_dir, &h.listen, &cert, &key)?;
        for (flag, file) in [("--cert", &cert), ("--key", &key)] {
            args.push(flag.into());
            args.push(file.display().to_string());
        }
        format!("--cert-sha256 {fp}")
    };
    if local < cfg.run.actors {
        println!(
            "head of run {}: actors {local}..{} join from actor hosts with\n  HINDSIGHT_TOKEN={token} hindsight join --head {} {security} --first-actor {local} --actors {}\n(the token in the environment, not on the command line, where every user of the host can read it)",
            cfg.domain().trim_end_matches('_'),
            cfg.run.actors,
            h.listen,
            cfg.run.actors - local
        );
    }
    Ok(supervisor::HeadLink {
        token: token.clone(),
        args,
        local_actors: local,
    })
}

/// Where a head keeps its certificate for the link, and the key (this
/// user's only): kept for a resume, so its fingerprint stays.
pub const CERT_FILE: &str = "link-cert.pem";
pub const CERT_KEY_FILE: &str = "link-key.pem";

/// The fingerprint of the head's certificate for `listen`, made (or kept)
/// by the link binary, which holds the TLS stack.
fn head_certificate(
    bin_dir: &std::path::Path,
    listen: &str,
    cert: &std::path::Path,
    key: &std::path::Path,
) -> Result<String> {
    let out = std::process::Command::new(bin_dir.join("link"))
        .args(["--make-cert", "--listen", listen])
        .arg("--cert")
        .arg(cert)
        .arg("--key")
        .arg(key)
        .stdin(std::process::Stdio::null())
        .output()
        .context("cannot run the link to make the head's certificate")?;
    let fp = String::from_utf8_lossy(&out.stdout).trim().to_string();
    if !out.status.success() || fp.len() != 64 {
        bail!(
            "cannot make the head's certificate: {}",
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    Ok(fp)
}

pub(crate) fn random_run_id() -> u64 {
    let mut b = [0u8; 8];
    if let Ok(mut f) = File::open("/dev/urandom") {
        use std::io::Read;
        let _ = f.read_exact(&mut b);
    }
    // TOML integers are signed 64-bit: keep the id within 63 bits.
    (u64::from_le_bytes(b) ^ (std::process::id() as u64) << 16 ^ protocol::now_ns())
        & (i64::MAX as u64)
}

/// Where the run's binaries are: `HINDSIGHT_BIN_DIR`, else beside this one.
pub fn default_bin_dir() -> Result<PathBuf> {
    if let Ok(d) = std::env::var("HINDSIGHT_BIN_DIR") {
        return Ok(d.into());
    }
    let exe = std::env::current_exe()?;
    Ok(exe.parent().context("binary has no folder")?.to_path_buf())
}

pub(crate) fn timestamp() -> String {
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

/// Runs one training run to its end. Returns how it ended and its folder.
pub fn launch(opts: &LaunchOptions) -> Result<(Outcome, PathBuf)> {
    let (ipc_dir, ipc_dir_made) = transport::choose_ipc_dir()?;
    let result = launch_in(opts);
    if ipc_dir_made {
        let _ = std::fs::remove_dir_all(&ipc_dir);
    }
    result
}

/// A new run's configuration (its Gymnasium env probed, its algorithm's
/// settings checked and filled in, fresh ids) and its folder, which must
/// hold no run.
fn new_run(opts: &LaunchOptions) -> Result<(RunConfig, PathBuf, supervisor::Earlier)> {
    let mut cfg = RunConfig::load(&opts.preset, &opts.overrides)?;
    if cfg.env.kind == protocol::config::EnvKind::Gymnasium && cfg.env.spec.is_none() {
        // Before anything is written or started: a bad env is refused here.
        cfg.env.spec = Some(gymnasium::probe(&cfg)?);
        cfg.validate()
            .with_context(|| format!("the probed spec of {}", cfg.env.id))?;
    }
    // The algorithm, its fit to the env and its settings, defaults
    // filled in so that config.toml shows all it trains with.
    algos::check(&mut cfg)?;
    cfg.run.run_id = random_run_id();
    // The learner this run's actors take snapshots from (see PolicyHeader).
    cfg.run.learner_id = random_run_id() | 1;
    let run_dir = match &opts.run_dir {
        Some(d) => d.clone(),
        None => opts
            .runs_root
            .join(format!("{}-{}", cfg.run.name, timestamp())),
    };
    resume::check_fresh(&run_dir)?;
    let first = supervisor::Earlier {
        launch: 0,
        lines: Vec::new(),
    };
    Ok((cfg, run_dir, first))
}

/// The folder of the run's binaries, each there.
fn run_bin_dir(opts: &LaunchOptions) -> Result<PathBuf> {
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
    Ok(bin_dir)
}

fn launch_in(opts: &LaunchOptions) -> Result<(Outcome, PathBuf)> {
    // A run killed outright (launcher included) could not clean up: do it now.
    for d in transport::remove_stale_domains() {
        eprintln!(
            "removed the shared memory of a dead run ({})",
            d.trim_end_matches('_')
        );
    }
    let (mut cfg, run_dir, earlier) = if opts.resume {
        let run_dir = opts
            .run_dir
            .clone()
            .context("resuming needs the run's folder")?;
        let (cfg, earlier) = resume::resumable(&run_dir, &opts.overrides)?;
        (cfg, run_dir, earlier)
    } else {
        new_run(opts)?
    };
    std::fs::create_dir_all(RunFolder(&run_dir).logs())?;
    std::fs::create_dir_all(RunFolder(&run_dir).pids())?;
    // The run's keys (`protocol::auth`): config.toml gets the public key its
    // processes check snapshots with; the secret, kept for a resume (whose
    // actor hosts still hold the public key), is this user's only.
    let secret = run_secret(&run_dir, opts.resume)?;
    cfg.run.policy_key = protocol::auth::public_key_hex(&secret.policy_signing());
    let config_path = run_dir.join(CONFIG);
    protocol::tensorfile::write_atomic(&config_path, cfg.to_toml().as_bytes())?;
    resume::record_launch(&run_dir, &earlier)?;
    let bin_dir = run_bin_dir(opts)?;
    let head = match &opts.head {
        Some(h) => Some(head_link(h, &cfg, &run_dir, &bin_dir)?),
        None => None,
    };
    let domain_name = cfg.domain();
    let result = supervisor::supervise(
        &cfg,
        supervisor::Folders {
            run_dir: &run_dir,
            config: &config_path,
            bin_dir: &bin_dir,
        },
        opts.quiet,
        &earlier,
        head,
        secret,
    );
    // Whatever happened, leave nothing of this run in shared memory.
    let removed = transport::remove_domain_files(&domain_name);
    if removed > 0 {
        tracing::debug!(removed, "removed leftover iceoryx2 files");
    }
    result.map(|o| (o, run_dir))
}
