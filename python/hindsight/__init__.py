"""hindsight's tasks as Gymnasium environments.

    import gymnasium as gym
    import hindsight

    gym.register_envs(hindsight)
    env = gym.make("hindsight/Push-v0")
    envs = gym.make_vec("hindsight/Push-v0", num_envs=16)  # one call steps all 16

Ids: ``hindsight/Reach-v0``, ``hindsight/Push-v0``, ``hindsight/Slide-v0``,
``hindsight/PickAndPlace-v0`` and ``hindsight/BitFlip-v0`` (``n`` bits as a
keyword, 15 by default).
"""

from gymnasium.envs.registration import register, registry

from ._native import ARM_MAX_STEPS, Env as NativeEnv, VecEnv as NativeVecEnv
from .envs import HindsightEnv, HindsightVectorEnv

__all__ = ["HindsightEnv", "HindsightVectorEnv", "NativeEnv", "NativeVecEnv", "ENV_IDS"]

#: Gymnasium id -> (task, default keywords).
_TASKS = {
    "hindsight/Reach-v0": ("reach", {}),
    "hindsight/Push-v0": ("push", {}),
    "hindsight/Slide-v0": ("slide", {}),
    "hindsight/PickAndPlace-v0": ("pick_and_place", {}),
    "hindsight/BitFlip-v0": ("bitflip", {"n": 15}),
}

ENV_IDS = tuple(_TASKS)

for _id, (_task, _kwargs) in _TASKS.items():
    if _id not in registry:
        register(
            id=_id,
            entry_point="hindsight.envs:HindsightEnv",
            vector_entry_point="hindsight.envs:HindsightVectorEnv",
            kwargs={"task": _task, **_kwargs},
            # The env truncates itself at its limit (bit flipping's is n);
            # the spec says where for the libraries that read it.
            max_episode_steps=None if _task == "bitflip" else ARM_MAX_STEPS,
        )
