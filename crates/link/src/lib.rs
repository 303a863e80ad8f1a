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
//! like any local message.

use anyhow::{Context, Result, anyhow};
use iceoryx2::prelude::*;
use iceoryx2_integrations_zenoh_link_carrier::ZenohCarrier;
use iceoryx2_link::Link;
use iceoryx2_link_tunnel::Tunnel;
use protocol::RunConfig;
pub use protocol::hosts::{check_endpoint, check_token, new_token};
use protocol::transport::{self, Domain};
use std::path::{Path, PathBuf};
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
    /// The head: listens on `listen` (a zenoh endpoint, `tcp/ADDR:PORT`).
    Head { listen: String },
    /// An actor host: connects to the head's endpoint, tries again until
    /// it answers, and again whenever the connection is lost.
    Join { head: String },
}

/// The zenoh configuration of one host's session. `dictionary` is the file
/// of `user:password` lines zenoh checks a peer's credentials against.
pub fn zenoh_config(role: &Role, token: &str, dictionary: &Path) -> Result<zenoh::Config> {
    let (listen, connect) = match role {
        Role::Head { listen } => (vec![listen.clone()], Vec::new()),
        Role::Join { head } => (Vec::new(), vec![head.clone()]),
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
}

fn open_session(o: &Options) -> Result<zenoh::Session> {
    check_token(&o.token)?;
    let dir = o.config.parent().unwrap_or(Path::new("."));
    let dictionary = dir.join("link-dictionary");
    write_dictionary(&dictionary, &o.token)?;
    let zcfg = zenoh_config(&o.role, &o.token, &dictionary)?;
    zenoh::open(zcfg)
        .wait()
        .map_err(|e| anyhow!("cannot open the zenoh session: {e}"))
}

/// Runs one host's link until a termination signal.
pub fn run(o: &Options) -> Result<()> {
    let session = open_session(o)?;
    log_links(&session, &o.role)?;
    let cfg = match &o.role {
        Role::Head { listen } => {
            let cfg = RunConfig::load(&o.config.display().to_string(), &[])?;
            tracing::info!(%listen, run = cfg.run.run_id, "head link listening");
            cfg
        }
        Role::Join { head } => match fetch_config(&session, head, &o.config)? {
            Some(cfg) => cfg,
            None => return Ok(()), // stopped while waiting
        },
    };
    // Declared on the head only; an actor host asks for it.
    let _config_reply = match &o.role {
        Role::Head { .. } => Some(serve_config(&session, cfg.to_toml())?),
        Role::Join { .. } => None,
    };
    bridge(&session, &cfg)
}

/// Answers every request for the run's configuration with `toml`.
fn serve_config(session: &zenoh::Session, toml: String) -> Result<zenoh::query::Queryable<()>> {
    session
        .declare_queryable(CONFIG_KEY)
        .callback(move |q| {
            if let Err(e) = q.reply(CONFIG_KEY, toml.clone()).wait() {
                tracing::warn!("cannot answer a request for the run's configuration: {e}");
            }
        })
        .wait()
        .map_err(|e| anyhow!("cannot serve the run's configuration: {e}"))
}

/// Asks the head for the run's configuration until it answers; writes it
/// to `out` and reads it back as any configuration file is read (so a bad
/// one is refused with the key it names). None when stopped first.
fn fetch_config(session: &zenoh::Session, head: &str, out: &Path) -> Result<Option<RunConfig>> {
    // A node's signal handling, before there is a run's domain to join.
    let waiting = Domain::join(&transport::process_domain(), 0, "link-waiting")?;
    let started = Instant::now();
    let mut said = Duration::ZERO;
    loop {
        let replies = session
            .get(CONFIG_KEY)
            .timeout(Duration::from_secs(2))
            .wait()
            .map_err(|e| anyhow!("cannot ask for the run's configuration: {e}"))?;
        while let Ok(reply) = replies.recv() {
            let Ok(sample) = reply.result() else { continue };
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
fn bridge(session: &zenoh::Session, cfg: &RunConfig) -> Result<()> {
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
    let mut link = Link::new(node, Tunnel::new(carrier, &config))
        .with_filter(|name| transport::crosses_link(name.as_str()));
    let listener = link
        .listener()
        .map_err(|e| anyhow!("cannot create the link's wake listener: {e}"))?;
    let mut last_discover = Instant::now() - DISCOVER_EVERY;
    let mut failures = 0u64;
    while domain.keep_running() {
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
fn log_links(session: &zenoh::Session, role: &Role) -> Result<()> {
    let role = role.clone();
    session
        .info()
        .link_events_listener()
        .callback(move |e| {
            let (l, up) = (e.link(), e.kind() == zenoh::sample::SampleKind::Put);
            match (&role, up) {
                (Role::Head { .. }, true) => {
                    tracing::info!(from = %l.dst(), "an actor host joined")
                }
                (Role::Head { .. }, false) => {
                    tracing::warn!(from = %l.dst(), "an actor host left")
                }
                (Role::Join { head }, true) => tracing::info!(%head, "connected to the head"),
                (Role::Join { head }, false) => {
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
                head: "tcp/10.0.0.1:7447".into(),
            },
            "0123456789abcdef",
            Path::new("/nonexistent"),
        )
        .unwrap();
        let get = |k: &str| c.get_json(k).unwrap();
        assert_eq!(get("mode"), "\"peer\"");
        assert_eq!(get("scouting/multicast/enabled"), "false");
        assert_eq!(get("scouting/gossip/enabled"), "false");
        assert!(get("connect/endpoints").contains("tcp/10.0.0.1:7447"));
        assert_eq!(get("listen/endpoints"), "[]");
    }

    /// Real sessions on loopback: a peer with the run's token gets in, one
    /// with another token does not.
    #[test]
    fn only_a_peer_with_the_token_joins() {
        let dir = std::env::temp_dir().join(format!("hindsight-link-auth-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let port = 20_000 + std::process::id() % 20_000;
        let listen = format!("tcp/127.0.0.1:{port}");
        let token = new_token().unwrap();
        let session = |role: Role, token: &str, name: &str| {
            let dictionary = dir.join(name);
            write_dictionary(&dictionary, token).unwrap();
            zenoh::open(zenoh_config(&role, token, &dictionary).unwrap())
                .wait()
                .unwrap()
        };
        let head = session(
            Role::Head {
                listen: listen.clone(),
            },
            &token,
            "head",
        );
        let peers = |s: &zenoh::Session| s.info().peers_zid().wait().count();
        let wait_for = |s: &zenoh::Session, n: usize| {
            let t = Instant::now();
            while peers(s) != n && t.elapsed() < Duration::from_secs(5) {
                std::thread::sleep(Duration::from_millis(50));
            }
            peers(s)
        };
        let stranger = session(
            Role::Join {
                head: listen.clone(),
            },
            &new_token().unwrap(),
            "stranger",
        );
        std::thread::sleep(Duration::from_secs(2));
        assert_eq!(peers(&head), 0, "a peer with another token is refused");
        assert_eq!(peers(&stranger), 0);
        let member = session(Role::Join { head: listen }, &token, "member");
        assert_eq!(wait_for(&head, 1), 1, "a peer with the run's token joins");
        assert_eq!(wait_for(&member, 1), 1);
        drop((stranger, member, head));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
