"""The launcher's probe of a Gymnasium environment: the spec it reads, and
each refusal, with a message that says what to do."""

import os

import gymnasium as gym
import numpy as np
import pytest

import bridgetest_envs  # noqa: F401  (registers the misbehaving envs)
import hindsight
from hindsight import bridge

gym.register_envs(hindsight)


def test_the_probe_reads_the_spec_and_declares_the_reward():
    spec = bridge.probe("hindsight/Push-v0", seed=1)
    assert spec["obs_dim"] == 25 and spec["goal_dim"] == 3 and spec["act_dim"] == 4
    assert spec["discrete_actions"] is None and spec["max_steps"] == 50
    assert spec["reward"] == {"kind": "within_distance", "threshold": pytest.approx(0.05)}
    # An env whose own reward agrees with the declared one passes too.
    assert bridge.probe("bridgetest_envs/Honest-v0", seed=1)["reward"]["threshold"] == pytest.approx(0.05)


def test_a_reward_that_is_not_the_declared_one_is_refused_with_the_first_differing_pair():
    with pytest.raises(bridge.Refused) as e:
        bridge.probe("bridgetest_envs/Lying-v0", seed=1)
    said = str(e.value)
    assert "bridgetest_envs/Lying-v0" in said and "first: achieved" in said and "of 10000 pairs" in said


def test_a_missing_package_names_its_install_command():
    with pytest.raises(bridge.Refused, match="pip install no_such_package"):
        bridge.probe("no_such_package:Thing-v0", seed=0)


def test_an_unregistered_id_is_refused():
    with pytest.raises(bridge.Refused, match="not a registered Gymnasium environment"):
        bridge.probe("hindsight/Juggle-v0", seed=0)


def test_an_env_without_the_goal_interface_is_refused():
    with pytest.raises(bridge.Refused, match="no goal interface"):
        bridge.probe("CartPole-v1", seed=0)


def test_actions_outside_the_learners_range_are_refused_with_the_wrapper_to_use():
    with pytest.raises(bridge.Refused, match="RescaleAction"):
        bridge.probe("bridgetest_envs/WideBox-v0", seed=0)


def test_observations_that_are_not_finite_are_refused():
    with pytest.raises(bridge.Refused, match="not finite at step 3"):
        bridge.probe("bridgetest_envs/Nan-v0", seed=0)


def test_the_stepper_gives_flat_float32_arrays_and_repeats_a_seeded_episode():
    a, b = bridge.Stepper("hindsight/Reach-v0"), bridge.Stepper("hindsight/Reach-v0")
    first = a.reset(2**63 + 5)
    assert [x.dtype for x in first] == [np.float32] * 3 and first[0].shape == (10,)
    np.testing.assert_array_equal(first[2], b.reset(2**63 + 5)[2])
    out = a.step(np.zeros(4, dtype=np.float32))
    assert len(out) == 7 and isinstance(out[3], float) and isinstance(out[6], bool)


def test_fetch_through_the_probe_when_installed():
    if not os.environ.get("CI"):
        # deploy/test.sh always installs it; elsewhere its absence is a skip.
        pytest.importorskip("gymnasium_robotics")
    spec = bridge.probe("gymnasium_robotics:FetchReach-v4", seed=3)
    assert (spec["obs_dim"], spec["goal_dim"], spec["act_dim"], spec["max_steps"]) == (10, 3, 4, 50)
    assert spec["reward"]["threshold"] == pytest.approx(0.05)
