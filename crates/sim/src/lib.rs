//! Goal-conditioned environments, in the spirit of Gymnasium's `GoalEnv`.
//! No IPC and no learning code lives here.

pub mod animate;
pub mod arm;
mod bitflip;
pub mod render;

pub use arm::{Fetch, Task};
pub use bitflip::BitFlip;

// The spec side of an environment lives in its own crate, so that the
// protocol knows it without building the physics.
pub use spec::{EnvKind, EnvSettings, EnvSpec, Reward};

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

/// A new environment, as `settings` describe it. PickAndPlace with a
/// grasped start starts that share of its episodes with the cube held
/// ([`Fetch::with_grasped_start`]); other kinds ignore the share.
pub fn make(settings: &EnvSettings) -> Box<dyn GoalEnv> {
    match Task::of(settings.kind) {
        Some(Task::PickAndPlace) if settings.grasped_start > 0.0 => {
            Box::new(Fetch::with_grasped_start(settings.grasped_start))
        }
        Some(t) => Box::new(Fetch::new(t)),
        None => Box::new(BitFlip::new(settings.bits)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_declared_reward_is_the_one_its_environment_gives() {
        for kind in EnvKind::ALL {
            let settings = EnvSettings {
                kind,
                bits: 8,
                ..Default::default()
            };
            let mut env = make(&settings);
            let spec = env.spec();
            // What the protocol reads without building the environment.
            assert_eq!(spec, settings.spec(), "{kind}");
            let o = env.reset(4).clone();
            let (a, d) = (&o.achieved_goal, &o.desired_goal);
            assert_eq!(env.compute_reward(a, d), spec.reward.of(a, d), "{kind}");
            assert_eq!(env.compute_reward(a, a), 0.0, "{kind}");
        }
    }

    #[test]
    fn training_envs_start_held_only_where_asked_and_test_envs_never() {
        let pick = |grasped_start| EnvSettings {
            kind: EnvKind::PickAndPlace,
            grasped_start,
            ..Default::default()
        };
        let mut held = make(&pick(1.0));
        let mut test = make(&pick(0.0));
        for seed in 0..5 {
            let rel = held.reset(seed).observation[6..9].to_vec();
            assert!(rel.iter().all(|v| v.abs() < 0.005), "{rel:?}");
            // Fetch's resets keep the cube 0.1 m or more from the gripper.
            let rel = &test.reset(seed).observation[6..9];
            assert!(rel[0].hypot(rel[1]) >= arm::MIN_OBJECT_GRIP_DISTANCE - 1e-3);
        }
        let mut plain = Fetch::new(Task::PickAndPlace);
        assert_eq!(plain.reset(3), test.reset(3));
    }
}
