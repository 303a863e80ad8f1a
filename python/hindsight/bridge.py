"""A Gymnasium goal environment as a hindsight run's environment: the
launcher's probe of it before any process starts.

    python -m hindsight.bridge probe --id gymnasium_robotics:FetchPush-v4 --seed 1

prints the environment's spec as one JSON line (sizes, action bounds, the
time limit and the declared reward, checked against the env's own
``compute_reward``), or a message saying what is wrong and exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from typing import Any

import numpy as np

#: Modules whose pip name differs from their import name.
_PIP_NAMES = {"gymnasium_robotics": "gymnasium-robotics mujoco", "gymnasium": "gymnasium"}

#: Observations beyond this magnitude are refused as implausible.
VALUE_BOUND = 1.0e4


class Refused(Exception):
    """The environment cannot be a run's; the message says why."""


def make(env_id: str):
    import gymnasium as gym

    module = env_id.split(":", 1)[0] if ":" in env_id else None
    try:
        if module is not None:
            importlib.import_module(module)
    except ModuleNotFoundError as e:
        name = e.name or module
        pip = _PIP_NAMES.get(name, name)
        raise Refused(f"{env_id}: the module {name!r} is not installed for {sys.executable}: pip install {pip}")
    try:
        return gym.make(env_id)
    except gym.error.Error as e:
        raise Refused(f"{env_id} is not a registered Gymnasium environment ({e})")


def declared_reward(env) -> dict[str, Any]:
    """The reward as data, read from the env: Fetch's threshold on the goal distance."""
    threshold = getattr(env.unwrapped, "distance_threshold", None)
    if threshold is None:
        raise Refused(
            f"{env.spec.id}: no distance_threshold on the env, so its reward cannot be declared "
            "(hindsight relabels with -(|achieved - desired| > distance_threshold))"
        )
    return {"kind": "within_distance", "threshold": float(threshold)}


def reward_of(reward: dict[str, Any], achieved: np.ndarray, desired: np.ndarray) -> np.ndarray:
    """The declared reward, as the replay computes it (float32 distances)."""
    from . import _native

    return _native.reward_of(json.dumps(reward), np.ascontiguousarray(achieved, np.float32),
                             np.ascontiguousarray(desired, np.float32))


def check_reward(env, reward: dict[str, Any], pairs: int, seed: int) -> None:
    """The declared reward against the env's own on `pairs` random
    (achieved, desired) pairs, around the threshold so both outcomes come."""
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    goals = [obs["desired_goal"]]
    for _ in range(20):
        obs, _ = env.reset()
        goals.append(obs["desired_goal"])
    desired = np.array(goals)[rng.integers(0, len(goals), size=pairs)].astype(np.float64)
    direction = rng.normal(size=desired.shape)
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    t = reward.get("threshold", 1.0)
    achieved = desired + direction * rng.uniform(0.0, 2.0 * t, size=(pairs, 1))
    # As the replay stores them: float32.
    achieved, desired = achieved.astype(np.float32), desired.astype(np.float32)
    theirs = np.asarray(env.unwrapped.compute_reward(achieved, desired, [{}] * pairs), dtype=np.float64).reshape(-1)
    ours = np.asarray(reward_of(reward, achieved, desired), dtype=np.float64)
    differ = np.flatnonzero(theirs != ours)
    if len(differ):
        i = differ[0]
        raise Refused(
            f"{env.spec.id}: the declared reward {reward} differs from the env's compute_reward on "
            f"{len(differ)} of {pairs} pairs; first: achieved {achieved[i].tolist()}, desired "
            f"{desired[i].tolist()}: env {theirs[i]}, declared {ours[i]}"
        )


def probe(env_id: str, seed: int, pairs: int = 10_000) -> dict[str, Any]:
    from gymnasium import spaces

    env = make(env_id)
    space = env.observation_space
    keys = {"observation", "achieved_goal", "desired_goal"}
    if not isinstance(space, spaces.Dict) or set(space.spaces) != keys:
        raise Refused(f"{env_id} has no goal interface: its observations must be a Dict of {sorted(keys)}, not {space}")
    if not hasattr(env.unwrapped, "compute_reward"):
        raise Refused(f"{env_id} has no compute_reward(achieved_goal, desired_goal, info)")
    dims = {k: int(np.prod(space[k].shape)) for k in keys}
    act = env.action_space
    if isinstance(act, spaces.Box):
        if act.shape is None or len(act.shape) != 1:
            raise Refused(f"{env_id}: a Box action must be a vector, not of shape {act.shape}")
        if not (np.all(act.low == -1.0) and np.all(act.high == 1.0)):
            # The learner's actions are tanh's, in [-1, 1] per entry.
            raise Refused(
                f"{env_id}: its action box is [{act.low.min()}, {act.high.max()}], and the learner acts in [-1, 1]: "
                "wrap the env in gymnasium.wrappers.RescaleAction(env, -1, 1) and register that"
            )
        action = {"act_dim": int(act.shape[0]), "discrete_actions": None}
    elif isinstance(act, spaces.Discrete):
        if act.start != 0:
            raise Refused(f"{env_id}: discrete actions must start at 0, not {act.start}")
        action = {"act_dim": 1, "discrete_actions": int(act.n)}
    else:
        raise Refused(f"{env_id}: actions must be a Box or Discrete, not {act}")
    if env.spec is None or env.spec.max_episode_steps is None:
        raise Refused(f"{env_id} has no time limit (max_episode_steps): hindsight's episodes need one")
    reward = declared_reward(env)
    check_reward(env, reward, pairs, seed)
    # Plausible observations: finite, and within the bound the replay enforces.
    obs, _ = env.reset(seed=seed)
    for step in range(env.spec.max_episode_steps):
        for k in keys:
            v = np.asarray(obs[k], dtype=np.float64)
            if not np.isfinite(v).all():
                raise Refused(f"{env_id}: its {k} is not finite at step {step}: {v.tolist()}")
            if np.abs(v).max(initial=0.0) > VALUE_BOUND:
                raise Refused(f"{env_id}: its {k} exceeds {VALUE_BOUND} at step {step}: {v.tolist()}")
        obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            break
    env.close()
    if dims["achieved_goal"] != dims["desired_goal"]:
        raise Refused(f"{env_id}: achieved and desired goals differ in size ({dims['achieved_goal']}, {dims['desired_goal']})")
    # hindsight's EnvSpec, as a run's env.spec holds it.
    return {
        "obs_dim": dims["observation"],
        "goal_dim": dims["achieved_goal"],
        **action,
        "max_steps": int(env.spec.max_episode_steps),
        # Gymnasium's goal envs end on their time limit; whatever terminates
        # early is the env's own end, bootstrapped through as Fetch's never is.
        "terminate_on_success": False,
        "value_bound": VALUE_BOUND,
        "reward_range": [-1.0, 0.0],
        "reward": reward,
    }


KEYS = ("observation", "achieved_goal", "desired_goal")


class Stepper:
    """What the Rust actor calls once per reset and step: flat float32
    arrays in and out, so that the Rust side unpacks no dicts."""

    def __init__(self, env_id: str):
        from gymnasium import spaces

        self.env = make(env_id)
        self.discrete = isinstance(self.env.action_space, spaces.Discrete)
        self.dtype = getattr(self.env.action_space, "dtype", np.float32)

    @staticmethod
    def _parts(obs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return tuple(np.ascontiguousarray(obs[k], dtype=np.float32).reshape(-1) for k in KEYS)

    def reset(self, seed: int):
        obs, _ = self.env.reset(seed=int(seed))
        return self._parts(obs)

    def step(self, action: np.ndarray):
        # A copy: the Rust side reuses its action buffer.
        a = int(action[0]) if self.discrete else np.array(action, dtype=self.dtype)
        obs, reward, terminated, truncated, info = self.env.step(a)
        success = bool(info.get("is_success", reward == 0.0))
        return (*self._parts(obs), float(reward), bool(terminated), bool(truncated), success)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hindsight.bridge")
    sub = p.add_subparsers(dest="cmd", required=True)
    pr = sub.add_parser("probe", help="the env's spec as JSON, or why it cannot be a run's")
    pr.add_argument("--id", required=True)
    pr.add_argument("--seed", type=int, default=0)
    pr.add_argument("--pairs", type=int, default=10_000)
    args = p.parse_args(argv)
    try:
        print(json.dumps(probe(args.id, args.seed, args.pairs)))
    except Refused as e:
        print(str(e), file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
