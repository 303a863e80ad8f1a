"""Stable-Baselines3's HER on hindsight's Push, unmodified: SAC with
``HerReplayBuffer`` ('future' goals, 4 per transition), settings after
rl-baselines3-zoo's Fetch entries, sized down to a 2-core machine.

    pip install "./python[sb3]"
    python python/examples/sb3_her_push.py --steps 200000

Prints one line per evaluation: env steps so far and test success over
fresh episodes (deterministic actions).
"""

import argparse
import json

import gymnasium as gym
from stable_baselines3 import SAC, HerReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback

import hindsight

gym.register_envs(hindsight)


def test_success(model, env_id: str, episodes: int, seed: int) -> float:
    env = gym.make(env_id)
    wins = 0
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k)
        done = False
        info = {}
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        wins += info["is_success"] == 1.0
    return wins / episodes


class Evaluate(BaseCallback):
    def __init__(self, env_id: str, every: int, episodes: int):
        super().__init__()
        self.env_id, self.every, self.episodes = env_id, every, episodes

    def _on_step(self) -> bool:
        if self.num_timesteps % self.every == 0:
            # Test seeds far from any training episode's.
            s = test_success(self.model, self.env_id, self.episodes, seed=10**9 + self.num_timesteps)
            print(json.dumps({"env_steps": self.num_timesteps, "test_success": s}), flush=True)
        return True


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="hindsight/Push-v0")
    p.add_argument("--steps", type=int, default=200_000)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--eval-every", type=int, default=10_000)
    p.add_argument("--eval-episodes", type=int, default=20)
    p.add_argument("--learning-starts", type=int, default=1_000)
    args = p.parse_args()

    env = gym.make(args.env)
    model = SAC(
        "MultiInputPolicy",
        env,
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs=dict(n_sampled_goal=4, goal_selection_strategy="future"),
        learning_starts=args.learning_starts,
        batch_size=256,
        gamma=0.95,
        tau=0.05,
        learning_rate=1e-3,
        policy_kwargs=dict(net_arch=[256, 256, 256]),
        seed=args.seed,
        verbose=0,
    )
    model.learn(args.steps, callback=Evaluate(args.env, args.eval_every, args.eval_episodes))
    final = test_success(model, args.env, args.eval_episodes, seed=2 * 10**9)
    print(json.dumps({"env_steps": args.steps, "final_test_success": final}))


if __name__ == "__main__":
    main()
