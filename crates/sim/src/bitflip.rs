//! Bit flipping (HER paper §3.1): state and goal in {0,1}^n, an action flips
//! one bit, reward `-[s != g]`, at most n steps.

use crate::{EnvSpec, GoalEnv, Obs, StepInfo};
use rand::{Rng, SeedableRng, rngs::SmallRng};

pub struct BitFlip {
    n: usize,
    obs: Obs,
    t: usize,
}

impl BitFlip {
    pub fn new(n: usize) -> Self {
        assert!(n >= 1, "bit flipping needs at least one bit");
        BitFlip {
            n,
            obs: Obs::default(),
            t: 0,
        }
    }
}

impl GoalEnv for BitFlip {
    fn spec(&self) -> EnvSpec {
        spec::bitflip(self.n)
    }

    fn reset(&mut self, seed: u64) -> &Obs {
        let mut rng = SmallRng::seed_from_u64(seed);
        let state: Vec<f32> = (0..self.n).map(|_| rng.random_range(0..2) as f32).collect();
        // Both uniform, but never equal: an episode solved before it starts has no transition.
        let goal = loop {
            let g: Vec<f32> = (0..self.n).map(|_| rng.random_range(0..2) as f32).collect();
            if g != state {
                break g;
            }
        };
        self.obs = Obs {
            achieved_goal: state.clone(),
            observation: state,
            desired_goal: goal,
        };
        self.t = 0;
        &self.obs
    }

    fn step(&mut self, action: &[f32]) -> StepInfo {
        // Out-of-range indices are clamped rather than trusted.
        let i = (action[0].max(0.0) as usize).min(self.n - 1);
        let b = &mut self.obs.observation[i];
        *b = 1.0 - *b;
        self.obs.achieved_goal[i] = *b;
        self.t += 1;
        let reward = self.compute_reward(&self.obs.achieved_goal, &self.obs.desired_goal);
        let is_success = reward == 0.0;
        StepInfo {
            reward,
            terminated: is_success,
            truncated: !is_success && self.t >= self.n,
            is_success,
        }
    }

    fn obs(&self) -> &Obs {
        &self.obs
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flipping_every_differing_bit_reaches_the_goal() {
        let mut env = BitFlip::new(10);
        for seed in 0..50 {
            let o = env.reset(seed).clone();
            assert_ne!(o.observation, o.desired_goal);
            let diff: Vec<usize> = (0..10)
                .filter(|&i| o.observation[i] != o.desired_goal[i])
                .collect();
            for (k, &i) in diff.iter().enumerate() {
                let s = env.step(&[i as f32]);
                assert_eq!(s.is_success, k + 1 == diff.len());
                assert_eq!(s.terminated, s.is_success);
                assert_eq!(s.reward, if s.is_success { 0.0 } else { -1.0 });
            }
        }
    }

    #[test]
    fn truncates_after_n_steps() {
        let mut env = BitFlip::new(4);
        env.reset(3);
        let mut last = None;
        for _ in 0..4 {
            // Flipping bit 0 back and forth never reaches a goal that differs elsewhere
            // unless the goal differs only in bit 0; pick a seed where that is not so.
            last = Some(env.step(&[0.0]));
            if last.unwrap().terminated {
                return;
            }
        }
        assert!(last.unwrap().truncated);
    }

    #[test]
    fn compute_reward_takes_achieved_then_desired() {
        let env = BitFlip::new(3);
        assert_eq!(env.compute_reward(&[1.0, 0.0, 1.0], &[1.0, 0.0, 1.0]), 0.0);
        assert_eq!(env.compute_reward(&[1.0, 0.0, 1.0], &[1.0, 1.0, 1.0]), -1.0);
        // Rows of a vectorised call line up with their pairs.
        let achieved = [0.0, 0.0, 0.0, 1.0, 1.0, 1.0];
        let desired = [0.0, 0.0, 0.0, 1.0, 0.0, 1.0];
        let mut out = [9.0; 2];
        env.compute_rewards(&achieved, &desired, &mut out);
        assert_eq!(out, [0.0, -1.0]);
    }

    #[test]
    fn seeded_resets_repeat() {
        let mut a = BitFlip::new(20);
        let mut b = BitFlip::new(20);
        assert_eq!(a.reset(11), b.reset(11));
        assert_ne!(a.reset(12).clone(), *b.reset(13));
    }
}
