//! The link between the hosts of one run: an iceoryx2 link tunnel over a
//! zenoh session, one process per host. On the head host (replay, learner,
//! evaluator) it listens on an endpoint; on an actor host it connects to
//! the head's. It carries the services that actors use
//! (`transport::crosses_link`): episodes, policy snapshots, stats, the
//! replay's acknowledgements and the wake-up events, each way as it goes.
//!
//! Who can join: the session runs in peer mode with scouting off (no
//! multicast, no gossip), so it neither finds nor is found by anyone; it
//! opens only the endpoints it is given; and zenoh's user-password
//! authentication refuses, before any message, a peer that does not hold
//! the run's join token. What a peer that holds it sends is then checked
//! like any local message. The link runs over QUIC (TLS 1.3) with the
//! head's certificate for the run, pinned by its fingerprint on every actor
//! host (`tls`); plain TCP only when asked for by name.

pub mod claims;
pub mod tls;

use anyhow::{Context, Result, anyhow};
use iceoryx2::prelude::*;
use iceoryx2_integrations_zenoh_link_carrier::ZenohCarrier;
use iceoryx2_link::Link;
use iceoryx2_link_tunnel::Tunnel;
use protocol::RunConfig;
pub use protocol::hosts::{check_endpoint, check_token, new_token};
use protocol::transport::{self, Domain};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;

/// Where the head answers an actor host's request for the run's configuration.
pub const CONFIG_KEY: &str = "hindsight/run/config";
/// The zenoh user name every host of a run authenticates as; the token is
/// the password.
const USER: &str = "hindsight";
/// How often the link looks for services that came or went, on either side.
const DISCOVER_EVERY: Duration = Duration::from_millis(200);

/// Which side of a run this host is.
#[derive(Debug, Clone)]
pub enum Role {
    /// The head: listens on `listen` (a zenoh endpoint, `quic/ADDR:PORT`),
    /// with its certificate and key files (none over plain TCP).
    Head {
        listen: String,
        cert: Option<(PathBuf, PathBuf)>,
    },
    /// An actor host: connects to the head's endpoint, tries again until
    /// it answers, and again whenever the connection is lost. `pin`: the
    /// SHA-256 of the head's certificate (none over plain TCP).
    Join { head: String, pin: Option<String> },
}

/// The link refused the head it reached: not the run's (its certificate
/// is another), so trying again cannot help.
#[derive(Debug)]
pub struct HeadRefused(pub String);

impl std::fmt::Display for HeadRefused {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for HeadRefused {}

/// The exit status of a link that refused its head (EX_NOPERM): its
/// launcher stops rather than restart it.
pub const HEAD_REFUSED_EXIT: u8 = 77;

/// The zenoh configuration of one host's session. `dictionary` is the file
/// of `user:password` lines zenoh checks a peer's credentials against;
/// `head_cert`, on an actor host, the head's certificate as pinned.
pub fn zenoh_config(
    role: &Role,
    token: &str,
    dictionary: &Path,
    head_cert: Option<&Path>,
) -> Result<zenoh::Config> {
    let (listen, connect) = match role {
        Role::Head { listen, .. } => (vec![listen.clone()], Vec::new()),
        Role::Join { head, .. } => (Vec::new(), vec![head.clone()]),
    };
    let path = |p: &Path| p.display().to_string();
    let tls = match (role, head_cert) {
        (
            Role::Head {
                cert: Some((cert, key)),
                ..
            },
            _,
        ) => serde_json::json!({
            "listen_certificate": path(cert),
            "listen_private_key": path(key),
        }),
        (Role::Join { .. }, Some(ca)) => serde_json::json!({
            "root_ca_certificate": path(ca),
            "verify_name_on_connect": true,
        }),
        _ => serde_json::json!({}),
    };
    let text = serde_json::json!({
        "mode": "peer",
        "listen": { "endpoints": listen },
        "connect": {
            "endpoints": connect,
            // Open the session even while the head is away, and keep
            // trying: an actor host may start first, or outlive its head.
            "timeout_ms": -1,
            "exit_on_failure": false,
            "retry": { "period_init_ms": 250, "period_max_ms": 2000, "period_increase_factor": 2.0 },
        },
        "scouting": {
            "multicast": { "enabled": false },
            "gossip": { "enabled": false },
        },
        "transport": {
            "link": { "tls": tls },
            "auth": {
                "usrpwd": {
                    "user": USER,
                    "password": token,
                    "dictionary_file": dictionary.display().to_string(),
                },
            },
        },
        // A full send queue waits instead of dropping: episodes and
        // snapshots are not to be lost on a busy network. Express: sent at
        // once, not held back to fill a batch (an actor waits for the
        // acknowledgement of what it sends).
        "qos": {
            "publication": [
                {
                    "key_exprs": ["iox2/v1/channel/**"],
                    "config": { "congestion_control": "block", "express": true },
                },
            ],
        },
    });
    zenoh::Config::from_json5(&text.to_string()).map_err(|e| anyhow!("zenoh configuration: {e}"))
}

/// Writes the dictionary file for `token` (mode 0600: it holds the token).
pub fn write_dictionary(path: &Path, token: &str) -> Result<()> {
    protocol::hosts::write_secret(path, &format!("{USER}:{token}\n"))
}

/// What a link process is told.
pub struct Options {
    pub role: Role,
    pub token: String,
    /// Head: the run's configuration. Join: where to write the one the
    /// head sends.
    pub config: PathBuf,
    /// The actors whose episodes cross: on the head those of the actor
    /// hosts, on an actor host its own. None: every actor's.
    pub actor_ids: Option<std::ops::Range<u32>>,
    /// An actor host's own random id, the same across its link's restarts,
    /// under which it claims its actor ids from the head.
    pub host_id: String,
}

fn open_session(o: &Options, head_cert: Option<&Path>) -> Result<zenoh::Session> {
    let dictionary = folder(o).join("link-dictionary");
    write_dictionary(&dictionary, &o.token)?;
    let zcfg = zenoh_config(&o.role, &o.token, &dictionary, head_cert)?;
    zenoh::open(zcfg)
        .wait()
        .map_err(|e| anyhow!("cannot open the zenoh session: {e}"))
}

fn folder(o: &Options) -> &Path {
    o.config.parent().unwrap_or(Path::new("."))
}

/// What an actor host knows of its links to the head: the common name
/// the head's certificate must carry (none over plain TCP), the links
/// that carried it, and the first that did not.
#[derive(Default)]
struct HeadCheck {
    cn: Option<String>,
    verified: AtomicU64,
    impostor: AtomicBool,
}

impl HeadCheck {
    /// Err once a link reached a peer without the run's certificate.
    fn check(&self) -> Result<()> {
        if self.impostor.load(Ordering::Relaxed) {
            return Err(HeadRefused(
                "a link reached a peer whose certificate is not the run head's: refused".into(),
            )
            .into());
        }
        Ok(())
    }

    /// Whether the head is known to be the run's.
    fn trusted(&self) -> bool {
        self.cn.is_none() || self.verified.load(Ordering::Relaxed) > 0
    }
}

/// Runs one host's link until a termination signal.
pub fn run(o: &Options) -> Result<()> {
    check_token(&o.token)?;
    // A node's signal handling, before there is a run's domain to join.
    let waiting = Domain::join(&transport::process_domain(), 0, "link-waiting")?;
    let ca = folder(o).join("link-head-cert.pem");
    let mut check = HeadCheck::default();
    if let Role::Join {
        head,
        pin: Some(pin),
    } = &o.role
    {
        match pin_head(head, pin, &ca, &waiting)? {
            Some(cn) => check.cn = Some(cn),
            None => return Ok(()), // stopped while waiting
        }
    }
    // The head shows its certificate on TCP, for actor hosts to pin it
    // before zenoh's session opens.
    if let Role::Head {
        listen,
        cert: Some((cert, key)),
    } = &o.role
    {
        let (host, port) = tls::host_port(listen)?;
        tls::serve_certificate(&host, port, cert, key)?;
    }
    let pinned = check.cn.is_some();
    let check = Arc::new(check);
    let session = open_session(o, pinned.then_some(ca.as_path()))?;
    log_links(&session, &o.role, check.clone())?;
    let cfg = match &o.role {
        Role::Head { listen, .. } => {
            let cfg = RunConfig::load(&o.config.display().to_string(), &[])?;
            tracing::info!(%listen, run = cfg.run.run_id, "head link listening");
            cfg
        }
        Role::Join { head, .. } => {
            let ids = o.actor_ids.clone().unwrap_or(0..u32::MAX);
            let key = format!("{CONFIG_KEY}?{}", claims::params(&ids, &o.host_id));
            match fetch_config(&session, head, &key, &o.config, &waiting, &check)? {
                Some(cfg) => cfg,
                None => return Ok(()), // stopped while waiting
            }
        }
    };
    drop(waiting);
    let remote = o.actor_ids.clone().unwrap_or(0..cfg.run.actors as u32);
    // Declared on the head only; an actor host asks for it.
    let claims = Arc::new(Mutex::new(claims::Claims::default()));
    let _config_reply = match &o.role {
        Role::Head { .. } => Some(serve_config(
            &session,
            cfg.to_toml(),
            claims.clone(),
            remote.clone(),
        )?),
        Role::Join { .. } => None,
    };
    let claims = matches!(o.role, Role::Head { .. }).then_some(&*claims);
    bridge(&session, &cfg, &check, remote, claims)
}

/// Makes TLS handshakes with the head until one shows the certificate
/// `pin` names, and writes it to `out` for zenoh; returns its common
/// name. Refuses at once a head with another certificate. None when
/// stopped first.
fn pin_head(head: &str, pin: &str, out: &Path, waiting: &Domain) -> Result<Option<String>> {
    let (host, port) = tls::host_port(head)?;
    let started = Instant::now();
    let mut said = Duration::ZERO;
    loop {
        match tls::fetch_pinned(&host, port, pin) {
            tls::Fetched::Run { der, cn } => {
                tls::write_pem(out, &der)?;
                tracing::info!(%head, "the head's certificate is the run's");
                return Ok(Some(cn));
            }
            tls::Fetched::Other(fp) => {
                return Err(HeadRefused(format!(
                    "refused the head at {head}: its certificate's SHA-256 is {fp}, not {pin} (--cert-sha256): it is not this run's head, or the join command is another run's"
                ))
                .into());
            }
            tls::Fetched::NoAnswer(why) => {
                if started.elapsed() >= said {
                    tracing::info!(%head, waited_s = started.elapsed().as_secs(), %why, "waiting for the head");
                    said += Duration::from_secs(10);
                }
            }
        }
        if !waiting.sleep(Duration::from_millis(500)) {
            return Ok(None);
        }
    }
}

/// Answers a request for the run's configuration with `toml`, or refuses
/// it when the actor ids it names are not the asking host's to run
/// (`claims`).
fn serve_config(
    session: &zenoh::Session,
    toml: String,
    claims: Arc<Mutex<claims::Claims>>,
    remote: std::ops::Range<u32>,
) -> Result<zenoh::query::Queryable<()>> {
    session
        .declare_queryable(CONFIG_KEY)
        .callback(move |q| {
            let p = q.parameters();
            let asked = match (p.get("ids").and_then(claims::parse_ids), p.get("host")) {
                (Some(ids), Some(host)) => claims
                    .lock()
                    .map_err(|_| "the head's claims are poisoned".to_string())
                    .and_then(|mut c| c.claim(host, &ids, &remote, Instant::now())),
                _ => Err("an actor host names its actor ids and its host id".into()),
            };
            let sent = match asked {
                Ok(()) => q.reply(CONFIG_KEY, toml.clone()).wait(),
                Err(why) => {
                    tracing::warn!(%why, "refused an actor host");
                    q.reply_err(why).wait()
                }
            };
            if let Err(e) = sent {
                tracing::warn!("cannot answer a request for the run's configuration: {e}");
            }
        })
        .wait()
        .map_err(|e| anyhow!("cannot serve the run's configuration: {e}"))
}

/// Asks the head for the run's configuration until it answers; writes it
/// to `out` and reads it back as any configuration file is read (so a bad
/// one is refused with the key it names). None when stopped first.
fn fetch_config(
    session: &zenoh::Session,
    head: &str,
    key: &str,
    out: &Path,
    waiting: &Domain,
    check: &HeadCheck,
) -> Result<Option<RunConfig>> {
    let started = Instant::now();
    let mut said = Duration::ZERO;
    loop {
        check.check()?;
        // Asked only of a head whose certificate was seen on a link.
        if !check.trusted() {
            if started.elapsed() >= said {
                tracing::info!(%head, waited_s = started.elapsed().as_secs(), "the head's certificate is the run's; waiting for its QUIC link (UDP, same port)");
                said += Duration::from_secs(10);
            }
            if !waiting.sleep(Duration::from_millis(100)) {
                return Ok(None);
            }
            continue;
        }
        let replies = session
            .get(key)
            .timeout(Duration::from_secs(2))
            .wait()
            .map_err(|e| anyhow!("cannot ask for the run's configuration: {e}"))?;
        // One head answers: its first reply is the answer.
        if let Ok(reply) = replies.recv() {
            check.check()?;
            let sample = match reply.result() {
                Ok(sample) => sample,
                Err(e) => {
                    let why = e.payload().try_to_string().map(|s| s.into_owned());
                    return Err(HeadRefused(format!(
                        "the head refused this host: {}",
                        why.unwrap_or_else(|_| "(no reason given)".into())
                    ))
                    .into());
                }
            };
            let text = sample
                .payload()
                .try_to_string()
                .map_err(|e| anyhow!("the head sent a configuration that is not text: {e}"))?
                .into_owned();
            protocol::tensorfile::write_atomic(out, text.as_bytes())?;
            let cfg = RunConfig::load(&out.display().to_string(), &[])
                .context("the configuration the head sent is refused")?;
            tracing::info!(%head, run = cfg.run.run_id, "joined the head's run");
            return Ok(Some(cfg));
        }
        if started.elapsed() >= said {
            tracing::info!(%head, waited_s = started.elapsed().as_secs(), "waiting for the head to answer");
            said += Duration::from_secs(10);
        }
        if !waiting.sleep(Duration::from_millis(500)) {
            return Ok(None);
        }
    }
}

/// Bridges the run's services that cross hosts until a termination signal.
fn bridge(
    session: &zenoh::Session,
    cfg: &RunConfig,
    check: &HeadCheck,
    remote: std::ops::Range<u32>,
    claims: Option<&Mutex<claims::Claims>>,
) -> Result<()> {
    let domain = Domain::join(&cfg.domain(), cfg.run.run_id, "link")?;
    // They exist with the run's settings before the link mirrors them.
    let _held = domain.hold_linked_services(cfg.run.actors, cfg.replay.inbox_episodes)?;
    // The link's publishers drop for a full receiver rather than wait: it
    // is also a receiver of what it publishes (drained in the same thread),
    // and a remote actor sends again what the replay does not acknowledge.
    let mut config = domain.config().clone();
    config.defaults.publish_subscribe.backpressure_strategy =
        iceoryx2::port::backpressure_strategy::BackpressureStrategy::DiscardData;
    let node = NodeBuilder::new()
        .name(&NodeName::new("link-bridge").map_err(|e| anyhow!("{e:?}"))?)
        .config(&config)
        .create::<transport::Ipc>()
        .map_err(|e| anyhow!("cannot create the link's node: {e:?}"))?;
    let carrier = ZenohCarrier::open(session.clone())
        .map_err(|e| anyhow!("cannot open the zenoh carrier: {e}"))?;
    let mut link = Link::new(node, Tunnel::new(carrier, &config)).with_filter({
        let remote = remote.clone();
        move |name| transport::crosses_link_for(name.as_str(), &remote)
    });
    let listener = link
        .listener()
        .map_err(|e| anyhow!("cannot create the link's wake listener: {e}"))?;
    // On the head: which actors report, for the claims of actor hosts.
    let stats = match claims {
        Some(_) => Some(domain.stats_subscriber()?),
        None => None,
    };
    let mut last_discover = Instant::now() - DISCOVER_EVERY;
    let mut failures = 0u64;
    while domain.keep_running() {
        // Nothing more crosses once a peer without the run's certificate
        // was reached.
        check.check()?;
        if let (Some(stats), Some(claims)) = (&stats, claims) {
            let now = Instant::now();
            for _ in 0..256 {
                let Ok(Some(s)) = stats.receive() else { break };
                let m = s.payload();
                if protocol::validate_stats(m, cfg.run.run_id).is_ok()
                    && m.source == protocol::Source::Actor as u32
                    && remote.contains(&m.source_id)
                    && let Ok(mut c) = claims.lock()
                {
                    c.active(m.source_id, now);
                }
            }
        }
        // Woken by what arrives over the network; what the local side
        // publishes is picked up within the millisecond.
        let _ = listener.timed_wait(|_| {}, Duration::from_millis(1));
        if last_discover.elapsed() >= DISCOVER_EVERY {
            last_discover = Instant::now();
            if let Err(e) = link.discover() {
                failures += 1;
                if failures.is_power_of_two() {
                    tracing::warn!(failures, "link discovery failed: {e}");
                }
            }
        }
        if let Err(e) = link.propagate() {
            failures += 1;
            if failures.is_power_of_two() {
                tracing::warn!(failures, "link propagation failed: {e}");
            }
        }
    }
    tracing::info!("link stopping");
    Ok(())
}

/// Logs every network link to a peer as it comes and goes: actor hosts
/// joining and leaving on the head, the head lost and found again on an
/// actor host (also after a reconnection that zenoh's peer list would not
/// show, same peer).
fn log_links(session: &zenoh::Session, role: &Role, check: Arc<HeadCheck>) -> Result<()> {
    let role = role.clone();
    session
        .info()
        .link_events_listener()
        .history(true)
        .callback(move |e| {
            let (l, up) = (e.link(), e.kind() == zenoh::sample::SampleKind::Put);
            if let (Some(cn), true) = (&check.cn, up) {
                if tls::is_head(l.auth_identifier(), cn) {
                    check.verified.fetch_add(1, Ordering::Relaxed);
                } else {
                    check.impostor.store(true, Ordering::Relaxed);
                    tracing::error!(to = %l.dst(), id = ?l.auth_identifier(), "a link reached a peer without the run head's certificate");
                }
            }
            match (&role, up) {
                (Role::Head { .. }, true) => {
                    tracing::info!(from = %l.dst(), "an actor host joined")
                }
                (Role::Head { .. }, false) => {
                    tracing::warn!(from = %l.dst(), "an actor host left")
                }
                (Role::Join { head, .. }, true) => tracing::info!(%head, "connected to the head"),
                (Role::Join { head, .. }, false) => {
                    tracing::warn!(%head, "lost the head; waiting for it to come back")
                }
            }
        })
        .background()
        .wait()
        .map_err(|e| anyhow!("cannot watch the session's links: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_session_neither_scouts_nor_listens_unasked() {
        let c = zenoh_config(
            &Role::Join {
                head: "quic/10.0.0.1:7447".into(),
                pin: Some("00".repeat(32)),
            },
            "0123456789abcdef",
            Path::new("/nonexistent"),
            Some(Path::new("/nonexistent-ca")),
        )
        .unwrap();
        let get = |k: &str| c.get_json(k).unwrap();
        assert_eq!(get("mode"), "\"peer\"");
        assert_eq!(get("scouting/multicast/enabled"), "false");
        assert_eq!(get("scouting/gossip/enabled"), "false");
        assert!(get("connect/endpoints").contains("quic/10.0.0.1:7447"));
        assert_eq!(get("listen/endpoints"), "[]");
        assert_eq!(get("transport/link/tls/verify_name_on_connect"), "true");
        assert!(get("transport/link/tls/root_ca_certificate").contains("nonexistent-ca"));
    }

    /// Real sessions over QUIC on loopback: a peer that pinned the head's
    /// certificate and holds the run's token gets in; one with another
    /// token does not, nor does a pin of another certificate get past the
    /// handshake; and the session's link carries the run's common name.
    #[test]
    fn only_a_peer_with_the_token_and_the_pin_joins() {
        let dir = std::env::temp_dir().join(format!("hindsight-link-auth-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // Below Linux's ephemeral ports (32768 up), which connections take.
        let port = 20_000 + (std::process::id() % 12_000) as u16;
        let listen = format!("quic/127.0.0.1:{port}");
        let (cert, key) = (dir.join("cert.pem"), dir.join("key.pem"));
        let pin = tls::head_certificate("127.0.0.1", &cert, &key).unwrap();
        tls::serve_certificate("127.0.0.1", port, &cert, &key).unwrap();
        let token = new_token().unwrap();
        let session = |role: Role, token: &str, name: &str, ca: Option<&Path>| {
            let dictionary = dir.join(name);
            write_dictionary(&dictionary, token).unwrap();
            zenoh::open(zenoh_config(&role, token, &dictionary, ca).unwrap())
                .wait()
                .unwrap()
        };
        let head = session(
            Role::Head {
                listen: listen.clone(),
                cert: Some((cert.clone(), key.clone())),
            },
            &token,
            "head",
            None,
        );
        let t = Instant::now();
        let (der, cn) = loop {
            match tls::fetch_pinned("127.0.0.1", port, &pin) {
                tls::Fetched::Run { der, cn } => break (der, cn),
                other => {
                    assert!(t.elapsed() < Duration::from_secs(10), "{other:?}");
                    std::thread::sleep(Duration::from_millis(100));
                }
            }
        };
        assert_eq!(tls::fingerprint(&der), pin);
        match tls::fetch_pinned("127.0.0.1", port, &"0".repeat(64)) {
            tls::Fetched::Other(fp) => assert_eq!(fp, pin),
            other => panic!("a wrong pin was not refused: {other:?}"),
        }
        let ca = dir.join("ca.pem");
        tls::write_pem(&ca, &der).unwrap();
        let join = |name: &str| Role::Join {
            head: listen.clone(),
            pin: Some(name.into()),
        };
        let peers = |s: &zenoh::Session| s.info().peers_zid().wait().count();
        let wait_for = |s: &zenoh::Session, n: usize| {
            let t = Instant::now();
            while peers(s) != n && t.elapsed() < Duration::from_secs(5) {
                std::thread::sleep(Duration::from_millis(50));
            }
            peers(s)
        };
        let stranger = session(join("s"), &new_token().unwrap(), "stranger", Some(&ca));
        std::thread::sleep(Duration::from_secs(2));
        assert_eq!(peers(&head), 0, "a peer with another token is refused");
        assert_eq!(peers(&stranger), 0);
        let member = session(join("m"), &token, "member", Some(&ca));
        assert_eq!(wait_for(&head, 1), 1, "a peer with the run's token joins");
        assert_eq!(wait_for(&member, 1), 1);
        let ids: Vec<Option<String>> = member
            .info()
            .links()
            .wait()
            .map(|l| l.auth_identifier().map(str::to_string))
            .collect();
        assert!(
            ids.iter().all(|id| tls::is_head(id.as_deref(), &cn)) && !ids.is_empty(),
            "{ids:?} / {cn}"
        );
        drop((stranger, member, head));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
