//! The run configuration: a preset TOML file, optionally overridden by
//! `section.key=value` pairs, checked before any process starts.

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::messages::Dims;
pub use spec::{EnvSettings, EnvSpec, Reward};

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    pub run: RunSection,
    pub env: EnvSection,
    pub replay: ReplaySection,
    pub learner: LearnerSection,
    pub actor: ActorSection,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RunSection {
    pub name: String,
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// Environment steps (transitions inserted into replay) after which the
    /// learner ends the run.
    pub total_env_steps: u64,
    /// Environment steps per epoch: one evaluation and one metrics line each.
    pub epoch_env_steps: u64,
    pub actors: usize,
    #[serde(default = "one")]
    pub envs_per_actor: usize,
    #[serde(default = "default_eval_episodes")]
    pub eval_episodes: usize,
    #[serde(default = "default_stats_ms")]
    pub stats_interval_ms: u64,
    /// The launcher fails a run whose env steps stand still this long,
    /// naming the process that stalled.
    #[serde(default = "default_watchdog_s")]
    pub watchdog_s: u64,
    /// Filled in by the launcher (or `--run-id`): identifies the run in every
    /// message and names its iceoryx2 domain.
    #[serde(default)]
    pub run_id: u64,
    /// Filled in by the launcher: the run's learner stamps its snapshots
    /// with it, and actors take snapshots bearing it only (0 for pieces
    /// started by hand, which then all agree).
    #[serde(default)]
    pub learner_id: u64,
    /// Filled in by the launcher at each launch: the public key its learner
    /// signs policy snapshots with (64 hex digits, `auth`); receivers take
    /// only snapshots it checks. Empty for pieces started by hand, which
    /// then neither sign nor check.
    #[serde(default)]
    pub policy_key: String,
}

/// `env.kind`: the simulator's environments (`bitflip`, `reach`, `push`,
/// `slide`, `pick_and_place`), or `gymnasium`: a registered Gymnasium goal
/// environment (`env.id`) that the actors step through Python.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EnvKind {
    Bitflip,
    Reach,
    Push,
    Slide,
    PickAndPlace,
    Gymnasium,
}

impl EnvKind {
    /// The simulator's environment of this kind; None for `gymnasium`.
    pub fn native(self) -> Option<spec::EnvKind> {
        Some(match self {
            EnvKind::Bitflip => spec::EnvKind::Bitflip,
            EnvKind::Reach => spec::EnvKind::Reach,
            EnvKind::Push => spec::EnvKind::Push,
            EnvKind::Slide => spec::EnvKind::Slide,
            EnvKind::PickAndPlace => spec::EnvKind::PickAndPlace,
            EnvKind::Gymnasium => return None,
        })
    }

    pub fn name(self) -> &'static str {
        match self.native() {
            Some(k) => k.name(),
            None => "gymnasium",
        }
    }
}

impl std::fmt::Display for EnvKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct EnvSection {
    pub kind: EnvKind,
    #[serde(default)]
    pub bits: usize,
    /// PickAndPlace only: the share of training episodes that start with
    /// the cube held between the fingers (the HER paper's aid to
    /// exploration); test episodes always start as Fetch's do.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub grasped_start: f64,
    /// `kind = "gymnasium"`: the registered id, `module:Name-vN` to import
    /// the module that registers it (`gymnasium_robotics:FetchPush-v4`).
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub id: String,
    /// `kind = "gymnasium"`: the Python interpreter that runs the actors,
    /// with Gymnasium, the env's package and `hindsight` (`pip install
    /// ./python`) installed.
    #[serde(default = "default_python")]
    pub python: String,
    /// `kind = "gymnasium"`: the env's spec as the launcher's probe read it
    /// (sizes, time limit, the declared reward checked against the env's
    /// own), written into the run's `config.toml` at its first launch.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spec: Option<EnvSpec>,
}

fn default_python() -> String {
    "python3".into()
}

impl EnvSection {
    /// The environment's spec: the simulator's for its kinds, the probed one
    /// for `gymnasium` (None before the probe).
    pub fn spec(&self) -> Option<EnvSpec> {
        match self.kind.native() {
            Some(k) => Some(k.spec(self.bits)),
            None => self.spec,
        }
    }

    /// What the simulator makes a training actor's (`training`) or a test
    /// environment of this section from (`sim::make`); None for
    /// `gymnasium`, whose environments Python makes.
    pub fn native(&self, training: bool) -> Option<EnvSettings> {
        Some(EnvSettings {
            kind: self.kind.native()?,
            bits: self.bits,
            // Test episodes always start as Fetch's do.
            grasped_start: if training { self.grasped_start } else { 0.0 },
        })
    }
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

/// `learner.backend`: burn's pure-Rust `flex` backend (the default) or
/// `ndarray` (in builds with the `ndarray` feature, off by default).
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    Flex,
    Ndarray,
}

impl Backend {
    pub fn name(self) -> &'static str {
        match self {
            Backend::Flex => "flex",
            Backend::Ndarray => "ndarray",
        }
    }
}

impl std::fmt::Display for Backend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// What a run's configuration makes of its environment, computed once:
/// the environment's own spec and the message dimensions that follow.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunShape {
    pub spec: EnvSpec,
    pub dims: Dims,
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum HerStrategy {
    Final,
    Future,
    Episode,
    Random,
    None,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ReplaySection {
    /// Capacity in transitions; the oldest episodes are evicted first.
    pub capacity: usize,
    pub strategy: HerStrategy,
    #[serde(default = "default_k")]
    pub k: f64,
    /// Transitions sampled per transition inserted (Reverb's SampleToInsertRatio).
    pub samples_per_insert: f64,
    /// How far, in sampled transitions, the ratio may drift either way.
    pub error_band: f64,
    /// Transitions stored before the first sample is served.
    pub min_size: usize,
    /// Episodes an actor may queue in the replay service's inbox.
    #[serde(default = "default_inbox")]
    pub inbox_episodes: usize,
    /// Normaliser: values are clipped to ±norm_clip_obs before they are counted.
    #[serde(default = "default_norm_clip_obs")]
    pub norm_clip_obs: f32,
    /// Normaliser: the floor of every standard deviation.
    #[serde(default = "default_norm_eps")]
    pub norm_eps: f64,
    /// Seconds between two snapshots of the store to the run folder: what
    /// a replay that dies can lose.
    #[serde(default = "default_snapshot_every_s")]
    pub snapshot_every_s: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LearnerSection {
    /// The algorithm, by its name in the `algos` crate's registry (`dqn`,
    /// `ddpg`, `td3`, `sac`): that crate checks it and its settings.
    pub algo: String,
    pub hidden: Vec<usize>,
    pub lr: f64,
    #[serde(default = "default_adam_eps")]
    pub adam_epsilon: f32,
    pub gamma: f32,
    pub batch_size: usize,
    /// Target networks: target = polyak * target + (1 - polyak) * online.
    pub polyak: f32,
    /// Updates between two Polyak steps (one reference "cycle").
    pub target_update_every: u64,
    /// Updates between two policy snapshots.
    pub publish_every: u64,
    #[serde(default = "yes")]
    pub clip_target: bool,
    /// Normalise network inputs with the replay's running statistics.
    #[serde(default)]
    pub normalize: bool,
    /// Normalised inputs are clipped to ±norm_clip.
    #[serde(default = "default_norm_clip")]
    pub norm_clip: f32,
    /// Batch requests kept in flight to hide the replay round trip.
    #[serde(default = "default_prefetch")]
    pub prefetch: usize,
    /// Tensor backend of learner, actors and evaluator.
    #[serde(default = "default_backend")]
    pub backend: Backend,
    /// Worker threads of the learner process (DDPG runs its actor and
    /// critic halves side by side on two).
    #[serde(default = "one")]
    pub threads: usize,
    /// Updates between two writes of the learner's training state (networks,
    /// targets, optimiser), from which a restarted learner goes on; 0: never.
    #[serde(default = "default_checkpoint_every")]
    pub checkpoint_every: u64,
    /// Env steps between two policies kept in the run folder on the way
    /// (`checkpoints/policy-N-steps.safetensors`, for `hindsight evaluate
    /// --checkpoint`); 0: only the final one.
    #[serde(default)]
    pub keep_policy_every: u64,
    /// `[learner.NAME]` tables: each algorithm's own settings, as given,
    /// read and checked by that algorithm (`algos::check`), which also
    /// fills in its defaults. Kept apart from the shared keys above so that
    /// this crate knows no algorithm.
    #[serde(skip)]
    pub sections: BTreeMap<String, toml::Table>,
}

impl LearnerSection {
    /// The reference implementation's values (docs/ARCHITECTURE.md §7), for tests and tools.
    pub fn defaults(algo: &str) -> Self {
        LearnerSection {
            algo: algo.to_string(),
            hidden: vec![256, 256, 256],
            lr: 1e-3,
            adam_epsilon: default_adam_eps(),
            gamma: 0.98,
            batch_size: 256,
            polyak: 0.95,
            target_update_every: 40,
            publish_every: 40,
            clip_target: true,
            normalize: true,
            norm_clip: default_norm_clip(),
            prefetch: default_prefetch(),
            backend: default_backend(),
            threads: 1,
            checkpoint_every: default_checkpoint_every(),
            keep_policy_every: 0,
            sections: BTreeMap::new(),
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ActorSection {
    /// Probability of a uniformly random action (DQN: epsilon-greedy).
    #[serde(default = "default_random_eps")]
    pub random_eps: f64,
    /// DDPG: standard deviation of the Gaussian noise added to each action
    /// entry (actions lie in [-1, 1]) before clipping.
    #[serde(default = "default_noise_std")]
    pub noise_std: f64,
}

fn default_watchdog_s() -> u64 {
    300
}
fn default_checkpoint_every() -> u64 {
    2000
}
fn default_seed() -> u64 {
    1
}
fn one() -> usize {
    1
}
fn yes() -> bool {
    true
}
fn default_eval_episodes() -> usize {
    50
}
fn default_stats_ms() -> u64 {
    250
}
fn default_k() -> f64 {
    4.0
}
fn default_inbox() -> usize {
    16
}
fn default_adam_eps() -> f32 {
    1e-8
}
fn default_prefetch() -> usize {
    2
}
fn default_norm_clip() -> f32 {
    5.0
}
fn default_norm_clip_obs() -> f32 {
    200.0
}
fn default_norm_eps() -> f64 {
    0.01
}
fn default_snapshot_every_s() -> f64 {
    60.0
}
fn default_backend() -> Backend {
    Backend::Flex
}
fn default_random_eps() -> f64 {
    0.3
}
fn default_noise_std() -> f64 {
    0.2
}

impl RunConfig {
    /// Parses TOML text, applies `section.key=value` overrides, validates.
    pub fn from_toml_str(text: &str, overrides: &[String]) -> Result<Self> {
        let mut value: toml::Table = toml::from_str(text).context("preset is not valid TOML")?;
        for ov in overrides {
            apply_override(&mut value, ov)?;
        }
        let sections = take_algorithm_sections(&mut value)?;
        // Through text again so that errors point at the offending line.
        let text = toml::to_string(&value).context("preset cannot be re-encoded")?;
        let mut cfg: RunConfig =
            toml::from_str(&text).map_err(|e| match offending_key(&text, &e) {
                Some(key) => anyhow::anyhow!("{key}: {}", e.message().trim()),
                None => anyhow::anyhow!("{}", e.to_string().trim()),
            })?;
        cfg.learner.sections = sections;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Loads a preset by file path, or by name from the presets folder.
    pub fn load(preset: &str, overrides: &[String]) -> Result<Self> {
        let path = resolve_preset(preset)?;
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("cannot read preset {}", path.display()))?;
        Self::from_toml_str(&text, overrides)
            .with_context(|| format!("bad preset {}", path.display()))
    }

    pub fn to_toml(&self) -> String {
        let Ok(toml::Value::Table(mut t)) = toml::Value::try_from(self) else {
            unreachable!("a RunConfig serialises to a table")
        };
        if let Some(toml::Value::Table(l)) = t.get_mut("learner") {
            for (name, section) in &self.learner.sections {
                l.insert(name.clone(), toml::Value::Table(section.clone()));
            }
        }
        toml::to_string_pretty(&t).expect("a RunConfig always serialises")
    }

    /// The name of this run's iceoryx2 domain: every file it creates starts
    /// with it, so runs never see each other's services.
    pub fn domain(&self) -> String {
        format!("hs{:016x}_", self.run.run_id)
    }

    /// The most transitions replay can have inserted once `sampled` have been
    /// sampled from it: its rate limiter inserts one per `samples_per_insert`
    /// sampled, ahead by its error band at most, after `min_size` inserted
    /// before any sample; plus one episode in flight per environment. A
    /// batch claiming more env steps is no batch of this run's replay.
    /// Batches replay sampled but the learner never took (dropped on a full
    /// inbox, in flight) are allowed for by a slack of 1 % of the budget.
    pub fn env_step_reach(&self, sampled: u64) -> u64 {
        let rp = &self.replay;
        let in_flight = self.run.actors * self.run.envs_per_actor * self.max_episode_steps();
        rp.min_size as u64
            + ((sampled as f64 + rp.error_band) / rp.samples_per_insert).ceil() as u64
            + in_flight as u64
            + self.run.total_env_steps / 100
    }

    /// The most env steps a run of this configuration can ever count: its
    /// budget, plus what its actors may still deliver after the learner
    /// ends it (the limiter's lead, an inbox and an episode per environment,
    /// the slack of [`Self::env_step_reach`]). A restored counter beyond it
    /// is no counter of this run.
    pub fn env_step_ceiling(&self) -> u64 {
        let rp = &self.replay;
        let per_episode = self.max_episode_steps() as u64;
        let envs = (self.run.actors * self.run.envs_per_actor) as u64;
        let inboxes = (self.run.actors * rp.inbox_episodes) as u64;
        self.run.total_env_steps
            + rp.min_size as u64
            + (rp.error_band / rp.samples_per_insert).ceil() as u64
            + (envs + inboxes) * per_episode
            + self.run.total_env_steps / 100
    }

    /// How far a restored learner's first version lies above the last one
    /// its predecessor can have sent after the state it restores.
    /// The public key policy snapshots must be signed with; None for
    /// pieces started by hand (`run.policy_key` empty).
    pub fn policy_key(&self) -> Option<crate::auth::VerifyingKey> {
        (!self.run.policy_key.is_empty())
            .then(|| crate::auth::parse_public_key(&self.run.policy_key).ok())
            .flatten()
    }

    pub fn restore_version_jump(&self) -> u64 {
        let l = &self.learner;
        l.checkpoint_every.div_ceil(l.publish_every) + 2
    }

    pub fn future_p(&self) -> f64 {
        match self.replay.strategy {
            HerStrategy::None => 0.0,
            _ => 1.0 - 1.0 / (1.0 + self.replay.k),
        }
    }

    pub fn validate(&self) -> Result<()> {
        let r = &self.run;
        let rp = &self.replay;
        let l = &self.learner;
        check_name("run.name", &r.name)?;
        if !r.policy_key.is_empty() {
            crate::auth::parse_public_key(&r.policy_key).context("run.policy_key")?;
        }
        int(
            "run.total_env_steps",
            r.total_env_steps,
            1,
            1_000_000_000_000,
        )?;
        int(
            "run.epoch_env_steps",
            r.epoch_env_steps,
            1,
            r.total_env_steps,
        )
        .context("run.epoch_env_steps may not exceed run.total_env_steps")?;
        int("run.actors", r.actors, 1, 32)?;
        int("run.envs_per_actor", r.envs_per_actor, 1, 256)?;
        int("run.eval_episodes", r.eval_episodes, 1, 100_000)?;
        int("run.stats_interval_ms", r.stats_interval_ms, 10, 60_000)?;
        int("run.watchdog_s", r.watchdog_s, 1, 7 * 86_400)?;
        if self.env.kind == EnvKind::Bitflip {
            int("env.bits", self.env.bits, 1, 256)?;
        }
        real(
            "env.grasped_start",
            self.env.grasped_start,
            Closed(0.0),
            Closed(1.0),
        )?;
        if self.env.grasped_start > 0.0 && self.env.kind != EnvKind::PickAndPlace {
            bail!(
                "env.grasped_start is for env.kind \"pick_and_place\" only, not \"{}\"",
                self.env.kind
            );
        }
        self.validate_gymnasium()?;
        // A gymnasium run before its probe has no spec yet: what depends on
        // it is checked once the launcher has probed the env.
        let spec = self.env.spec();
        // Which algorithm, and whether it fits the action space, is the
        // algos crate's to say (`algos::check`); here only that it is a name.
        if l.algo.is_empty()
            || !l
                .algo
                .chars()
                .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_')
        {
            bail!(
                "learner.algo must name an algorithm (dqn, ddpg, td3, sac), got {:?}",
                l.algo
            );
        }
        int("replay.capacity", rp.capacity, 1, 1_000_000_000)?;
        int("replay.min_size", rp.min_size, 1, rp.capacity)
            .context("replay.min_size may not exceed replay.capacity")?;
        int("replay.inbox_episodes", rp.inbox_episodes, 1, 1024)?;
        real("replay.k", rp.k, Closed(0.0), Closed(1000.0))?;
        real(
            "replay.samples_per_insert",
            rp.samples_per_insert,
            Open(0.0),
            Closed(1e6),
        )?;
        real(
            "replay.error_band",
            rp.error_band,
            Closed(0.0),
            Closed(1e12),
        )?;
        real(
            "replay.norm_clip_obs",
            rp.norm_clip_obs as f64,
            Open(0.0),
            Closed(1e9),
        )?;
        real("replay.norm_eps", rp.norm_eps, Open(0.0), Closed(1e3))?;
        real(
            "replay.snapshot_every_s",
            rp.snapshot_every_s,
            Closed(0.1),
            Closed(86_400.0),
        )?;
        let max_episode = spec.map_or(0, |s| s.max_steps) as f64;
        let need = l.batch_size as f64 + max_episode * rp.samples_per_insert;
        if rp.error_band < need {
            bail!(
                "replay.error_band {} is too small: it must hold one batch plus one episode's worth of samples (learner.batch_size {} + {} steps{} x replay.samples_per_insert {} = {}), or actors and learner wait on each other forever",
                rp.error_band,
                l.batch_size,
                max_episode,
                if self.env.kind == EnvKind::Bitflip {
                    " (env.bits)"
                } else {
                    ""
                },
                rp.samples_per_insert,
                need
            );
        }
        if rp.capacity < l.batch_size {
            bail!(
                "replay.capacity {} must hold at least one batch (learner.batch_size {})",
                rp.capacity,
                l.batch_size
            );
        }
        if l.hidden.is_empty() || l.hidden.len() > 8 || l.hidden.iter().any(|&h| h == 0 || h > 4096)
        {
            bail!(
                "learner.hidden must list 1 to 8 layers of 1..=4096 units, got {:?}",
                l.hidden
            );
        }
        real("learner.lr", l.lr, Open(0.0), Open(1.0))?;
        real(
            "learner.adam_epsilon",
            l.adam_epsilon as f64,
            Open(0.0),
            Closed(1.0),
        )?;
        real("learner.gamma", l.gamma as f64, Open(0.0), Open(1.0))?;
        real("learner.polyak", l.polyak as f64, Closed(0.0), Open(1.0))?;
        real(
            "learner.norm_clip",
            l.norm_clip as f64,
            Open(0.0),
            Closed(1e9),
        )?;
        int("learner.batch_size", l.batch_size, 1, 65_536)?;
        int(
            "learner.target_update_every",
            l.target_update_every,
            1,
            1_000_000,
        )?;
        int("learner.publish_every", l.publish_every, 1, 1_000_000)?;
        int("learner.prefetch", l.prefetch, 1, 8)?;
        int("learner.threads", l.threads, 1, 64)?;
        int(
            "learner.checkpoint_every",
            l.checkpoint_every,
            0,
            1_000_000_000,
        )?;
        // Off, or few enough files over a long run.
        if l.keep_policy_every != 0 && l.keep_policy_every < 1_000 {
            bail!(
                "learner.keep_policy_every must be 0 (off) or at least 1000 env steps, got {}",
                l.keep_policy_every
            );
        }
        real(
            "actor.random_eps",
            self.actor.random_eps,
            Closed(0.0),
            Closed(1.0),
        )?;
        real(
            "actor.noise_std",
            self.actor.noise_std,
            Closed(0.0),
            Closed(100.0),
        )?;
        Ok(())
    }

    /// `env.id`, `env.python` and a probed `env.spec` for `gymnasium`, and
    /// none of them for the simulator's kinds.
    fn validate_gymnasium(&self) -> Result<()> {
        let e = &self.env;
        if e.kind != EnvKind::Gymnasium {
            if !e.id.is_empty() || e.spec.is_some() {
                bail!(
                    "env.id and env.spec are for env.kind \"gymnasium\", not \"{}\"",
                    e.kind
                );
            }
            return Ok(());
        }
        let id_ok = |c: char| c.is_ascii_alphanumeric() || "_-:/.".contains(c);
        if e.id.is_empty() || e.id.len() > 200 || !e.id.chars().all(id_ok) {
            bail!(
                "env.id must name a registered Gymnasium environment (such as \"gymnasium_robotics:FetchPush-v4\"), not {:?}",
                e.id
            );
        }
        if e.python.is_empty() || e.python.chars().any(char::is_control) {
            bail!(
                "env.python must name a Python interpreter, not {:?}",
                e.python
            );
        }
        if e.grasped_start > 0.0 {
            bail!("env.grasped_start is for env.kind \"pick_and_place\" only");
        }
        let Some(s) = &e.spec else { return Ok(()) };
        int("env.spec.obs_dim", s.obs_dim, 1, 4096)?;
        int("env.spec.goal_dim", s.goal_dim, 1, 1024)?;
        int("env.spec.max_steps", s.max_steps, 1, 100_000)?;
        match s.discrete_actions {
            Some(n) => {
                int("env.spec.discrete_actions", n, 2, 4096)?;
                int("env.spec.act_dim", s.act_dim, 1, 1)?;
            }
            None => int("env.spec.act_dim", s.act_dim, 1, 256)?,
        }
        real(
            "env.spec.value_bound",
            s.value_bound as f64,
            Open(0.0),
            Closed(1e9),
        )?;
        if s.reward_range != (-1.0, 0.0) {
            bail!(
                "env.spec.reward_range must be [-1, 0], the sparse goal reward's, not {:?}",
                s.reward_range
            );
        }
        if let Reward::WithinDistance { threshold } = s.reward {
            real(
                "env.spec.reward.threshold",
                threshold as f64,
                Open(0.0),
                Closed(1e6),
            )?;
        }
        Ok(())
    }

    /// The longest episode the environment produces (its time limit).
    pub fn max_episode_steps(&self) -> usize {
        self.shape().spec.max_steps
    }

    /// The environment's spec and the run's message dimensions. A
    /// `gymnasium` run's spec is probed before its processes start, and
    /// every process reads it from `config.toml`.
    pub fn shape(&self) -> RunShape {
        let spec = self.env.spec().expect(
            "a gymnasium run's env.spec is probed by the launcher before any process reads it",
        );
        RunShape {
            spec,
            dims: Dims {
                obs: spec.obs_dim,
                goal: spec.goal_dim,
                act: spec.act_dim,
                max_steps: spec.max_steps,
            },
        }
    }
}

/// `section.key` of the value a parse error points at, in the TOML `text`
/// it was parsed from (overrides applied, so lines of the preset file
/// would not match).
fn offending_key(text: &str, e: &toml::de::Error) -> Option<String> {
    let at = e.span()?.start;
    let before = text.get(..at)?;
    let line = before.rsplit('\n').next()?;
    let key = line.split_once('=')?.0.trim();
    let section = before
        .lines()
        .rev()
        .find_map(|l| l.trim().strip_prefix('[')?.strip_suffix(']'))?;
    Some(format!("{section}.{key}"))
}

/// An integer setting within `lo..=hi`, or a refusal naming its key.
pub fn int<T: TryInto<u64>>(key: &str, v: T, lo: T, hi: T) -> Result<()> {
    let wide = |x: T| x.try_into().unwrap_or(u64::MAX);
    let (v, lo, hi) = (wide(v), wide(lo), wide(hi));
    if !(lo..=hi).contains(&v) {
        bail!("{key} must be in {lo}..={hi}, got {v}");
    }
    Ok(())
}

/// One end of a range of reals.
#[derive(Clone, Copy)]
pub enum End {
    Open(f64),
    Closed(f64),
}
pub use End::{Closed, Open};

/// A real setting: finite and within its range, or a refusal naming its key
/// (NaN and infinities are refused, as no range holds them).
pub fn real(key: &str, v: f64, lo: End, hi: End) -> Result<()> {
    let above = match lo {
        Open(a) => v > a,
        Closed(a) => v >= a,
    };
    let below = match hi {
        Open(b) => v < b,
        Closed(b) => v <= b,
    };
    if !(v.is_finite() && above && below) {
        let (l, lb) = match lo {
            Open(a) => (a, "("),
            Closed(a) => (a, "["),
        };
        let (h, hb) = match hi {
            Open(b) => (b, ")"),
            Closed(b) => (b, "]"),
        };
        bail!("{key} must be a number in {lb}{l}, {h}{hb}, got {v}");
    }
    Ok(())
}

/// A run name names a folder under the runs folder: no path, nothing hidden.
fn check_name(key: &str, name: &str) -> Result<()> {
    let ok = !name.is_empty()
        && name.len() <= 100
        && !name.starts_with('.')
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "._-".contains(c));
    if !ok {
        bail!(
            "{key} {name:?} must be 1 to 100 letters, digits, '.', '_' or '-', not starting with '.' (it names a folder inside the runs folder)"
        );
    }
    Ok(())
}

fn apply_override(table: &mut toml::Table, ov: &str) -> Result<()> {
    let Some((path, raw)) = ov.split_once('=') else {
        bail!("override {ov:?} is not of the form section.key=value");
    };
    let keys: Vec<&str> = path.trim().split('.').collect();
    if !(2..=3).contains(&keys.len()) || keys.iter().any(|k| k.is_empty()) {
        bail!(
            "override {ov:?}: the key must be section.key, e.g. replay.strategy, or learner.ALGO.key, e.g. learner.sac.target_entropy"
        );
    }
    let raw = raw.trim();
    // A bare word that is not TOML (none, future, ...) is taken as a string.
    let value: toml::Value = toml::from_str::<toml::Table>(&format!("v = {raw}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(raw.to_string()));
    let mut section = table;
    for (i, k) in keys[..keys.len() - 1].iter().enumerate() {
        let entry = section
            .entry(k.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        let Some(t) = entry.as_table_mut() else {
            bail!("override {ov:?}: {} is not a section", keys[..=i].join("."));
        };
        section = t;
    }
    section.insert(keys[keys.len() - 1].to_string(), value);
    Ok(())
}

/// The `[learner.NAME]` tables, taken out of the learner section for
/// `LearnerSection::sections`. Reads configs written before algorithms had
/// sections: their `learner.action_l2` was DDPG's and goes to
/// `[learner.ddpg]` (written for every run then, it is dropped elsewhere
/// when it is the default it always was).
fn take_algorithm_sections(value: &mut toml::Table) -> Result<BTreeMap<String, toml::Table>> {
    let mut sections = BTreeMap::new();
    let Some(toml::Value::Table(l)) = value.get_mut("learner") else {
        return Ok(sections);
    };
    let names: Vec<String> = l
        .iter()
        .filter(|(_, v)| v.is_table())
        .map(|(k, _)| k.clone())
        .collect();
    for name in names {
        if let Some(toml::Value::Table(t)) = l.remove(&name) {
            sections.insert(name, t);
        }
    }
    if let Some(l2) = l.remove("action_l2") {
        let ddpg = l.get("algo").and_then(|a| a.as_str()) == Some("ddpg");
        let default = l2.as_float() == Some(1.0) || l2.as_integer() == Some(1);
        if ddpg {
            let s: &mut toml::Table = sections.entry("ddpg".to_string()).or_default();
            s.entry("action_l2").or_insert(l2);
        } else if !default {
            bail!(
                "learner.action_l2 is DDPG's and TD3's setting: give it as learner.ALGO.action_l2 (for example learner.td3.action_l2)"
            );
        }
    }
    Ok(sections)
}

/// A path that exists is taken as it is; a bare name is looked up as
/// `NAME.toml` in `$HINDSIGHT_PRESETS`, `./deploy/presets`, and the presets
/// folder of the checkout the running binary was built in.
pub fn resolve_preset(preset: &str) -> Result<PathBuf> {
    let direct = Path::new(preset);
    if direct.is_file() {
        return Ok(direct.to_path_buf());
    }
    let file = format!("{preset}.toml");
    let mut dirs: Vec<PathBuf> = Vec::new();
    if let Ok(d) = std::env::var("HINDSIGHT_PRESETS") {
        dirs.push(d.into());
    }
    dirs.push("deploy/presets".into());
    if let Ok(exe) = std::env::current_exe() {
        // target/release/<bin> -> <checkout>/deploy/presets
        if let Some(root) = exe
            .parent()
            .and_then(|p| p.parent())
            .and_then(|p| p.parent())
        {
            dirs.push(root.join("deploy/presets"));
        }
    }
    for d in &dirs {
        let p = d.join(&file);
        if p.is_file() {
            return Ok(p);
        }
    }
    let mut known: Vec<String> = dirs
        .iter()
        .filter_map(|d| std::fs::read_dir(d).ok())
        .flat_map(|rd| rd.filter_map(|e| e.ok()))
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().to_string();
            name.strip_suffix(".toml").map(str::to_string)
        })
        .collect();
    known.sort();
    known.dedup();
    bail!(
        "no preset named {preset:?} (known presets: {})",
        if known.is_empty() {
            "none found".to_string()
        } else {
            known.join(", ")
        }
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    const BASE: &str = r#"
[run]
name = "t"
total_env_steps = 1000
epoch_env_steps = 100
actors = 1
[env]
kind = "bitflip"
bits = 8
[replay]
capacity = 10000
strategy = "future"
samples_per_insert = 4.0
error_band = 1000.0
min_size = 100
[learner]
algo = "dqn"
hidden = [64]
lr = 1e-3
gamma = 0.98
batch_size = 32
polyak = 0.95
target_update_every = 10
publish_every = 10
[actor]
random_eps = 0.1
"#;

    #[test]
    fn parses_and_overrides() {
        let c =
            RunConfig::from_toml_str(BASE, &["replay.strategy=none".into(), "env.bits=9".into()])
                .unwrap();
        assert_eq!(c.replay.strategy, HerStrategy::None);
        assert_eq!(c.env.bits, 9);
        assert_eq!(c.future_p(), 0.0);
    }

    #[test]
    fn refuses_bad_values_with_a_reason() {
        let e = RunConfig::from_toml_str(BASE, &["replay.strategy=sometimes".into()]).unwrap_err();
        assert!(format!("{e:#}").contains("strategy"), "{e:#}");
        let e = RunConfig::from_toml_str(BASE, &["env.kind=\"chess\"".into()]).unwrap_err();
        assert!(
            format!("{e:#}").contains("env.kind: unknown variant `chess`"),
            "{e:#}"
        );
        let e = RunConfig::from_toml_str(BASE, &["replay.error_band=10".into()]).unwrap_err();
        assert!(format!("{e:#}").contains("error_band"));
        let e = RunConfig::from_toml_str(BASE, &["learner.typo=1".into()]).unwrap_err();
        assert!(format!("{e:#}").contains("typo"), "{e:#}");
        let e = RunConfig::from_toml_str(BASE, &["nokey".into()]).unwrap_err();
        assert!(format!("{e:#}").contains("section.key"));
        let e = RunConfig::from_toml_str(BASE, &["learner.backend=tpu".into()]).unwrap_err();
        assert!(
            format!("{e:#}").contains("learner.backend: unknown variant"),
            "{e:#}"
        );
    }

    #[test]
    fn every_number_is_range_checked_with_its_key_named() {
        for (set, key) in [
            ("replay.min_size=0", "replay.min_size"),
            ("replay.error_band=nan", "replay.error_band"),
            ("replay.error_band=inf", "replay.error_band"),
            ("replay.k=-1", "replay.k"),
            ("replay.norm_eps=0", "replay.norm_eps"),
            ("replay.norm_clip_obs=nan", "replay.norm_clip_obs"),
            ("learner.lr=nan", "learner.lr"),
            ("learner.gamma=1", "learner.gamma"),
            ("learner.polyak=nan", "learner.polyak"),
            ("learner.adam_epsilon=0", "learner.adam_epsilon"),
            ("learner.norm_clip=inf", "learner.norm_clip"),
            ("learner.action_l2=nan", "learner.action_l2"),
            ("actor.noise_std=nan", "actor.noise_std"),
            ("actor.random_eps=1.5", "actor.random_eps"),
            ("run.epoch_env_steps=2000", "run.epoch_env_steps"),
            ("run.stats_interval_ms=0", "run.stats_interval_ms"),
            ("run.watchdog_s=0", "run.watchdog_s"),
            ("run.eval_episodes=0", "run.eval_episodes"),
            ("env.bits=0", "env.bits"),
            ("env.grasped_start=1.5", "env.grasped_start"),
            ("env.grasped_start=nan", "env.grasped_start"),
        ] {
            let e = RunConfig::from_toml_str(BASE, &[set.into()]).unwrap_err();
            assert!(format!("{e:#}").contains(key), "{set}: {e:#}");
        }
    }

    #[test]
    fn a_run_name_stays_a_plain_folder_name() {
        for bad in ["../x", "a/b", ".hidden", "", "x y"] {
            let set = format!("run.name={bad:?}");
            let e = RunConfig::from_toml_str(BASE, std::slice::from_ref(&set)).unwrap_err();
            assert!(format!("{e:#}").contains("run.name"), "{set}: {e:#}");
        }
        RunConfig::from_toml_str(BASE, &["run.name=\"push-2.her_1\"".into()]).unwrap();
    }

    #[test]
    fn algorithm_sections_are_kept_apart_and_written_back() {
        let c = RunConfig::from_toml_str(
            BASE,
            &[
                "learner.dqn.double=true".into(),
                "learner.sac.target_entropy=-2".into(),
            ],
        )
        .unwrap();
        assert_eq!(c.learner.sections.len(), 2);
        assert_eq!(
            c.learner.sections["sac"]["target_entropy"].as_integer(),
            Some(-2)
        );
        let text = c.to_toml();
        assert!(text.contains("[learner.sac]"), "{text}");
        let back = RunConfig::from_toml_str(&text, &[]).unwrap();
        assert_eq!(back, c);
        // A key of no section, or a path too deep, is still refused.
        let e = RunConfig::from_toml_str(BASE, &["learner.a.b.c=1".into()]).unwrap_err();
        assert!(format!("{e:#}").contains("learner.ALGO.key"), "{e:#}");
    }

    #[test]
    fn an_older_config_s_flat_action_l2_is_read_as_ddpg_s() {
        let ddpg = |l2: &str| {
            vec![
                "env.kind=push".into(),
                "learner.algo=ddpg".into(),
                format!("learner.action_l2={l2}"),
            ]
        };
        let c = RunConfig::from_toml_str(BASE, &ddpg("0.5")).unwrap();
        assert_eq!(
            c.learner.sections["ddpg"]["action_l2"].as_float(),
            Some(0.5)
        );
        // Written for DQN runs too, as the default it always was: dropped.
        let c = RunConfig::from_toml_str(BASE, &["learner.action_l2=1.0".into()]).unwrap();
        assert!(c.learner.sections.is_empty());
        let e = RunConfig::from_toml_str(BASE, &["learner.action_l2=0.5".into()]).unwrap_err();
        assert!(format!("{e:#}").contains("learner.ALGO.action_l2"), "{e:#}");
    }

    #[test]
    fn a_grasped_start_is_pick_and_place_only_and_absent_from_other_configs() {
        let ddpg = |kind: &str| {
            vec![
                format!("env.kind={kind}"),
                "learner.algo=ddpg".into(),
                "env.grasped_start=0.5".into(),
            ]
        };
        let e = RunConfig::from_toml_str(BASE, &ddpg("push")).unwrap_err();
        assert!(format!("{e:#}").contains("env.grasped_start"), "{e:#}");
        let c = RunConfig::from_toml_str(BASE, &ddpg("pick_and_place")).unwrap();
        assert_eq!(c.env.grasped_start, 0.5);
        assert!(c.to_toml().contains("grasped_start = 0.5"));
        // Runs without it write the config they always wrote.
        let plain = RunConfig::from_toml_str(BASE, &[]).unwrap();
        assert!(!plain.to_toml().contains("grasped_start"));
    }

    #[test]
    fn every_shipped_preset_loads() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/presets");
        let mut n = 0;
        for e in std::fs::read_dir(&dir).unwrap() {
            let path = e.unwrap().path();
            if path.extension().is_some_and(|x| x == "toml") {
                RunConfig::load(path.to_str().unwrap(), &[])
                    .unwrap_or_else(|e| panic!("{}: {e:#}", path.display()));
                n += 1;
            }
        }
        assert!(
            n >= 5,
            "expected the bit-flipping and the four arm presets, found {n}"
        );
    }
}

/// The command line every process of a run shares.
#[derive(Debug, Clone, clap::Args)]
pub struct ProcessArgs {
    /// Preset name or config file (a run directory's config.toml).
    #[arg(long)]
    pub config: String,
    /// `section.key=value` overrides, e.g. `--set replay.strategy=none`.
    #[arg(long = "set")]
    pub set: Vec<String>,
    /// Run id (names the iceoryx2 domain); overrides the config's.
    #[arg(long)]
    pub run_id: Option<u64>,
    /// Read this process's keys from standard input (one line, as the
    /// launcher hands them: `auth::Keys`) before anything else.
    #[arg(long)]
    pub keys_stdin: bool,
}

impl ProcessArgs {
    pub fn load(&self) -> Result<RunConfig> {
        let mut cfg = RunConfig::load(&self.config, &self.set)?;
        if let Some(id) = self.run_id {
            cfg.run.run_id = id;
        }
        if self.keys_stdin {
            crate::auth::install(crate::auth::Keys::from_stdin()?);
        }
        Ok(cfg)
    }
}

/// Runs a process's body and turns an error into a message and exit code 1;
/// a body stopped by SIGINT or SIGTERM exits 130, since 0 tells the
/// launcher that the process's work is done.
pub fn exit_with(name: &str, result: Result<()>) -> std::process::ExitCode {
    std::process::ExitCode::from(exit_code(name, result))
}

/// [`exit_with`]'s status as a number, for a body run inside another
/// program (the Python bridge's actor); the error is printed the same way.
pub fn exit_code(name: &str, result: Result<()>) -> u8 {
    match result {
        Ok(()) if crate::transport::signalled() => 130,
        Ok(()) => 0,
        Err(e) => {
            eprintln!("{name}: {e:#}");
            if e.chain().any(|c| c.is::<crate::transport::PortsTaken>()) {
                // The launcher then stops whoever holds the run's ports.
                crate::transport::PORTS_TAKEN_EXIT
            } else {
                1
            }
        }
    }
}
