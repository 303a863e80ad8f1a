"""hindsight's tasks through Gymnasium, as a Python user drives them."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import hindsight

gym.register_envs(hindsight)

ARM_IDS = [i for i in hindsight.ENV_IDS if "BitFlip" not in i]


@pytest.mark.parametrize("env_id", hindsight.ENV_IDS)
def test_check_env_passes_for_every_id(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    with warnings.catch_warnings():
        # Unbounded observation boxes, as Gymnasium-Robotics' Fetch has them.
        warnings.filterwarnings("ignore", message=".*infinity.*")
        check_env(env.unwrapped)
    obs, _ = env.reset(seed=0)
    assert set(obs) == {"observation", "achieved_goal", "desired_goal"}
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.min() < frame.max(), "a picture, not a blank"


@pytest.mark.parametrize("env_id", hindsight.ENV_IDS)
def test_compute_reward_is_vectorised_and_agrees_with_step(env_id):
    env = gym.make(env_id).unwrapped
    obs, _ = env.reset(seed=3)
    achieved, desired, rewards = [], [], []
    for _ in range(40):
        obs, r, terminated, truncated, info = env.step(env.action_space.sample())
        achieved.append(obs["achieved_goal"])
        desired.append(obs["desired_goal"])
        rewards.append(r)
        assert info["is_success"] == float(r == 0.0)
        if terminated or truncated:
            obs, _ = env.reset()
    a, d = np.array(achieved), np.array(desired)
    # One call over the batch, as Stable-Baselines3's HerReplayBuffer makes it.
    got = env.compute_reward(a, d, [{}] * len(a))
    assert got.shape == (len(a),)
    np.testing.assert_array_equal(got, np.array(rewards, dtype=np.float32))
    # Any leading shape; float64 goals too.
    g = a.shape[1]
    grid = env.compute_reward(a[:40].reshape(5, 8, g).astype(np.float64), d[:40].reshape(5, 8, g), None)
    assert grid.shape == (5, 8)
    np.testing.assert_array_equal(grid.reshape(-1), got[:40])
    # Relabelled: a goal equal to what was achieved earns 0.
    assert (env.compute_reward(a, a, None) == 0.0).all()


def test_the_arm_reward_is_fetchs_threshold_on_distance():
    env = gym.make("hindsight/Push-v0").unwrapped
    t = env.distance_threshold
    assert t == pytest.approx(0.05)
    desired = np.zeros((4, 3), dtype=np.float32)
    achieved = np.array([[t * 0.5, 0, 0], [0, t * 0.99, 0], [0, 0, t * 1.01], [t, t, t]], dtype=np.float32)
    np.testing.assert_array_equal(env.compute_reward(achieved, desired, None), [0.0, 0.0, -1.0, -1.0])


@pytest.mark.parametrize("env_id", hindsight.ENV_IDS)
def test_a_seed_fixes_the_episodes_after_it_and_another_seed_changes_them(env_id):
    def episodes(seed):
        env = gym.make(env_id)
        env.action_space.seed(seed)
        out = []
        obs, _ = env.reset(seed=seed)
        for _ in range(3):
            out.append(obs["desired_goal"].copy())
            for _ in range(5):
                obs, *_ = env.step(env.action_space.sample())
            out.append(obs["observation"].copy())
            obs, _ = env.reset()
        return np.concatenate(out)

    np.testing.assert_array_equal(episodes(7), episodes(7))
    assert not np.array_equal(episodes(7), episodes(8))


@pytest.mark.parametrize("env_id", ["hindsight/Push-v0", "hindsight/BitFlip-v0"])
def test_the_vectorised_form_steps_as_the_single_envs_do(env_id):
    task, n = ("push", 0) if "Push" in env_id else ("bitflip", 15)
    seeds = [11, 12, 13, 14]
    vec = hindsight.NativeVecEnv(task, len(seeds), n)
    singles = [hindsight.NativeEnv(task, n) for _ in seeds]
    vo, vag, vdg = vec.reset(seeds)
    for env, seed, o in zip(singles, seeds, vo):
        np.testing.assert_array_equal(env.reset(seed)[0], o)
    rng = np.random.default_rng(0)
    act_dim = vec.spec()["act_dim"]
    for t in range(20):
        if n:
            actions = rng.integers(0, n, size=(len(seeds), 1)).astype(np.float32)
        else:
            actions = rng.uniform(-1, 1, size=(len(seeds), act_dim)).astype(np.float32)
        restart = np.zeros(len(seeds), dtype=bool)
        o, ag, dg, r, term, trunc, ok = vec.step(actions, restart, np.zeros(len(seeds), dtype=np.uint64))
        for i, env in enumerate(singles):
            so, sag, sdg, sr, sterm, strunc, sok = env.step(actions[i])
            np.testing.assert_array_equal(so, o[i])
            assert (sr, sterm, strunc, sok) == (r[i], term[i], trunc[i], ok[i])


def test_make_vec_autoresets_on_the_next_step():
    envs = gym.make_vec("hindsight/Reach-v0", num_envs=3)
    assert isinstance(envs.unwrapped, hindsight.HindsightVectorEnv)
    obs, _ = envs.reset(seed=5)
    assert obs["observation"].shape == (3, 10)
    for _ in range(50):
        obs, r, term, trunc, info = envs.step(envs.action_space.sample())
    assert trunc.all(), "arm episodes last 50 steps"
    first_goal = obs["desired_goal"].copy()
    obs, r, term, trunc, info = envs.step(envs.action_space.sample())
    assert (r == 0.0).all() and not term.any() and not trunc.any()
    assert not np.array_equal(obs["desired_goal"], first_goal), "new episodes, new goals"
    envs.close()


def test_bad_input_is_refused_with_a_reason():
    env = gym.make("hindsight/Push-v0").unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0, 0, 0], dtype=np.float32))
    with pytest.raises(ValueError, match="4"):
        env.step(np.zeros(3, dtype=np.float32))
    with pytest.raises(ValueError, match="shape"):
        env.compute_reward(np.zeros((2, 3)), np.zeros((3, 3)), None)
    with pytest.raises(ValueError, match="unknown task"):
        hindsight.HindsightEnv(task="walk")
    bits = gym.make("hindsight/BitFlip-v0", n=5).unwrapped
    bits.reset(seed=0)
    with pytest.raises(ValueError, match="index"):
        bits.step(7)
    # After refusals the env still steps.
    obs, *_ = env.step(np.zeros(4, dtype=np.float32))
    assert np.isfinite(obs["observation"]).all()


def test_a_declared_reward_computes_what_the_env_does():
    env = gym.make("hindsight/Slide-v0").unwrapped
    rng = np.random.default_rng(1)
    desired = rng.uniform(-1, 1, size=(500, 3)).astype(np.float32)
    achieved = desired + rng.uniform(-0.06, 0.06, size=(500, 3)).astype(np.float32)
    declared = '{"kind": "within_distance", "threshold": 0.05}'
    ours = hindsight._native.reward_of(declared, achieved, desired)
    np.testing.assert_array_equal(ours, env.compute_reward(achieved, desired, None))
    assert 0 < (ours == 0).sum() < 500, "both outcomes drawn"
    with pytest.raises(ValueError, match="not a reward"):
        hindsight._native.reward_of('{"kind": "dense"}', achieved, desired)
