"""How far the Gymnasium-Robotics Fetch*-v4 gripper wanders from its initial position.

For FetchReach/Push/Slide/PickAndPlace-v4, runs seeded episodes under uniformly
random actions in [-1, 1]^4 and records the gripper position obs["observation"][0:3]
minus env.unwrapped.initial_gripper_xpos after every env step. Reports per-axis
extremes and tail quantiles of that displacement, the share of steps (and of
episodes with at least one such step) outside a workspace box relative to the
initial gripper position, and how low the gripper gets against the table top.
A greedy scripted walk (full speed straight at the goal, fingers idle) stands in
for a trained policy. Prints one JSON object to stdout; it tells whether the
workspace box clamp in the rapier re-implementation (crates/sim/src/arm/) binds.

Setup (a scratch venv outside the project's own tooling):

    python3 -m venv .venv-peer
    .venv-peer/bin/pip install "mujoco==3.3.7" "gymnasium-robotics==1.4.2" numpy

Run:

    .venv-peer/bin/python bench/peer/fetch_reach_box.py --episodes 500 > docs/results/fetch/fetch_reach_box.json
"""

import argparse
import json
import sys

import gymnasium as gym
import gymnasium_robotics
import mujoco
import numpy as np

TASKS = ("FetchReach-v4", "FetchPush-v4", "FetchSlide-v4", "FetchPickAndPlace-v4")
STEPS = 50
QUANTILES = (0.001, 0.01, 0.99, 0.999)
GREEDY_GAIN = 0.05  # action = clip((goal - grip) / GREEDY_GAIN, -1, 1)
AXES = ("x", "y", "z")


def table_top_z(model):
    """Top face z of the table0 box geom."""
    body = model.body("table0").id
    geom = next(g for g in range(model.ngeom) if model.geom_bodyid[g] == body)
    return float(model.body_pos[body][2] + model.geom_size[geom][2])


def random_policy(rng):
    return lambda obs: rng.uniform(-1.0, 1.0, size=4).astype(np.float32)


def greedy_policy(obs):
    action = np.zeros(4, dtype=np.float32)
    action[:3] = np.clip((obs["desired_goal"] - obs["observation"][0:3]) / GREEDY_GAIN, -1.0, 1.0)
    return action


def rollouts(env, policy, episodes):
    """(episodes, STEPS, 3) gripper displacement from initial_gripper_xpos, plus absolute grip z."""
    u = env.unwrapped
    disp = np.empty((episodes, STEPS, 3))
    grip_z = np.empty((episodes, STEPS))
    for ep in range(episodes):
        obs, _ = env.reset(seed=ep)
        for t in range(STEPS):
            obs, *_ = env.step(policy(obs))
            grip = obs["observation"][0:3]
            disp[ep, t] = grip - u.initial_gripper_xpos
            grip_z[ep, t] = grip[2]
    return disp, grip_z


def outside_box(disp, lo, hi):
    """Boolean (episodes, STEPS, 3) mask of axes outside [lo, hi]."""
    return (disp < lo) | (disp > hi)


def summarize(disp, grip_z, lo, hi, table_z, quantiles=True):
    flat = disp.reshape(-1, 3)
    out_axes = outside_box(disp, lo, hi)
    out_any = out_axes.any(axis=2)
    out = {
        "steps_recorded": int(out_any.size),
        "min": flat.min(axis=0).tolist(),
        "max": flat.max(axis=0).tolist(),
        "max_abs": np.abs(flat).max(axis=0).tolist(),
    }
    if quantiles:
        out["quantiles"] = {f"q{q * 100:g}%": np.quantile(flat, q, axis=0).tolist() for q in QUANTILES}
    out.update(
        {
            "outside_box_step_share": float(out_any.mean()),
            "outside_box_episode_share": float(out_any.any(axis=1).mean()),
            "outside_box_step_share_per_axis": out_axes.reshape(-1, 3).mean(axis=0).tolist(),
            "outside_box_episode_share_per_axis": out_axes.any(axis=1).mean(axis=0).tolist(),
            "min_grip_z": float(grip_z.min()),
            "min_grip_z_minus_table_top": float(grip_z.min() - table_z),
        }
    )
    return out


def measure_task(name, episodes, lo, hi, greedy):
    env = gym.make(name)
    try:
        u = env.unwrapped
        table_z = table_top_z(u.model)
        rng = np.random.default_rng(0)
        disp, grip_z = rollouts(env, random_policy(rng), episodes)
        out = {
            "initial_gripper_xpos": u.initial_gripper_xpos.tolist(),
            "table_top_z": table_z,
            "random_actions": summarize(disp, grip_z, lo, hi, table_z),
        }
        if greedy:
            disp, grip_z = rollouts(env, greedy_policy, episodes)
            out["greedy_to_goal"] = summarize(disp, grip_z, lo, hi, table_z, quantiles=False)
        return out
    finally:
        env.close()


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=500, help="seeded episodes per task (seeds 0..N-1)")
    parser.add_argument("--box-x", type=float, nargs=2, default=(-0.30, 0.45), metavar=("LO", "HI"))
    parser.add_argument("--box-y", type=float, nargs=2, default=(-0.45, 0.45), metavar=("LO", "HI"))
    parser.add_argument("--box-z", type=float, nargs=2, default=(-np.inf, 0.315), metavar=("LO", "HI"))
    parser.add_argument(
        "--greedy-tasks", nargs="*", default=["FetchPush-v4"], help="tasks that also get the greedy scripted walk"
    )
    args = parser.parse_args()
    lo = np.array([args.box_x[0], args.box_y[0], args.box_z[0]])
    hi = np.array([args.box_x[1], args.box_y[1], args.box_z[1]])
    gym.register_envs(gymnasium_robotics)
    report = {
        "versions": {"mujoco": mujoco.__version__, "gymnasium_robotics": gymnasium_robotics.__version__, "gymnasium": gym.__version__},
        "setup": {
            "episodes": args.episodes,
            "steps_per_episode": STEPS,
            "displacement": 'obs["observation"][0:3] - env.unwrapped.initial_gripper_xpos after each env.step (reset obs excluded)',
            "random_actions": "numpy default_rng(0) per task, uniform [-1, 1]^4; env.reset(seed=episode)",
            "greedy_to_goal": f"action[:3] = clip((desired_goal - grip) / {GREEDY_GAIN}, -1, 1), action[3] = 0",
            "box_lo": [None if np.isinf(v) else v for v in lo.tolist()],
            "box_hi": [None if np.isinf(v) else v for v in hi.tolist()],
            "box_note": "None = unbounded; a step is outside when any axis is below lo or above hi",
            "axes": AXES,
        },
        "tasks": {name: measure_task(name, args.episodes, lo, hi, name in args.greedy_tasks) for name in TASKS},
    }
    json.dump(report, sys.stdout, indent=1)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
