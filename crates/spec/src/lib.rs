//! What a run knows of an environment without stepping it: its sizes,
//! time limit and reward as data ([`EnvSpec`]), the simulator's kinds as
//! configuration files name them ([`EnvKind`]), and what the simulator
//! makes one from ([`EnvSettings`]). No physics lives here, so that the
//! wire protocol and what builds on it alone build without the simulator.

use serde::{Deserialize, Serialize};

/// Sizes of an environment's vectors. Serialised as a run's `env.spec`
/// when the environment is not the simulator's.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvSpec {
    pub obs_dim: usize,
    pub goal_dim: usize,
    /// Floats per action; 1 for a discrete action given as its index.
    pub act_dim: usize,
    /// `Some(n)`: actions are indices in `0..n`.
    pub discrete_actions: Option<usize>,
    /// Time limit (truncation).
    pub max_steps: usize,
    /// Whether reaching the goal ends the episode (then learning targets
    /// must not bootstrap past it).
    pub terminate_on_success: bool,
    /// No observation or goal entry of a real episode is larger than this
    /// in magnitude: replay refuses episodes that hold more.
    pub value_bound: f32,
    /// Every reward `compute_reward` gives lies in this closed range.
    pub reward_range: (f32, f32),
    /// What `compute_reward` computes, as data.
    pub reward: Reward,
}

/// A sparse goal reward as data, so that a process that never steps the
/// environment (the replay, relabelling goals) computes the very reward the
/// environment gives: 0 on reaching the goal, -1 otherwise.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Reward {
    /// `-(‖achieved − desired‖ > threshold)`, the Euclidean distance in f32:
    /// Fetch's.
    WithinDistance { threshold: f32 },
    /// `-(achieved ≠ desired)`: bit flipping's.
    Equal,
}

impl Reward {
    #[inline]
    pub fn of(&self, achieved: &[f32], desired: &[f32]) -> f32 {
        let missed = match *self {
            Reward::WithinDistance { threshold } => {
                let d2: f32 = achieved
                    .iter()
                    .zip(desired)
                    .map(|(x, y)| (x - y) * (x - y))
                    .sum();
                d2.sqrt() > threshold
            }
            Reward::Equal => achieved != desired,
        };
        -(missed as u8 as f32)
    }
}

/// The arm tasks' spec figures, which the simulator's arm obeys.
pub mod arm {
    pub const MAX_STEPS: usize = 50;
    pub const DISTANCE_THRESHOLD: f32 = 0.05;
    /// Reach observes the gripper alone: its position, finger openings,
    /// velocity and finger speeds.
    pub const OBS_DIM: usize = 10;
    /// The object tasks add the object's position, its place relative to
    /// the gripper, its rotation and velocities.
    pub const OBS_DIM_WITH_OBJECT: usize = 25;

    /// An arm task's spec, with `obs_dim` floats observed.
    pub fn spec(obs_dim: usize) -> super::EnvSpec {
        super::EnvSpec {
            obs_dim,
            goal_dim: 3,
            act_dim: 4,
            discrete_actions: None,
            max_steps: MAX_STEPS,
            terminate_on_success: false,
            // Positions within a few metres (the floor, the arm's reach),
            // angles within pi, velocities per step: far below this.
            value_bound: 100.0,
            // Sparse: 0 on reaching the goal, -1 otherwise.
            reward_range: (-1.0, 0.0),
            reward: super::Reward::WithinDistance {
                threshold: DISTANCE_THRESHOLD,
            },
        }
    }
}

/// The spec of bit flipping with `n` bits.
pub fn bitflip(n: usize) -> EnvSpec {
    EnvSpec {
        obs_dim: n,
        goal_dim: n,
        act_dim: 1,
        discrete_actions: Some(n),
        max_steps: n,
        // The paper counts reaching the goal at any step; the episode ends there.
        terminate_on_success: true,
        // Bits are 0 or 1.
        value_bound: 1.0,
        // Sparse: 0 on reaching the goal, -1 otherwise.
        reward_range: (-1.0, 0.0),
        reward: Reward::Equal,
    }
}

/// The simulator's environments, as configuration files spell them
/// (`bitflip`, `reach`, `push`, `slide`, `pick_and_place`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EnvKind {
    Bitflip,
    Reach,
    Push,
    Slide,
    PickAndPlace,
}

impl EnvKind {
    pub const ALL: [EnvKind; 5] = [
        EnvKind::Bitflip,
        EnvKind::Reach,
        EnvKind::Push,
        EnvKind::Slide,
        EnvKind::PickAndPlace,
    ];

    pub fn name(self) -> &'static str {
        match self {
            EnvKind::Bitflip => "bitflip",
            EnvKind::Reach => "reach",
            EnvKind::Push => "push",
            EnvKind::Slide => "slide",
            EnvKind::PickAndPlace => "pick_and_place",
        }
    }

    pub fn parse(name: &str) -> Option<EnvKind> {
        EnvKind::ALL.into_iter().find(|k| k.name() == name)
    }

    /// The spec of this environment (`bits`: bit flipping's n), known
    /// without building it.
    pub fn spec(self, bits: usize) -> EnvSpec {
        match self {
            EnvKind::Bitflip => bitflip(bits),
            EnvKind::Reach => arm::spec(arm::OBS_DIM),
            EnvKind::Push | EnvKind::Slide | EnvKind::PickAndPlace => {
                arm::spec(arm::OBS_DIM_WITH_OBJECT)
            }
        }
    }
}

impl std::fmt::Display for EnvKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// What the simulator makes an environment from (`sim::make`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EnvSettings {
    pub kind: EnvKind,
    /// Bit flipping's n; the arm tasks ignore it.
    pub bits: usize,
    /// PickAndPlace only: the share of resets that start with the cube
    /// held between the fingers (a training aid; 0 for test episodes).
    pub grasped_start: f64,
}

impl Default for EnvSettings {
    /// Reach's test episodes: the one kind that needs no other setting.
    fn default() -> Self {
        EnvSettings {
            kind: EnvKind::Reach,
            bits: 0,
            grasped_start: 0.0,
        }
    }
}

impl EnvSettings {
    /// The spec of the environment these settings make.
    pub fn spec(&self) -> EnvSpec {
        self.kind.spec(self.bits)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rewards_are_zero_on_the_goal_and_minus_one_off_it() {
        let r = Reward::WithinDistance { threshold: 0.05 };
        assert_eq!(r.of(&[0.0, 0.0, 0.0], &[0.0, 0.03, 0.04]), 0.0);
        assert_eq!(r.of(&[0.0, 0.0, 0.0], &[0.0, 0.0, 0.0501]), -1.0);
        assert_eq!(Reward::Equal.of(&[1.0, 0.0], &[1.0, 0.0]), 0.0);
        assert_eq!(Reward::Equal.of(&[1.0, 0.0], &[1.0, 1.0]), -1.0);
        // As a run's configuration spells it.
        let text = r#"{"kind":"within_distance","threshold":0.05}"#;
        assert_eq!(serde_json::from_str::<Reward>(text).unwrap(), r);
    }

    #[test]
    fn every_kind_is_parsed_from_its_name() {
        for kind in EnvKind::ALL {
            assert_eq!(EnvKind::parse(kind.name()), Some(kind));
            let quoted = serde_json::to_string(&kind).unwrap();
            assert_eq!(quoted, format!("\"{kind}\""));
        }
        assert_eq!(EnvKind::parse("gymnasium"), None);
    }
}
