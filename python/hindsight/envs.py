"""Gymnasium goal environments over hindsight's simulator.

Physics, rewards and pictures are the Rust ones (``hindsight._native``),
so a task behaves the same here as under the launcher.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from . import _native

#: Seeds handed to the simulator are drawn below this.
_SEED_BOUND = 2**63


def _spaces(spec: dict[str, Any]) -> tuple[spaces.Dict, spaces.Space]:
    discrete = spec["discrete_actions"]
    bounds = (0.0, 1.0) if discrete is not None else (-np.inf, np.inf)

    def box(dim: int) -> spaces.Box:
        return spaces.Box(bounds[0], bounds[1], shape=(dim,), dtype=np.float32)

    observation = spaces.Dict(
        {
            "observation": box(spec["obs_dim"]),
            "achieved_goal": box(spec["goal_dim"]),
            "desired_goal": box(spec["goal_dim"]),
        }
    )
    if discrete is not None:
        action = spaces.Discrete(discrete)
    else:
        action = spaces.Box(-1.0, 1.0, shape=(spec["act_dim"],), dtype=np.float32)
    return observation, action


def _goals(achieved_goal: Any, desired_goal: Any) -> tuple[np.ndarray, np.ndarray]:
    return (
        np.ascontiguousarray(achieved_goal, dtype=np.float32),
        np.ascontiguousarray(desired_goal, dtype=np.float32),
    )


class HindsightEnv(gym.Env):
    """One of hindsight's tasks with Gymnasium's goal-env interface.

    ``task`` is ``reach``, ``push``, ``slide``, ``pick_and_place`` or
    ``bitflip`` (with ``n`` bits). Observations are a dict of
    ``observation``, ``achieved_goal`` and ``desired_goal`` (float32);
    ``compute_reward(achieved_goal, desired_goal, info)`` takes goals of
    any leading shape, as Stable-Baselines3's ``HerReplayBuffer`` calls it.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}

    def __init__(self, task: str = "push", n: int = 0, render_mode: str | None = None):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} is not one of {self.metadata['render_modes']}")
        self._env = _native.Env(task, n)
        self.task_spec = self._env.spec()
        self.observation_space, self.action_space = _spaces(self.task_spec)
        self._discrete = self.task_spec["discrete_actions"] is not None
        self.render_mode = render_mode
        #: Fetch's reward threshold (metres); None for bit flipping.
        self.distance_threshold = self.task_spec["distance_threshold"]

    @staticmethod
    def _obs(o: np.ndarray, ag: np.ndarray, dg: np.ndarray) -> dict[str, np.ndarray]:
        return {"observation": o, "achieved_goal": ag, "desired_goal": dg}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        # Each episode's simulator seed comes from the env's generator, so a
        # seeded first reset fixes every episode after it.
        episode_seed = int(self.np_random.integers(0, _SEED_BOUND))
        return self._obs(*self._env.reset(episode_seed)), {}

    def step(self, action: Any):
        if self._discrete:
            a = np.array([int(action)], dtype=np.float32)
        else:
            a = np.ascontiguousarray(action, dtype=np.float32).reshape(-1)
        o, ag, dg, reward, terminated, truncated, success = self._env.step(a)
        info = {"is_success": float(success)}
        return self._obs(o, ag, dg), float(reward), terminated, truncated, info

    def compute_reward(self, achieved_goal: Any, desired_goal: Any, info: Any = None) -> np.ndarray:
        return self._env.compute_reward(*_goals(achieved_goal, desired_goal))

    def compute_terminated(self, achieved_goal: Any, desired_goal: Any, info: Any = None) -> np.ndarray:
        """Gymnasium-Robotics' GoalEnv method: bit flipping ends on success, the arm tasks never."""
        reached = self.compute_reward(achieved_goal, desired_goal) == 0.0
        return reached if self.task_spec["terminate_on_success"] else np.zeros_like(reached)

    def compute_truncated(self, achieved_goal: Any, desired_goal: Any, info: Any = None) -> np.ndarray:
        """Gymnasium-Robotics' GoalEnv method: the time limit is the env's own step count."""
        return np.zeros(np.shape(achieved_goal)[:-1], dtype=bool)

    def render(self):
        if self.render_mode == "rgb_array":
            return self._env.render()
        return None


class HindsightVectorEnv(VectorEnv):
    """``num_envs`` copies of one task stepped by one call into the
    simulator (no Python loop per env), with Gymnasium's next-step
    autoreset: the step after an episode ends starts the next one there.
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        task: str = "push",
        n: int = 0,
        render_mode: str | None = None,
        max_episode_steps: int | None = None,
    ):
        if render_mode is not None:
            raise ValueError("the vectorised form does not render; make single envs to draw them")
        self._env = _native.VecEnv(task, num_envs, n)
        self.task_spec = self._env.spec()
        # make_vec passes the registered limit on; the envs keep their own.
        if max_episode_steps not in (None, self.task_spec["max_steps"]):
            raise ValueError(
                f"{task} episodes last {self.task_spec['max_steps']} steps; "
                f"max_episode_steps={max_episode_steps} cannot change that"
            )
        self.num_envs = num_envs
        self.single_observation_space, self.single_action_space = _spaces(self.task_spec)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._discrete = self.task_spec["discrete_actions"] is not None
        self._restart = np.zeros(num_envs, dtype=bool)
        self.render_mode = None

    def _seeds(self) -> np.ndarray:
        return self.np_random.integers(0, _SEED_BOUND, size=self.num_envs, dtype=np.uint64)

    @staticmethod
    def _obs(o: np.ndarray, ag: np.ndarray, dg: np.ndarray) -> dict[str, np.ndarray]:
        return {"observation": o, "achieved_goal": ag, "desired_goal": dg}

    def reset(self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None):
        if isinstance(seed, (list, tuple)):
            raise ValueError("seed the vectorised form with one int; each env's episodes follow from it")
        super().reset(seed=seed)
        self._restart[:] = False
        return self._obs(*self._env.reset([int(s) for s in self._seeds()])), {}

    def step(self, actions: Any):
        if self._discrete:
            a = np.asarray(actions, dtype=np.float32).reshape(self.num_envs, 1)
        else:
            a = np.ascontiguousarray(actions, dtype=np.float32).reshape(self.num_envs, -1)
        restart = self._restart.copy()
        o, ag, dg, rewards, terminated, truncated, success = self._env.step(a, restart, self._seeds())
        self._restart = terminated | truncated
        stepped = ~restart
        info = {"is_success": success.astype(np.float64), "_is_success": stepped}
        return self._obs(o, ag, dg), rewards, terminated, truncated, info

    def compute_reward(self, achieved_goal: Any, desired_goal: Any, info: Any = None) -> np.ndarray:
        return self._env.compute_reward(*_goals(achieved_goal, desired_goal))
