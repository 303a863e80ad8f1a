//! Goal-conditioned environments, in the spirit of Gymnasium's `GoalEnv`.
//! No IPC and no learning code lives here.

pub mod animate;
pub mod arm;
mod bitflip;
pub mod render;

pub use arm::{Fetch, Task};
pub use bitflip::BitFlip;

/// Sizes of an environment's vectors. Serialised as a run's `env.spec`
/// when the environment is not the simulator's.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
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
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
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

/// What the agent sees.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Obs {
    pub observation: Vec<f32>,
    pub achieved_goal: Vec<f32>,
    pub desired_goal: Vec<f32>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepInfo {
    pub reward: f32,
    pub terminated: bool,
    pub truncated: bool,
    pub is_success: bool,
}

pub trait GoalEnv: Send {
    fn spec(&self) -> EnvSpec;
    /// Starts an episode; the same seed gives the same episode.
    fn reset(&mut self, seed: u64) -> &Obs;
    /// Applies one action; the new observation is available from [`GoalEnv::obs`].
    fn step(&mut self, action: &[f32]) -> StepInfo;
    fn obs(&self) -> &Obs;
    /// Sparse reward of one (achieved, desired) pair: the spec's
    /// [`Reward`]. Pure, so the replay service computes it on relabelled
    /// goals from the spec alone.
    fn compute_reward(&self, achieved: &[f32], desired: &[f32]) -> f32 {
        self.spec().reward.of(achieved, desired)
    }
    fn is_success(&self, achieved: &[f32], desired: &[f32]) -> bool {
        self.compute_reward(achieved, desired) == 0.0
    }
    /// Vectorised [`GoalEnv::compute_reward`] over `n` rows of `goal_dim` floats.
    fn compute_rewards(&self, achieved: &[f32], desired: &[f32], out: &mut [f32]) {
        let g = self.spec().goal_dim;
        assert_eq!(
            achieved.len(),
            desired.len(),
            "achieved and desired must have the same rows"
        );
        assert_eq!(achieved.len(), out.len() * g, "one reward per row");
        for (i, r) in out.iter_mut().enumerate() {
            *r = self.compute_reward(&achieved[i * g..(i + 1) * g], &desired[i * g..(i + 1) * g]);
        }
    }
}

/// `env.kind`: the environments a run can train on, as configuration
/// files spell them (`bitflip`, `reach`, `push`, `slide`, `pick_and_place`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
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

    /// The arm task, for every kind but bit flipping.
    pub fn task(self) -> Option<Task> {
        Task::ALL.into_iter().find(|t| t.kind() == self)
    }

    /// The spec of this environment (`bits`: bit flipping's n), known
    /// without building it.
    pub fn spec(self, bits: usize) -> EnvSpec {
        match self.task() {
            Some(t) => t.spec(),
            None => BitFlip::spec_of(bits),
        }
    }

    /// A new environment of this kind.
    pub fn make(self, bits: usize) -> Box<dyn GoalEnv> {
        match self.task() {
            Some(t) => Box::new(Fetch::new(t)),
            None => Box::new(BitFlip::new(bits)),
        }
    }

    /// A training actor's environment: as [`EnvKind::make`], but with
    /// PickAndPlace starting that share of its episodes with the cube held
    /// ([`Fetch::with_grasped_start`]). Test episodes come from `make`.
    pub fn make_training(self, bits: usize, grasped_start: f64) -> Box<dyn GoalEnv> {
        match self.task() {
            Some(Task::PickAndPlace) if grasped_start > 0.0 => {
                Box::new(Fetch::with_grasped_start(grasped_start))
            }
            _ => self.make(bits),
        }
    }
}

impl std::fmt::Display for EnvKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_declared_reward_is_the_one_its_environment_gives() {
        let r = Reward::WithinDistance { threshold: 0.05 };
        assert_eq!(r.of(&[0.0, 0.0, 0.0], &[0.0, 0.03, 0.04]), 0.0);
        assert_eq!(r.of(&[0.0, 0.0, 0.0], &[0.0, 0.0, 0.0501]), -1.0);
        assert_eq!(Reward::Equal.of(&[1.0, 0.0], &[1.0, 0.0]), 0.0);
        assert_eq!(Reward::Equal.of(&[1.0, 0.0], &[1.0, 1.0]), -1.0);
        for kind in EnvKind::ALL {
            let mut env = kind.make(8);
            let spec = env.spec();
            let o = env.reset(4).clone();
            let (a, d) = (&o.achieved_goal, &o.desired_goal);
            assert_eq!(env.compute_reward(a, d), spec.reward.of(a, d), "{kind}");
            assert_eq!(env.compute_reward(a, a), 0.0, "{kind}");
        }
        // As a run's configuration spells it.
        let text = r#"{"kind":"within_distance","threshold":0.05}"#;
        assert_eq!(serde_json::from_str::<Reward>(text).unwrap(), r);
    }

    #[test]
    fn training_envs_start_held_only_where_asked_and_test_envs_never() {
        let mut held = EnvKind::PickAndPlace.make_training(0, 1.0);
        let mut test = EnvKind::PickAndPlace.make(0);
        for seed in 0..5 {
            let rel = held.reset(seed).observation[6..9].to_vec();
            assert!(rel.iter().all(|v| v.abs() < 0.005), "{rel:?}");
            // Fetch's resets keep the cube 0.1 m or more from the gripper.
            let rel = &test.reset(seed).observation[6..9];
            assert!(rel[0].hypot(rel[1]) >= arm::MIN_OBJECT_GRIP_DISTANCE - 1e-3);
        }
        let mut plain = EnvKind::PickAndPlace.make_training(0, 0.0);
        assert_eq!(plain.reset(3), test.reset(3));
    }
}
