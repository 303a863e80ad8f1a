"""Env steps/s from Python, one process on one core: hindsight's tasks
through Gymnasium, single (``gym.make``) and vectorised (``gym.make_vec``,
one call steps every env), beside Gymnasium-Robotics' MuJoCo Fetch*-v4
where it is installed. Random actions, as bench/peer/envspeed.py.

    pip install ./python   # and, for the MuJoCo column: "mujoco==3.3.7" "gymnasium-robotics==1.4.2"
    python bench/python_envspeed.py --seconds 5 --num-envs 16

Prints a Markdown table for BENCHMARKS.md.
"""

import argparse
import time

import gymnasium as gym

import hindsight

gym.register_envs(hindsight)

TASKS = [
    ("hindsight/Reach-v0", "FetchReach-v4"),
    ("hindsight/Push-v0", "FetchPush-v4"),
    ("hindsight/Slide-v0", "FetchSlide-v4"),
    ("hindsight/PickAndPlace-v0", "FetchPickAndPlace-v4"),
]


def single(env: gym.Env, seconds: float) -> float:
    env.reset(seed=0)
    env.action_space.seed(0)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        n += 1
        if terminated or truncated:
            env.reset()
    return n / (time.perf_counter() - t0)


def vectorised(envs, seconds: float) -> float:
    envs.reset(seed=0)
    envs.action_space.seed(0)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        envs.step(envs.action_space.sample())
        n += envs.num_envs
    return n / (time.perf_counter() - t0)


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--num-envs", type=int, default=16)
    args = p.parse_args()
    try:
        import gymnasium_robotics

        gym.register_envs(gymnasium_robotics)
        have_fetch = True
    except ImportError:
        have_fetch = False
    print(
        f"| task | hindsight, gym.make, steps/s | hindsight, gym.make_vec ({args.num_envs} envs), steps/s "
        "| MuJoCo Fetch*-v4, gym.make, steps/s | single: ours / MuJoCo | vectorised: ours / MuJoCo |"
    )
    print("| --- | --- | --- | --- | --- | --- |")
    for ours, fetch in TASKS:
        s = single(gym.make(ours), args.seconds)
        v = vectorised(gym.make_vec(ours, num_envs=args.num_envs), args.seconds)
        if have_fetch:
            m = single(gym.make(fetch), args.seconds)
            cells = f"{m:,.0f} | {s / m:.1f}x | {v / m:.1f}x"
        else:
            cells = "not installed | | "
        print(f"| {ours} | {s:,.0f} | {v:,.0f} | {cells} |", flush=True)


if __name__ == "__main__":
    main()
