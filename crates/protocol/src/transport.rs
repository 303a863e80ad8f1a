//! The services of one run. Every process opens them through these helpers
//! so that all sides ask for the same quality of service, inside the run's
//! own iceoryx2 domain (a file-name prefix unique to the run).

use crate::messages::*;
use crate::stats::StatsMsg;
use anyhow::{Context, Result, anyhow, bail};
use iceoryx2::port::{BackpressureAction, SendError};
use iceoryx2::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// Set once this process's node has seen SIGINT or SIGTERM. Its body then
/// returns, and the process exits 130 rather than 0: 0 means its work is
/// done, which is how the launcher tells a finished process from a stopped one.
static SIGNALLED: AtomicBool = AtomicBool::new(false);

/// Whether a termination signal stopped this process.
pub fn signalled() -> bool {
    SIGNALLED.load(Ordering::Relaxed)
}

fn note(ok: bool) -> bool {
    if !ok {
        SIGNALLED.store(true, Ordering::Relaxed);
    }
    ok
}

pub type Ipc = ipc::Service;
pub type SlicePublisher<H> = iceoryx2::port::publisher::Publisher<Ipc, [f32], H>;
pub type SliceSubscriber<H> = iceoryx2::port::subscriber::Subscriber<Ipc, [f32], H>;
pub type Publisher<T> = iceoryx2::port::publisher::Publisher<Ipc, T, ()>;
pub type Subscriber<T> = iceoryx2::port::subscriber::Subscriber<Ipc, T, ()>;
pub type Listener = iceoryx2::port::listener::Listener<Ipc>;
pub type Notifier = iceoryx2::port::notifier::Notifier<Ipc>;

/// Each actor has its own episode service (`hindsight/episodes/<id>`): the
/// replay service reads them in turn, so no actor starves another under
/// backpressure (a subscriber always drains its first publisher first).
pub const EPISODES: &str = "hindsight/episodes";
pub const POLICY: &str = "hindsight/policy";
pub const BATCH_REQUESTS: &str = "hindsight/batch-requests";
pub const BATCHES: &str = "hindsight/batches";
pub const STATS: &str = "hindsight/stats";
/// The replay's acknowledgements of episodes taken (`InboxAck`), for actors
/// behind a link.
pub const EPISODE_ACKS: &str = "hindsight/episode-acks";
/// Wakes the replay service: an episode or a batch request arrived.
pub const REPLAY_WAKE: &str = "hindsight/wake/replay";
/// Wakes the learner: a batch arrived.
pub const LEARNER_WAKE: &str = "hindsight/wake/learner";
/// Wakes actors: replay has room again, or a policy arrived.
pub const ACTOR_WAKE: &str = "hindsight/wake/actors";

const MAX_NODES: usize = 128;
const MAX_PORTS: usize = 64;
/// Batches a learner's inbox holds.
pub const BATCH_INBOX: usize = 8;
const STATS_INBOX: usize = 512;
/// Acknowledgements an actor's inbox holds: each is a running maximum, so
/// one overwritten loses nothing the next does not say.
const ACK_INBOX: usize = 64;

/// Whether a service crosses a link between hosts: what actors send and
/// receive. Batches and their requests stay on the head, with the replay
/// and the learner.
pub fn crosses_link(name: &str) -> bool {
    crosses_link_for(name, &(0..u32::MAX))
}

/// Whether a service crosses a link that carries the episodes of the
/// actors `remote` only (those on the far side, for a head; its own, for
/// an actor host): no episode can cross into another actor's inbox.
pub fn crosses_link_for(name: &str, remote: &std::ops::Range<u32>) -> bool {
    name.strip_prefix(EPISODES).is_some_and(|id| {
        id.strip_prefix('/')
            .and_then(|id| id.parse::<u32>().ok())
            .is_some_and(|id| remote.contains(&id))
    }) || [POLICY, STATS, EPISODE_ACKS, REPLAY_WAKE, ACTOR_WAKE].contains(&name)
}

/// The services a link carries, held open (no ports) so that they exist
/// with the run's settings before the link mirrors them: a mirror the link
/// created itself would take iceoryx2's defaults, and the run's processes
/// could not open it with theirs.
pub struct HeldServices {
    _episodes: Vec<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, [f32], EpisodeHeader>,
    >,
    _policy:
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, [f32], PolicyHeader>,
    _stats: iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, StatsMsg, ()>,
    _acks: iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, InboxAck, ()>,
    _events: Vec<iceoryx2::service::port_factory::event::PortFactory<Ipc>>,
}

/// Names the folder of this user's iceoryx2 files; the launcher sets it for
/// the processes it starts, so that they all use the folder it chose.
pub const IPC_DIR_ENV: &str = "HINDSIGHT_IPC_DIR";

/// The folder this process keeps its iceoryx2 files in, once chosen.
static IPC_DIR: std::sync::OnceLock<std::result::Result<PathBuf, String>> =
    std::sync::OnceLock::new();

fn euid() -> u32 {
    // SAFETY: geteuid cannot fail and touches no memory.
    unsafe { libc::geteuid() }
}

/// This user's default folder for iceoryx2's files. iceoryx2's own default
/// (`/tmp/iceoryx2`) is one folder for every user: whoever makes it first
/// owns it, and with it every other user's runs.
pub fn default_ipc_dir() -> PathBuf {
    PathBuf::from(format!("/tmp/hindsight-{}", euid()))
}

/// Refuses a folder for iceoryx2's files that is not this user's alone: not
/// a folder (a link, say), another user's, or open to others. Another user
/// could read or change a run's messages through such a folder, or block
/// its services by taking their names.
pub fn check_private_dir(dir: &Path) -> Result<()> {
    use std::os::unix::fs::MetadataExt;
    let m = std::fs::symlink_metadata(dir)
        .with_context(|| format!("cannot inspect {}", dir.display()))?;
    if !m.file_type().is_dir() {
        bail!("{} is not a folder", dir.display());
    }
    if m.uid() != euid() {
        bail!(
            "{} belongs to user id {}, not to this user ({}): another user made it",
            dir.display(),
            m.uid(),
            euid()
        );
    }
    if m.mode() & 0o077 != 0 {
        bail!(
            "{} has mode {:o}: other users may use it (it must be 0700)",
            dir.display(),
            m.mode() & 0o777
        );
    }
    Ok(())
}

/// Makes `dir` (mode 0700) unless it exists, then checks that it is this
/// user's alone.
fn make_private_dir(dir: &Path) -> Result<()> {
    use std::os::unix::fs::DirBuilderExt;
    match std::fs::DirBuilder::new().mode(0o700).create(dir) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
        Err(e) => return Err(e).with_context(|| format!("cannot make {}", dir.display())),
    }
    check_private_dir(dir)
}

/// The folder of this process's iceoryx2 files: the one `HINDSIGHT_IPC_DIR`
/// names, or this user's default; either is refused unless it is this
/// user's alone.
pub fn ipc_dir() -> Result<PathBuf> {
    IPC_DIR
        .get_or_init(|| {
            let r = match std::env::var_os(IPC_DIR_ENV) {
                Some(d) => {
                    let d = PathBuf::from(d);
                    check_private_dir(&d).map(|()| d)
                }
                None => {
                    let d = default_ipc_dir();
                    make_private_dir(&d).map(|()| d)
                }
            };
            r.map_err(|e| {
                format!("{e:#}. Remove it, or name a folder of yours (mode 0700) in {IPC_DIR_ENV}")
            })
        })
        .clone()
        .map_err(|e| anyhow!(e))
}

/// For a launcher: the folder its run's iceoryx2 files go in, and whether
/// it was made for this run alone (to be removed at its end). Where this
/// user's default folder is taken by another user, a new private folder
/// is made, so that no other user can keep this one from starting a run.
pub fn choose_ipc_dir() -> Result<(PathBuf, bool)> {
    if std::env::var_os(IPC_DIR_ENV).is_some() {
        return Ok((ipc_dir()?, false));
    }
    let default = default_ipc_dir();
    if let Err(e) = make_private_dir(&default) {
        use std::os::unix::fs::DirBuilderExt;
        let mut bytes = [0u8; 8];
        crate::auth::fill_random(&mut bytes)?;
        let fresh = PathBuf::from(format!(
            "{}-{:016x}",
            default.display(),
            u64::from_le_bytes(bytes)
        ));
        // create, not create_all: it is new, so it is ours.
        std::fs::DirBuilder::new()
            .mode(0o700)
            .create(&fresh)
            .with_context(|| format!("cannot make {}", fresh.display()))?;
        check_private_dir(&fresh)?;
        eprintln!(
            "warning: {e:#}; this run keeps its iceoryx2 files in {} instead",
            fresh.display()
        );
        let _ = IPC_DIR.set(Ok(fresh.clone()));
        return Ok((fresh, true));
    }
    let _ = IPC_DIR.set(Ok(default.clone()));
    Ok((default, false))
}

/// The iceoryx2 configuration of a run's domain: the default one with the
/// domain as its prefix and this user's own folder as its root.
fn domain_config(domain: &str) -> Result<Config> {
    let mut cfg = Config::default();
    cfg.global.prefix = FileName::new(domain.as_bytes())
        .map_err(|e| anyhow!("invalid domain name {domain:?}: {e:?}"))?;
    let mut root = ipc_dir()?.display().to_string();
    if !root.ends_with('/') {
        root.push('/');
    }
    let root = iceoryx2::prelude::Path::new(root.as_bytes())
        .map_err(|e| anyhow!("{IPC_DIR_ENV}={root:?} cannot hold iceoryx2's files: {e:?}"))?;
    cfg.global.set_root_path(&root);
    Ok(cfg)
}

/// The nodes of a domain not known dead, and the dead ones; none when they
/// cannot be listed. A node being created (or one this user cannot
/// inspect) is not listed as alive yet, yet its process uses the domain:
/// only a dead node is unused.
fn node_counts(cfg: &Config) -> Option<(usize, usize)> {
    let (mut in_use, mut dead) = (0, 0);
    Node::<Ipc>::list(cfg, |state| {
        match state {
            NodeState::Dead(_) => dead += 1,
            _ => in_use += 1,
        }
        CallbackProgression::Continue
    })
    .ok()?;
    Some((in_use, dead))
}

fn nodes_in_use(cfg: &Config) -> Option<usize> {
    node_counts(cfg).map(|(in_use, _)| in_use)
}

/// Seconds since the newest file of `domain` in `/dev/shm` changed.
fn domain_files_age_s(domain: &str) -> f64 {
    std::fs::read_dir("/dev/shm")
        .map(|rd| {
            rd.flatten()
                .filter(|e| e.file_name().to_string_lossy().starts_with(domain))
                .filter_map(|e| e.metadata().ok()?.modified().ok()?.elapsed().ok())
                .map(|d| d.as_secs_f64())
                .fold(f64::INFINITY, f64::min)
        })
        .unwrap_or(f64::INFINITY)
}

/// Whether any process this one can inspect has a file of `domain` mapped.
fn mapped_by_any(domain: &str) -> bool {
    std::fs::read_dir("/proc").is_ok_and(|rd| {
        rd.flatten()
            .filter_map(|e| e.file_name().to_str()?.parse::<u32>().ok())
            .any(|pid| maps_domain(pid, domain))
    })
}

/// Whether process `pid` has a shared-memory file of `domain` mapped.
fn maps_domain(pid: u32, domain: &str) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/maps"))
        .is_ok_and(|m| m.contains(&format!("/dev/shm/{domain}")))
}

/// The exit status of a process that could not open a port of its run
/// because every one of them is taken (EX_TEMPFAIL): by a process that is
/// not of the run, since the run's own never use them all.
pub const PORTS_TAKEN_EXIT: u8 = 75;

/// Every port (or node place) of a service is taken.
#[derive(Debug)]
pub struct PortsTaken(pub String);

impl std::fmt::Display for PortsTaken {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: every port of the service is taken", self.0)
    }
}

impl std::error::Error for PortsTaken {}

/// A port-creation failure; [`PortsTaken`] when the service is full.
fn port_error(what: impl std::fmt::Display, e: impl std::fmt::Debug) -> anyhow::Error {
    let e = format!("{e:?}");
    // iceoryx2 spells "full" as an `ExceedsMax...` variant in each of a
    // dozen error enums (publishers, subscribers, notifiers, listeners,
    // nodes), some nested in others.
    if e.contains("ExceedsMaxSupported") || e.contains("ExceedsMaxNumberOfNodes") {
        anyhow::Error::new(PortsTaken(format!("{what} ({e})")))
    } else {
        anyhow!("{what}: {e}")
    }
}

/// Live processes with a node in `domain` that are not among `ours`:
/// (pid, node name). A node's details are written by its own process, so
/// a pid is taken only where it is plausible (not 0, 1 or negative as a
/// signed pid) and that process maps a file of the domain from
/// `/dev/shm` (so a forged pid, or one of another pid namespace, is left
/// alone).
pub fn foreign_nodes(domain: &str, ours: &[u32]) -> Vec<(u32, String)> {
    let Ok(cfg) = domain_config(domain) else {
        return Vec::new();
    };
    let mut found = Vec::new();
    let _ = Node::<Ipc>::list(&cfg, |state| {
        if let NodeState::Alive(view) = state
            && let Some(d) = iceoryx2::node::NodeView::details(&view)
        {
            let pid = d.process_id().value();
            if let Ok(pid) = u32::try_from(pid)
                && (2..=i32::MAX as u32).contains(&pid)
                && !ours.contains(&pid)
                && maps_domain(pid, domain)
            {
                found.push((pid, d.name().to_string()));
            }
        }
        CallbackProgression::Continue
    });
    found.sort();
    found.dedup();
    found
}

/// Result of offering a message to its receivers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Delivery {
    /// Reached this many receivers.
    Delivered(usize),
    /// No receiver exists (yet): the message was not taken.
    NoReceiver,
    /// A receiver's inbox is full: the message was not taken (backpressure).
    Full,
}

/// A domain of this process alone (named like a run's, so that cleanup
/// finds it): for a process that waits for signals before it knows its
/// run, such as an actor host's link asking the head for the run.
pub fn process_domain() -> String {
    // Random, not the pid: another user cannot make its files first.
    static ID: std::sync::OnceLock<u64> = std::sync::OnceLock::new();
    let id = ID.get_or_init(|| {
        let mut b = [0u8; 8];
        let _ = crate::auth::fill_random(&mut b);
        u64::from_le_bytes(b) ^ std::process::id() as u64
    });
    format!(
        "hs{:016x}_",
        (id & 0x00ff_ffff_ffff_ffff) | 0x7e00_0000_0000_0000
    )
}

/// One process's handle on a run's domain. Dropped last (declare it
/// first): the last process of a domain to leave removes its files.
pub struct Domain {
    node: Option<Node<Ipc>>,
    pub run_id: u64,
    config: Config,
    prefix: String,
}

impl Drop for Domain {
    fn drop(&mut self) {
        // Our node (and its ports, dropped before it) goes first; then count who is left.
        drop(self.node.take());
        if nodes_in_use(&self.config) == Some(0) {
            // iceoryx2 keeps a per-domain management file after the last
            // node has gone; nothing of a finished run may stay in /dev/shm.
            remove_domain_files(&self.prefix);
        }
    }
}

impl Domain {
    pub fn join(domain: &str, run_id: u64, node_name: &str) -> Result<Self> {
        let cfg = domain_config(domain)?;
        let node = NodeBuilder::new()
            .name(&NodeName::new(node_name).map_err(|e| anyhow!("bad node name: {e:?}"))?)
            .config(&cfg)
            .create::<Ipc>()
            .map_err(|e| port_error("cannot create iceoryx2 node", e))?;
        restrict_global_segment(domain);
        Ok(Domain {
            node: Some(node),
            run_id,
            config: cfg,
            prefix: domain.to_string(),
        })
    }

    pub fn node(&self) -> &Node<Ipc> {
        self.node
            .as_ref()
            .expect("the node lives until the domain is dropped")
    }

    /// The iceoryx2 configuration of the domain, for another node of this
    /// process in it (a link's).
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// False once SIGINT or SIGTERM arrived.
    pub fn keep_running(&self) -> bool {
        note(self.node().wait(Duration::ZERO).is_ok())
    }

    /// Sleeps without spinning; false once a termination signal arrived.
    pub fn sleep(&self, d: Duration) -> bool {
        note(self.node().wait(d).is_ok())
    }

    fn name(name: &str) -> Result<ServiceName> {
        ServiceName::new(name).map_err(|e| anyhow!("bad service name {name}: {e:?}"))
    }

    fn event(
        &self,
        name: &str,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<Ipc>> {
        self.node()
            .service_builder(&Self::name(name)?)
            .event()
            .max_nodes(MAX_NODES)
            .max_listeners(MAX_PORTS)
            .max_notifiers(MAX_PORTS)
            .open_or_create()
            .map_err(|e| port_error(format!("cannot open event service {name}"), e))
    }

    pub fn listener(&self, name: &str) -> Result<Listener> {
        self.event(name)?
            .listener_builder()
            .create()
            .map_err(|e| port_error(format!("cannot create listener on {name}"), e))
    }

    pub fn notifier(&self, name: &str) -> Result<Notifier> {
        self.event(name)?
            .notifier_builder()
            .create()
            .map_err(|e| port_error(format!("cannot create notifier on {name}"), e))
    }

    fn episodes(
        &self,
        actor: u32,
        inbox: usize,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, [f32], EpisodeHeader>,
    > {
        self.node()
            .service_builder(&Self::name(&format!("{EPISODES}/{actor}"))?)
            .publish_subscribe::<[f32]>()
            .user_header::<EpisodeHeader>()
            // Episodes are never overwritten: a full inbox pushes back on the actor.
            .enable_safe_overflow(false)
            .subscriber_max_buffer_size(inbox)
            .subscriber_max_borrowed_samples(2)
            .history_size(0)
            .max_publishers(4)
            .max_subscribers(4)
            .max_nodes(MAX_NODES)
            .open_or_create()
            .map_err(|e| port_error(format!("cannot open {EPISODES}/{actor}"), e))
    }

    pub fn episode_publisher(
        &self,
        actor: u32,
        inbox: usize,
        max_len: usize,
    ) -> Result<SlicePublisher<EpisodeHeader>> {
        self.episodes(actor, inbox)?
            .publisher_builder()
            .initial_max_slice_len(max_len)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            // Fail the send at once on a full inbox; the actor keeps the
            // episode and waits for the replay's wake-up to try again.
            .set_backpressure_handler(|_| BackpressureAction::DiscardDataAndFail)
            .create()
            .map_err(|e| port_error("cannot create episode publisher", e))
    }

    pub fn episode_subscriber(
        &self,
        actor: u32,
        inbox: usize,
    ) -> Result<SliceSubscriber<EpisodeHeader>> {
        self.episodes(actor, inbox)?
            .subscriber_builder()
            .buffer_size(inbox)
            .create()
            .map_err(|e| port_error("cannot create episode subscriber", e))
    }

    fn policy(
        &self,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, [f32], PolicyHeader>,
    > {
        self.node()
            .service_builder(&Self::name(POLICY)?)
            .publish_subscribe::<[f32]>()
            .user_header::<PolicyHeader>()
            // Latest wins; a late joiner gets the newest at once.
            .enable_safe_overflow(true)
            .history_size(1)
            .subscriber_max_buffer_size(1)
            .subscriber_max_borrowed_samples(1)
            .max_publishers(2)
            .max_subscribers(MAX_PORTS)
            .max_nodes(MAX_NODES)
            .open_or_create()
            .map_err(|e| port_error(format!("cannot open {POLICY}"), e))
    }

    pub fn policy_publisher(&self, max_len: usize) -> Result<SlicePublisher<PolicyHeader>> {
        self.policy()?
            .publisher_builder()
            .initial_max_slice_len(max_len)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .map_err(|e| port_error("cannot create policy publisher", e))
    }

    pub fn policy_subscriber(&self) -> Result<SliceSubscriber<PolicyHeader>> {
        self.policy()?
            .subscriber_builder()
            .buffer_size(1)
            .history_request(1)
            .create()
            .map_err(|e| port_error("cannot create policy subscriber", e))
    }

    fn requests(
        &self,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, BatchRequest, ()>,
    > {
        self.node()
            .service_builder(&Self::name(BATCH_REQUESTS)?)
            .publish_subscribe::<BatchRequest>()
            .enable_safe_overflow(true)
            .subscriber_max_buffer_size(16)
            .history_size(0)
            .max_publishers(4)
            .max_subscribers(4)
            .max_nodes(MAX_NODES)
            .open_or_create()
            .map_err(|e| port_error(format!("cannot open {BATCH_REQUESTS}"), e))
    }

    pub fn request_publisher(&self) -> Result<Publisher<BatchRequest>> {
        self.requests()?
            .publisher_builder()
            .create()
            .map_err(|e| port_error("cannot create request publisher", e))
    }

    pub fn request_subscriber(&self) -> Result<Subscriber<BatchRequest>> {
        self.requests()?
            .subscriber_builder()
            .buffer_size(16)
            .create()
            .map_err(|e| port_error("cannot create request subscriber", e))
    }

    fn batches(
        &self,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, [f32], BatchHeader>,
    > {
        self.node()
            .service_builder(&Self::name(BATCHES)?)
            .publish_subscribe::<[f32]>()
            .user_header::<BatchHeader>()
            .enable_safe_overflow(true)
            .subscriber_max_buffer_size(BATCH_INBOX)
            .subscriber_max_borrowed_samples(2)
            .history_size(0)
            .max_publishers(2)
            .max_subscribers(4)
            .max_nodes(MAX_NODES)
            .open_or_create()
            .map_err(|e| port_error(format!("cannot open {BATCHES}"), e))
    }

    pub fn batch_publisher(&self, max_len: usize) -> Result<SlicePublisher<BatchHeader>> {
        self.batches()?
            .publisher_builder()
            .initial_max_slice_len(max_len)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .map_err(|e| port_error("cannot create batch publisher", e))
    }

    pub fn batch_subscriber(&self) -> Result<SliceSubscriber<BatchHeader>> {
        self.batches()?
            .subscriber_builder()
            .buffer_size(BATCH_INBOX)
            .create()
            .map_err(|e| port_error("cannot create batch subscriber", e))
    }

    fn stats(
        &self,
    ) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, StatsMsg, ()>>
    {
        self.node()
            .service_builder(&Self::name(STATS)?)
            .publish_subscribe::<StatsMsg>()
            .enable_safe_overflow(true)
            .subscriber_max_buffer_size(STATS_INBOX)
            .history_size(0)
            .max_publishers(MAX_PORTS)
            .max_subscribers(8)
            .max_nodes(MAX_NODES)
            .open_or_create()
            .map_err(|e| port_error(format!("cannot open {STATS}"), e))
    }

    fn acks(
        &self,
    ) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, InboxAck, ()>>
    {
        self.node()
            .service_builder(&Self::name(EPISODE_ACKS)?)
            .publish_subscribe::<InboxAck>()
            .enable_safe_overflow(true)
            .subscriber_max_buffer_size(ACK_INBOX)
            .history_size(0)
            .max_publishers(4)
            .max_subscribers(MAX_PORTS)
            .max_nodes(MAX_NODES)
            .open_or_create()
            .map_err(|e| port_error(format!("cannot open {EPISODE_ACKS}"), e))
    }

    pub fn ack_publisher(&self) -> Result<Publisher<InboxAck>> {
        self.acks()?
            .publisher_builder()
            .create()
            .map_err(|e| port_error("cannot create ack publisher", e))
    }

    pub fn ack_subscriber(&self) -> Result<Subscriber<InboxAck>> {
        self.acks()?
            .subscriber_builder()
            .buffer_size(ACK_INBOX)
            .create()
            .map_err(|e| port_error("cannot create ack subscriber", e))
    }

    /// Opens every service that crosses a link (`crosses_link`) with the
    /// run's settings, for `actors` actors, and holds them.
    pub fn hold_linked_services(&self, actors: usize, inbox: usize) -> Result<HeldServices> {
        Ok(HeldServices {
            _episodes: (0..actors as u32)
                .map(|i| self.episodes(i, inbox))
                .collect::<Result<_>>()?,
            _policy: self.policy()?,
            _stats: self.stats()?,
            _acks: self.acks()?,
            _events: [REPLAY_WAKE, ACTOR_WAKE]
                .iter()
                .map(|n| self.event(n))
                .collect::<Result<_>>()?,
        })
    }

    pub fn stats_publisher(&self) -> Result<Publisher<StatsMsg>> {
        self.stats()?
            .publisher_builder()
            .create()
            .map_err(|e| port_error("cannot create stats publisher", e))
    }

    pub fn stats_subscriber(&self) -> Result<Subscriber<StatsMsg>> {
        self.stats()?
            .subscriber_builder()
            .buffer_size(STATS_INBOX)
            .create()
            .map_err(|e| port_error("cannot create stats subscriber", e))
    }
}

/// Copies `data` behind `header` into shared memory and sends it.
pub fn send_slice<H: std::fmt::Debug + ZeroCopySend + Copy + Default>(
    publisher: &SlicePublisher<H>,
    header: H,
    data: &[f32],
) -> Result<Delivery> {
    let mut sample = publisher
        .loan_slice_uninit(data.len())
        .map_err(|e| anyhow!("cannot loan {} floats: {e:?}", data.len()))?;
    *sample.user_header_mut() = header;
    let sample = sample.write_from_slice(data);
    delivery(sample.send())
}

/// Like [`send_slice`], filling the payload in place (no intermediate copy).
pub fn send_slice_with<H: std::fmt::Debug + ZeroCopySend + Copy + Default>(
    publisher: &SlicePublisher<H>,
    header: H,
    len: usize,
    fill: impl FnOnce(&mut [f32]),
) -> Result<Delivery> {
    send_slice_sealed(publisher, header, len, fill, |_, _| {})
}

/// Like [`send_slice_with`], then `seal` may change the header knowing the
/// payload (to tag both) before it goes.
pub fn send_slice_sealed<H: std::fmt::Debug + ZeroCopySend + Copy + Default>(
    publisher: &SlicePublisher<H>,
    header: H,
    len: usize,
    fill: impl FnOnce(&mut [f32]),
    seal: impl FnOnce(&mut H, &[f32]),
) -> Result<Delivery> {
    let mut sample = publisher
        .loan_slice_uninit(len)
        .map_err(|e| anyhow!("cannot loan {len} floats: {e:?}"))?;
    *sample.user_header_mut() = header;
    let mut sample = sample.write_from_fn(|_| 0.0);
    fill(sample.payload_mut());
    let mut h = *sample.user_header();
    seal(&mut h, sample.payload());
    *sample.user_header_mut() = h;
    delivery(sample.send())
}

pub fn send_value<T: std::fmt::Debug + ZeroCopySend + Copy>(
    publisher: &Publisher<T>,
    value: T,
) -> Result<Delivery> {
    let sample = publisher
        .loan_uninit()
        .map_err(|e| anyhow!("cannot loan a sample: {e:?}"))?;
    delivery(sample.write_payload(value).send())
}

fn delivery(r: Result<usize, SendError>) -> Result<Delivery> {
    match r {
        Ok(0) => Ok(Delivery::NoReceiver),
        Ok(n) => Ok(Delivery::Delivered(n)),
        Err(SendError::UnableToDeliver) => Ok(Delivery::Full),
        Err(e) => Err(anyhow!("send failed: {e:?}")).context("iceoryx2"),
    }
}

/// Waits on a listener for up to `timeout`; returns how many wake-ups arrived.
pub fn wait_for(listener: &Listener, timeout: Duration) -> u64 {
    listener.timed_wait(|_| {}, timeout).unwrap_or(0)
}

/// iceoryx2 makes a domain's node counter (`…node.<version>.global_mgmt`
/// in /dev/shm) writable by every user, for domains users share; a run's
/// domain is its user's alone, so its own processes take that back as
/// soon as the segment exists (each of them, so whichever made it).
fn restrict_global_segment(domain: &str) {
    use std::os::unix::fs::PermissionsExt;
    let Ok(rd) = std::fs::read_dir("/dev/shm") else {
        return;
    };
    for e in rd.flatten() {
        let name = e.file_name();
        let name = name.to_string_lossy();
        if name.starts_with(domain)
            && name.ends_with(".global_mgmt")
            && let Ok(m) = e.metadata()
            && is_ours(&m)
            && m.permissions().mode() & 0o077 != 0
        {
            let _ = std::fs::set_permissions(e.path(), std::fs::Permissions::from_mode(0o600));
        }
    }
}

/// Whether a file is this user's: another user's files are never
/// removed, even by root, whatever their names.
fn is_ours(m: &std::fs::Metadata) -> bool {
    use std::os::unix::fs::MetadataExt;
    m.uid() == euid()
}

/// Removes whatever a domain left in shared memory and in iceoryx2's
/// bookkeeping folder (after a `kill -9`, say). Only this user's files of
/// this domain are touched; returns how many were removed.
pub fn remove_domain_files(domain: &str) -> usize {
    let mut removed = 0;
    let mut dirs = vec![PathBuf::from("/dev/shm")];
    let mut node_dirs = Vec::new();
    let mut stack: Vec<PathBuf> = ipc_dir().into_iter().collect();
    while let Some(d) = stack.pop() {
        if let Ok(rd) = std::fs::read_dir(&d) {
            for e in rd.flatten() {
                if e.file_type().map(|t| t.is_dir()).unwrap_or(false) {
                    if d.ends_with("nodes") {
                        node_dirs.push(e.path());
                    }
                    stack.push(e.path());
                }
            }
            dirs.push(d);
        }
    }
    for d in dirs {
        if let Ok(rd) = std::fs::read_dir(&d) {
            for e in rd.flatten() {
                if e.file_name().to_string_lossy().starts_with(domain)
                    && e.metadata().is_ok_and(|m| is_ours(&m))
                {
                    let p = e.path();
                    let ok = if p.is_dir() {
                        std::fs::remove_dir_all(&p).is_ok()
                    } else {
                        std::fs::remove_file(&p).is_ok()
                    };
                    removed += ok as usize;
                }
            }
        }
    }
    // A node's folder is named by its id, not its domain: one left empty
    // for a minute is no live node's (remove_dir refuses a full one).
    for d in node_dirs {
        let old = std::fs::metadata(&d)
            .and_then(|m| m.modified())
            .is_ok_and(|t| t.elapsed().is_ok_and(|e| e > Duration::from_secs(60)));
        if old {
            let _ = std::fs::remove_dir(&d);
        }
    }
    removed
}

/// Removes the files of every hindsight domain in `/dev/shm` that no live
/// process uses any more (what a run killed with SIGKILL, launcher and all,
/// leaves behind). Returns the domains removed.
pub fn remove_stale_domains() -> Vec<String> {
    let mut domains: Vec<String> = std::fs::read_dir("/dev/shm")
        .map(|rd| {
            rd.flatten()
                .filter(|e| e.metadata().is_ok_and(|m| is_ours(&m)))
                .filter_map(|e| {
                    let n = e.file_name().to_string_lossy().to_string();
                    let d = n.get(..19)?;
                    (d.starts_with("hs")
                        && d.ends_with('_')
                        && d[2..18].chars().all(|c| c.is_ascii_hexdigit()))
                    .then(|| d.to_string())
                })
                .collect()
        })
        .unwrap_or_default();
    domains.sort();
    domains.dedup();
    // Stale: every node it lists is dead (a run killed outright), or it
    // lists none and its files have not changed for a minute; a run that is
    // starting has files before its first node is listed.
    // And no live process maps its files: a run whose iceoryx2 folder is
    // another one (`choose_ipc_dir`) lists no node here.
    domains.retain(|d| {
        domain_config(d).is_ok_and(|cfg| match node_counts(&cfg) {
            Some((0, dead)) => dead > 0 || domain_files_age_s(d) > 60.0,
            _ => false,
        }) && !mapped_by_any(d)
    });
    for d in &domains {
        remove_domain_files(d);
    }
    domains
}

/// Files of a domain still present in `/dev/shm`.
pub fn domain_shm_files(domain: &str) -> Vec<String> {
    std::fs::read_dir("/dev/shm")
        .map(|rd| {
            rd.flatten()
                .map(|e| e.file_name().to_string_lossy().to_string())
                .filter(|n| n.starts_with(domain))
                .collect()
        })
        .unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_what_actors_use_crosses_a_link() {
        for n in [
            "hindsight/episodes/0",
            "hindsight/episodes/17",
            POLICY,
            STATS,
            EPISODE_ACKS,
            REPLAY_WAKE,
            ACTOR_WAKE,
        ] {
            assert!(crosses_link(n), "{n}");
        }
        for n in [
            BATCHES,
            BATCH_REQUESTS,
            LEARNER_WAKE,
            "hindsight/episodes",
            "hindsight/episodes/x",
            "hindsight/episodes/1/2",
        ] {
            assert!(!crosses_link(n), "{n}");
        }
        let remote = 2..4;
        assert!(!crosses_link_for("hindsight/episodes/1", &remote));
        assert!(crosses_link_for("hindsight/episodes/2", &remote));
        assert!(!crosses_link_for("hindsight/episodes/4", &remote));
        assert!(crosses_link_for(POLICY, &remote));
    }
}
