//! The learning algorithms, one module each: its settings section
//! (`[learner.NAME]`), its networks and update, and the head its acting
//! network has (which says how actors draw and explore actions). What they
//! share is written once in [`shared`]. The learner process trains through
//! [`Algorithm`]; actors and the evaluator act through [`acting_net`]; the
//! launcher checks a run's choice with [`check`]. None of them names an
//! algorithm: adding one is its module and a line in [`ALGORITHMS`].

pub mod ddpg;
pub mod dqn;
pub mod sac;
pub mod shared;
pub mod td3;

use anyhow::{Result, bail};
use burn::tensor::Device;
pub use policy::{Head, Mlp, PolicyNet};
use protocol::{BatchView, Dims, RunConfig};
pub use shared::NetState;

/// Every algorithm a run can name in `learner.algo`.
pub static ALGORITHMS: &[&Slice] = &[&dqn::SLICE, &ddpg::SLICE, &td3::SLICE, &sac::SLICE];

/// One algorithm, as the rest of the system sees it.
pub struct Slice {
    /// `learner.algo`, and the name of its `[learner.NAME]` section.
    pub name: &'static str,
    pub actions: Actions,
    /// The acting network's head.
    pub head: Head,
    /// The keys of its section.
    pub keys: &'static [&'static str],
    /// Its section as given, checked, with every default filled in for the run.
    pub settings: fn(&toml::Table, &RunConfig) -> Result<toml::Table>,
    /// Its networks, new, for a run.
    pub build: fn(&RunConfig, Device) -> Result<Box<dyn Algorithm>>,
}

/// The action space an algorithm trains on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Actions {
    Discrete,
    Continuous,
}

impl Actions {
    fn of(spec: &protocol::config::EnvSpec) -> Actions {
        match spec.discrete_actions {
            Some(_) => Actions::Discrete,
            None => Actions::Continuous,
        }
    }

    fn name(self) -> &'static str {
        match self {
            Actions::Discrete => "discrete",
            Actions::Continuous => "continuous",
        }
    }
}

pub struct UpdateStats {
    /// The Q (critic) loss; with twin critics, the mean of the two.
    pub loss: f32,
    /// The policy's loss; 0 for DQN, and for TD3 the last delayed update's.
    pub actor_loss: f32,
    pub mean_q: f32,
    /// A loss was not finite: no weight moved and the update was not counted.
    pub skipped: bool,
}

pub trait Algorithm {
    /// One gradient step on a batch; none where a loss is not finite.
    fn update(&mut self, batch: &BatchView) -> UpdateStats;
    /// One Polyak step of the target networks.
    fn update_target(&mut self);
    /// The policy network's weights, flat, for a snapshot.
    fn policy_weights(&mut self) -> &[f32];
    /// Layer sizes of the policy network.
    fn policy_sizes(&self) -> &[usize];
    fn head(&self) -> Head;
    fn updates(&self) -> u64;
    /// Everything training needs to go on from here: networks, target
    /// networks and optimiser states.
    fn state(&self) -> Vec<NetState>;
    /// Puts a saved [`state`](Algorithm::state) back; counting goes on from `updates`.
    fn restore(&mut self, nets: &[NetState], updates: u64) -> Result<()>;
}

fn names() -> String {
    let n: Vec<&str> = ALGORITHMS.iter().map(|s| s.name).collect();
    n.join(", ")
}

/// The registered algorithm of this name.
pub fn find(name: &str) -> Option<&'static Slice> {
    ALGORITHMS.iter().copied().find(|s| s.name == name)
}

/// The run's algorithm, refused unless it is registered and fits the
/// environment's action space (a Gymnasium run's, once probed).
pub fn slice(cfg: &RunConfig) -> Result<&'static Slice> {
    let name = cfg.learner.algo.as_str();
    let Some(s) = find(name) else {
        bail!(
            "learner.algo \"{name}\" is not an algorithm of this build: {}",
            names()
        );
    };
    if let Some(spec) = cfg.env.spec() {
        let actions = Actions::of(&spec);
        if s.actions != actions {
            let fitting: Vec<String> = ALGORITHMS
                .iter()
                .filter(|a| a.actions == actions)
                .map(|a| format!("\"{}\"", a.name))
                .collect();
            bail!(
                "learner.algo \"{name}\" does not fit env.kind \"{}\", which has {} actions: use learner.algo = {}",
                cfg.env.kind,
                actions.name(),
                fitting.join(" or ")
            );
        }
    }
    Ok(s)
}

/// Checks the run's algorithm and every `[learner.NAME]` section it gives
/// (each by its own algorithm), and fills in the defaults of the run's, so
/// that its `config.toml` shows every setting it trains with.
pub fn check(cfg: &mut RunConfig) -> Result<()> {
    let chosen = slice(cfg)?;
    let mut sections = std::mem::take(&mut cfg.learner.sections);
    let checked = check_sections(&mut sections, chosen, cfg);
    cfg.learner.sections = sections;
    checked
}

fn check_sections(
    sections: &mut std::collections::BTreeMap<String, toml::Table>,
    chosen: &Slice,
    cfg: &RunConfig,
) -> Result<()> {
    for (name, given) in sections.iter_mut() {
        let Some(s) = find(name) else {
            bail!(
                "learner.{name} is not a section of any algorithm (algorithms: {})",
                names()
            );
        };
        for key in given.keys() {
            if !s.keys.contains(&key.as_str()) {
                let owners: Vec<String> = ALGORITHMS
                    .iter()
                    .filter(|a| a.keys.contains(&key.as_str()))
                    .map(|a| format!("learner.{}", a.name))
                    .collect();
                let whose = match owners.is_empty() {
                    true => String::new(),
                    false => format!("; it is a key of {}", owners.join(" and ")),
                };
                let own = match s.keys.is_empty() {
                    true => "none".to_string(),
                    false => s.keys.join(", "),
                };
                bail!(
                    "learner.{name}.{key} is not a setting of {name} (its settings: {own}){whose}"
                );
            }
        }
        *given = (s.settings)(given, cfg).map_err(|e| anyhow::anyhow!("learner.{name}.{e:#}"))?;
    }
    let own = sections.entry(chosen.name.to_string()).or_default();
    *own = (chosen.settings)(own, cfg)?;
    if own.is_empty() {
        sections.remove(chosen.name);
    }
    Ok(())
}

/// [`RunConfig::load`], the algorithm checked and its defaults filled in.
pub fn load(preset: &str, overrides: &[String]) -> Result<RunConfig> {
    let mut cfg = RunConfig::load(preset, overrides)?;
    check(&mut cfg)?;
    Ok(cfg)
}

/// The run's algorithm with new networks.
pub fn build(cfg: &RunConfig, device: Device) -> Result<Box<dyn Algorithm>> {
    (slice(cfg)?.build)(cfg, device)
}

/// The head of the run's acting network and its outputs per row.
pub fn acting(cfg: &RunConfig) -> Result<(Head, usize)> {
    let s = slice(cfg)?;
    let spec = cfg.shape().spec;
    let actions = spec.discrete_actions.unwrap_or(spec.act_dim);
    Ok((s.head, s.head.width(actions)))
}

/// The policy network a run's actors and evaluator act with, before its
/// first snapshot: the run's layout, normalised as the run says.
pub fn acting_net(cfg: &RunConfig) -> Result<(Dims, PolicyNet)> {
    let dims = cfg.shape().dims;
    let (head, n_out) = acting(cfg)?;
    let net = PolicyNet::new(
        (dims.obs, dims.goal),
        &cfg.learner.hidden,
        n_out,
        head,
        cfg.learner.normalize.then_some(cfg.learner.norm_clip),
        policy::device(cfg)?.without_autodiff(),
    );
    Ok((dims, net))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn preset(name: &str, sets: &[&str]) -> Result<RunConfig> {
        let path = format!(
            "{}/../../deploy/presets/{name}.toml",
            env!("CARGO_MANIFEST_DIR")
        );
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        load(&path, &sets)
    }

    #[test]
    fn the_algorithm_must_fit_the_action_space() {
        let _rng = crate::shared::testing::rng_lock();
        let e = preset("bitflip15", &["learner.algo=ddpg"]).unwrap_err();
        assert!(format!("{e:#}").contains("discrete"), "{e:#}");
        assert!(
            format!("{e:#}").contains("use learner.algo = \"dqn\""),
            "{e:#}"
        );
        let e = preset("push", &["learner.algo=dqn"]).unwrap_err();
        assert!(
            format!("{e:#}").contains("\"ddpg\" or \"td3\" or \"sac\""),
            "{e:#}"
        );
        let e = preset("push", &["learner.algo=ppo"]).unwrap_err();
        assert!(format!("{e:#}").contains("dqn, ddpg, td3, sac"), "{e:#}");
    }

    #[test]
    fn a_key_of_another_algorithm_s_section_is_refused_by_name() {
        let _rng = crate::shared::testing::rng_lock();
        let e = preset("push", &["learner.sac.action_l2=0.5"]).unwrap_err();
        let said = format!("{e:#}");
        assert!(said.contains("learner.sac.action_l2"), "{said}");
        assert!(said.contains("learner.ddpg and learner.td3"), "{said}");
        let e = preset("push", &["learner.ddpg.tyop=1"]).unwrap_err();
        assert!(
            format!("{e:#}").contains("its settings: action_l2"),
            "{e:#}"
        );
        let e = preset("push", &["learner.ppo.clip=0.2"]).unwrap_err();
        assert!(
            format!("{e:#}").contains("learner.ppo is not a section"),
            "{e:#}"
        );
        let e = preset("push", &["learner.td3.policy_delay=0"]).unwrap_err();
        assert!(
            format!("{e:#}").contains("learner.td3.policy_delay"),
            "{e:#}"
        );
    }

    #[test]
    fn every_section_is_checked_and_the_run_s_own_is_filled_in() {
        let _rng = crate::shared::testing::rng_lock();
        // Another algorithm's section may ride along (a sweep over
        // learner.algo keeps one preset), checked as its own.
        let c = preset("push", &["learner.algo=sac", "learner.ddpg.action_l2=0.5"]).unwrap();
        assert_eq!(
            c.learner.sections["ddpg"]["action_l2"].as_float(),
            Some(0.5)
        );
        let sac = &c.learner.sections["sac"];
        assert_eq!(sac["target_entropy"].as_float(), Some(-4.0), "{sac:?}");
        assert_eq!(sac["init_alpha"].as_float(), Some(1.0), "{sac:?}");
        let text = c.to_toml();
        assert!(text.contains("[learner.sac]"), "{text}");
        // What the run wrote reads back as the same run.
        let mut back = RunConfig::from_toml_str(&text, &[]).unwrap();
        check(&mut back).unwrap();
        assert_eq!(back, c);
        let td3 = preset("push", &["learner.algo=td3"]).unwrap();
        let t = &td3.learner.sections["td3"];
        assert_eq!(t["policy_delay"].as_integer(), Some(2), "{t:?}");
        // DQN has no settings of its own: no empty section written.
        let dqn = preset("bitflip15", &[]).unwrap();
        assert!(dqn.learner.sections.is_empty());
    }

    #[test]
    fn the_acting_network_has_the_algorithm_s_head() {
        let _rng = crate::shared::testing::rng_lock();
        for (algo, head, width) in [
            ("ddpg", Head::Tanh, 4),
            ("td3", Head::Tanh, 4),
            ("sac", Head::SquashedGaussian, 8),
        ] {
            let c = preset("push", &[&format!("learner.algo={algo}")]).unwrap();
            assert_eq!(acting(&c).unwrap(), (head, width), "{algo}");
            let (_, net) = acting_net(&c).unwrap();
            assert_eq!(net.n_out(), width);
        }
        let c = preset("bitflip15", &[]).unwrap();
        assert_eq!(acting(&c).unwrap(), (Head::QValues, 15));
    }
}
