"""The Gymnasium bridge's cost per env step: MuJoCo's Fetch*-v4 stepped
bare from Python (``env.step`` in a loop), through the bridge's Python
side (``hindsight.bridge.Stepper.step``, what the actor calls), and as a
run's actor steps it (Rust calling into Python once per step). Zero
actions, one process, one core.

    python bench/bridge_overhead.py --steps 20000

Prints a Markdown table for BENCHMARKS.md.
"""

import argparse
import json
import time

import gymnasium as gym
import numpy as np

from hindsight import _native, bridge

IDS = ["FetchReach-v4", "FetchPush-v4", "FetchSlide-v4", "FetchPickAndPlace-v4"]


def bare(env_id: str, steps: int) -> float:
    env = gym.make(env_id)
    env.reset(seed=1)
    a = np.zeros(env.action_space.shape, dtype=env.action_space.dtype)
    t = time.perf_counter()
    for i in range(steps):
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset(seed=i + 2)
    return (time.perf_counter() - t) / steps


def stepper(env_id: str, steps: int) -> float:
    s = bridge.Stepper(env_id)
    s.reset(1)
    a = np.zeros(4, dtype=np.float32)
    t = time.perf_counter()
    for i in range(steps):
        out = s.step(a)
        if out[4] or out[5]:
            s.reset(i + 2)
    return (time.perf_counter() - t) / steps


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--steps", type=int, default=20_000)
    args = p.parse_args()
    print("| env | bare env.step, µs | bridge's Python side, µs | as the actor steps it (Rust → Python), µs | bridge overhead, µs per step | overhead share |")
    print("| --- | --- | --- | --- | --- | --- |")
    for name in IDS:
        env_id = f"gymnasium_robotics:{name}"
        spec = json.dumps(bridge.probe(env_id, seed=1, pairs=1000))
        b = bare(env_id, args.steps)
        s = stepper(env_id, args.steps)
        r = _native.bridge_step_seconds(env_id, spec, args.steps)
        print(f"| {name} | {b * 1e6:.0f} | {s * 1e6:.0f} | {r * 1e6:.0f} | {(r - b) * 1e6:.0f} | {(r - b) / r:.0%} |", flush=True)


if __name__ == "__main__":
    main()
