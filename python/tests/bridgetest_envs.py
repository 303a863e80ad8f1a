"""Environments that misbehave on purpose, for the bridge's tests (the
Python ones import this module; the launcher's tests put this folder on
PYTHONPATH and name ids as ``bridgetest_envs:Lying-v0``)."""

import os
from pathlib import Path

import gymnasium as gym
import numpy as np
from gymnasium import spaces

import hindsight


class Lying(hindsight.HindsightEnv):
    """Push, declaring Fetch's threshold (0.05) while its own reward may use
    another; optionally with a wider action box or NaN observations."""

    def __init__(self, threshold=0.04, box=1.0, nan_at=None, task="push"):
        super().__init__(task=task)
        self._threshold = threshold
        self._nan_at = nan_at
        self._t = 0
        if box != 1.0:
            self.action_space = spaces.Box(-box, box, shape=(4,), dtype=np.float32)

    def compute_reward(self, achieved_goal, desired_goal, info=None):
        d = np.linalg.norm(np.asarray(achieved_goal) - np.asarray(desired_goal), axis=-1)
        return -(d > self._threshold).astype(np.float32)

    def reset(self, *, seed=None, options=None):
        self._t = 0
        return super().reset(seed=seed, options=options)

    def step(self, action):
        obs, *rest = super().step(np.clip(action, -1, 1))
        self._t += 1
        if self._nan_at is not None and self._t >= self._nan_at:
            obs["observation"][0] = np.nan
        return (obs, *rest)


class RaisingOnce(hindsight.HindsightEnv):
    """Reach that raises on its 120th step in the first process to get
    there: the marker file named by HINDSIGHT_TEST_RAISE_MARKER says it has."""

    def __init__(self):
        super().__init__(task="reach")
        self._steps = 0

    def step(self, action):
        self._steps += 1
        marker = os.environ.get("HINDSIGHT_TEST_RAISE_MARKER")
        if marker and self._steps == 120 and not Path(marker).exists():
            Path(marker).write_text("raised\n")
            raise RuntimeError("a deliberate failure inside the environment's step")
        return super().step(action)


for name, kw in {
    "Lying-v0": {},
    "Honest-v0": {"threshold": 0.05},
    "WideBox-v0": {"threshold": 0.05, "box": 2.0},
    "Nan-v0": {"threshold": 0.05, "nan_at": 3},
}.items():
    gym.register(f"bridgetest_envs/{name}", entry_point=Lying, kwargs=kw, max_episode_steps=50)
gym.register("bridgetest_envs/RaisingOnce-v0", entry_point=RaisingOnce, max_episode_steps=50)
