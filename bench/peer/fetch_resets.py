"""Reference data from the Gymnasium-Robotics MuJoCo Fetch*-v4 tasks.

Measures, for FetchReach/Push/Slide/PickAndPlace-v4, the reset distributions
(gripper, object and goal positions over seeded resets), the task constants read
from the env instance, model geometry/friction, a short action-response probe,
the object's behaviour at rest, and (Slide only) how far a puck coasts on the
table from a given initial speed. Prints one JSON object to stdout; it is the
peer data the rapier re-implementation in crates/sim/src/arm/ is compared to.

Setup (a scratch venv outside the project's own tooling):

    python3 -m venv .venv-peer
    .venv-peer/bin/pip install "mujoco==3.3.7" "gymnasium-robotics==1.4.2" numpy

Run:

    .venv-peer/bin/python bench/peer/fetch_resets.py --resets 2000 > docs/results/fetch/fetch_resets.json
    .venv-peer/bin/python bench/peer/fetch_resets.py --grasp > docs/results/fetch/fetch_grasp.json
    .venv-peer/bin/python bench/peer/fetch_resets.py --strike > docs/results/fetch/fetch_strike.json
"""

import argparse
import json
import sys

import gymnasium as gym
import gymnasium_robotics
import mujoco
import numpy as np

TASKS = ("FetchReach-v4", "FetchPush-v4", "FetchSlide-v4", "FetchPickAndPlace-v4")
SLIDE_SPEEDS = (0.5, 1.0, 1.5, 2.0)
AIR_MARGIN = 1e-3  # a goal counts as "in the air" when z > height_offset + 1 mm
STOP_SPEED = 1e-3  # m/s, puck counts as stopped below this horizontal speed
MAX_COAST_S = 5.0
COAST_STARTS = (0.25, 0.275, 0.3, 0.325, 0.35)  # y offsets from the table centre (m)
SLIDE_PHASE = 0.3  # fit the deceleration while speed > 0.3 * v0
TRACE_EVERY = 5  # env steps between trace samples
PROBE_STEPS = 10
REST_STEPS = 50


def axis_stats(values):
    """Per-axis mean/min/max of an (n, k) array."""
    values = np.asarray(values)
    return {
        "mean": values.mean(axis=0).tolist(),
        "min": values.min(axis=0).tolist(),
        "max": values.max(axis=0).tolist(),
    }


def to_json(value):
    """Convert numpy scalars/arrays to plain JSON types."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def task_constants(env):
    u = env.unwrapped
    names = (
        "gripper_extra_height",
        "block_gripper",
        "has_object",
        "target_in_the_air",
        "target_offset",
        "obj_range",
        "target_range",
        "distance_threshold",
        "initial_gripper_xpos",
        "height_offset",
        "n_substeps",
        "reward_type",
    )
    consts = {n: to_json(getattr(u, n)) for n in names if hasattr(u, n)}
    consts["model_timestep"] = float(u.model.opt.timestep)
    consts["dt"] = float(u.dt)
    consts["max_episode_steps"] = env.spec.max_episode_steps
    return consts


def body_geoms(model, body_name):
    body_id = model.body(body_name).id
    return [g for g in range(model.ngeom) if model.geom_bodyid[g] == body_id]


def geom_info(model, geom_id):
    return {
        "name": model.geom(geom_id).name,
        "type": mujoco.mjtGeom(model.geom_type[geom_id]).name,
        "size": model.geom_size[geom_id].tolist(),
        "friction": model.geom_friction[geom_id].tolist(),
        "condim": int(model.geom_condim[geom_id]),
        "mass_of_body": float(model.body_mass[model.geom_bodyid[geom_id]]),
    }


def model_info(env):
    m = env.unwrapped.model
    info = {
        "gravity": m.opt.gravity.tolist(),
        "integrator": mujoco.mjtIntegrator(m.opt.integrator).name,
        "cone": mujoco.mjtCone(m.opt.cone).name,
        "table0_body_pos": m.body("table0").pos.tolist(),
        "table0_geoms": [geom_info(m, g) for g in body_geoms(m, "table0")],
        "finger_joint_range": {
            side: m.joint(f"robot0:{side}_gripper_finger_joint").range.tolist()
            for side in ("l", "r")
        },
        "actuators": [
            {
                "name": m.actuator(a).name,
                "ctrlrange": m.actuator_ctrlrange[a].tolist(),
                "kp": float(m.actuator_gainprm[a, 0]),
                "biastype": int(m.actuator_biastype[a]),
            }
            for a in range(m.nu)
        ],
    }
    if env.unwrapped.has_object:
        info["object_geom"] = geom_info(m, m.geom("object0").id)
        info["object_joint_damping"] = float(m.dof_damping[m.joint("object0:joint").dofadr[0]])
    return info


def reset_stats(env, n_resets):
    u = env.unwrapped
    grips, objs, goals = [], [], []
    for seed in range(n_resets):
        obs, _ = env.reset(seed=seed)
        o = obs["observation"]
        grips.append(o[0:3].copy())
        goals.append(obs["desired_goal"].copy())
        if u.has_object:
            objs.append(o[3:6].copy())
    grips, goals = np.array(grips), np.array(goals)
    out = {
        "resets": n_resets,
        "grip_pos": axis_stats(grips),
        "grip_minus_initial_gripper_xpos_max_abs": np.abs(grips - u.initial_gripper_xpos).max(axis=0).tolist(),
        "goal": axis_stats(goals),
        "goal_minus_initial_gripper_xpos": axis_stats(goals - u.initial_gripper_xpos),
    }
    if u.has_object:
        objs = np.array(objs)
        out["object_pos"] = axis_stats(objs)
        out["object_minus_initial_gripper_xpos"] = axis_stats(objs - u.initial_gripper_xpos)
        out["min_object_to_grip_xy"] = float(np.linalg.norm(objs[:, :2] - grips[:, :2], axis=1).min())
        air = goals[:, 2] > u.height_offset + AIR_MARGIN
        out["goal_in_air_share"] = float(air.mean())
        if air.any():
            out["goal_air_height_above_rest"] = axis_stats((goals[air, 2] - u.height_offset)[:, None])
    return out


def action_probe(env):
    """Grip-site displacement per step under zero and full +z action from reset(seed=0); finger qpos under full open/close."""
    u = env.unwrapped
    site = u.model.site("robot0:grip").id

    def run(action):
        env.reset(seed=0)
        start = u.data.site_xpos[site].copy()
        disp, fingers = [], []
        for _ in range(PROBE_STEPS):
            obs, *_ = env.step(np.array(action, dtype=np.float32))
            disp.append((u.data.site_xpos[site] - start).tolist())
            fingers.append(obs["observation"][9:11].tolist() if u.has_object else obs["observation"][3:5].tolist())
        return disp, fingers

    probe = {}
    probe["zero_action_grip_displacement"], _ = run([0, 0, 0, 0])
    probe["plus_z_grip_displacement"], _ = run([0, 0, 1, 0])
    # The share of the commanded 5 cm a step the gripper moves, along each
    # axis and at half the action (is the response linear?).
    probe["plus_x_grip_displacement"], _ = run([1, 0, 0, 0])
    probe["minus_y_grip_displacement"], _ = run([0, -1, 0, 0])
    probe["half_plus_x_grip_displacement"], _ = run([0.5, 0, 0, 0])
    if not u.block_gripper:
        _, probe["open_finger_qpos"] = run([0, 0, 0, 1])
        _, probe["close_finger_qpos"] = run([0, 0, 0, -1])
    return probe


FINGER_PROBE_ACTIONS = (1.0, -1.0, 0.1, -0.1)  # each held FINGER_PROBE_STEPS steps, in turn
FINGER_PROBE_STEPS = 5


def finger_response(env):
    """FetchPickAndPlace from reset(seed=0): the two fingers' openings summed
    after each step of the gripper actions FINGER_PROBE_ACTIONS (the same as
    `sim fidelity`'s finger_response)."""
    env.reset(seed=0)
    actions = [a for a in FINGER_PROBE_ACTIONS for _ in range(FINGER_PROBE_STEPS)]
    sums = []
    for a in actions:
        obs, *_ = env.step(np.array([0, 0, 0, a], dtype=np.float32))
        sums.append(round(float(obs["observation"][9] + obs["observation"][10]), 4))
    return {"actions": actions, "opening_sum": sums}


def go(env, obs, target, grip_action, steps):
    """Steps the gripper towards `target` (as far as a step goes, 0.033 m
    per unit of action) with the fingers' action `grip_action`."""
    for _ in range(steps):
        grip = obs["observation"][:3]
        move = np.clip((np.asarray(target) - grip) / 0.033, -1, 1)
        obs, *_ = env.step(np.append(move, grip_action).astype(np.float32))
    return obs


def grasp_probe(env, seeds=10):
    """FetchPickAndPlace: a scripted grasp (over the cube with the fingers
    open, down, close, lift 0.2 m) from resets 0..seeds-1. Reports each
    finger's opening while the lifted cube is held, and how far it rose."""
    u = env.unwrapped
    out = []
    for seed in range(seeds):
        obs, _ = env.reset(seed=seed)
        cube = obs["observation"][3:6].copy()
        obs = go(env, obs, cube + [0, 0, 0.08], 1.0, 15)
        obs = go(env, obs, cube, 1.0, 10)
        obs = go(env, obs, cube, -1.0, 6)
        start_z = obs["observation"][5]
        held = []
        for _ in range(12):
            obs = go(env, obs, cube + [0, 0, 0.21], -1.0, 1)
            held.append(obs["observation"][9:11].tolist())
        out.append(
            {
                "seed": seed,
                "finger_openings_held": held,
                "lifted_m": float(obs["observation"][5] - start_z),
                "cube_width_m": float(2 * u.model.geom("object0").size[0]),
            }
        )
    return out


# The grasp basin: where, off the cube's centre, a scripted grasp still
# lifts it (`fidelity::GRASP_OFFSETS`, `fidelity::GRASP_HEIGHTS`).
GRASP_OFFSETS = (-0.03, -0.02, -0.01, 0.0, 0.01, 0.02, 0.03)
GRASP_HEIGHTS = (0.0, 0.01, 0.02, 0.03)
GRASP_LIFTED = 0.1  # m the cube must rise to count as grasped


def grasp_from(env, dx, dy, dz):
    """From reset 0, the grasp of `grasp_probe` with the grip point at the
    cube's centre plus (dx, dy, dz): over it with the fingers open, down,
    close for 6 steps, then up 0.21 m for 12. How far the cube rose."""
    obs, _ = env.reset(seed=0)
    cube = obs["observation"][3:6].copy()
    at = cube + [dx, dy, dz]
    obs = go(env, obs, at + [0, 0, 0.08], 1.0, 15)
    obs = go(env, obs, at, 1.0, 10)
    obs = go(env, obs, at, -1.0, 6)
    start_z = obs["observation"][5]
    obs = go(env, obs, [at[0], at[1], cube[2] + 0.21], -1.0, 12)
    return {"dx": dx, "dy": dy, "dz": dz, "lifted_m": float(obs["observation"][5] - start_z)}


def grasp_basin(env):
    runs = [grasp_from(env, dx, dy, dz) for dz in GRASP_HEIGHTS for dx in GRASP_OFFSETS for dy in GRASP_OFFSETS]
    return {"runs": runs, "grasped": sum(r["lifted_m"] >= GRASP_LIFTED for r in runs) / len(runs)}


STRIKE_ACTIONS = (0.25, 0.5, 1.0)
STRIKE_HOLDS = (2, 3, 4, 5, 6, 8, 10, 12)
STRIKE_SIDE_OFFSETS = (0.005, 0.01, 0.02)
# Where in its stride the gripper meets the puck changes the bounce: the
# start distances of the gap probe (`fidelity::STRIKE_GAPS`), each action
# held 16 steps, long enough to reach the furthest at a quarter action.
STRIKE_GAPS = (0.07, 0.08, 0.09, 0.1, 0.11, 0.12, 0.13)
STRIKE_GAP_HOLD = 16


def strike_run(env, a, k, dy, gap=0.1):
    """FetchSlide: the puck at rest gap (m) ahead of the grip site (dy to the
    side), action a along +x held k steps, then zero until the puck stops,
    falls or MAX_COAST_S pass. The same strike as `sim fidelity`'s."""
    u = env.unwrapped
    m, d = u.model, u.data
    qa, va, _ = object_joint(env)
    site = m.site("robot0:grip").id
    env.reset(seed=0)
    g = d.site_xpos[site].copy()
    d.qpos[qa : qa + 7] = [g[0] + gap, g[1] + dy, u.height_offset, 1.0, 0.0, 0.0, 0.0]
    d.qvel[va : va + 6] = 0.0
    mujoco.mj_forward(m, d)
    start = d.qpos[qa : qa + 3].copy()
    grip_peak = puck_peak = 0.0
    for step in range(int(round(MAX_COAST_S / u.dt))):
        before = d.site_xpos[site].copy()
        env.step(np.array([a if step < k else 0.0, 0.0, 0.0, 0.0], dtype=np.float32))
        grip_peak = max(grip_peak, float(np.linalg.norm(d.site_xpos[site] - before)) / u.dt)
        v = float(np.linalg.norm(d.qvel[va : va + 2]))
        puck_peak = max(puck_peak, v)
        fell = bool(d.qpos[qa + 2] < u.height_offset - 0.05)
        if fell or (step > k and v < STOP_SPEED):
            break
    return {
        "a": a,
        "k": k,
        "dy": dy,
        "gap": gap,
        "grip_peak_speed": grip_peak,
        "puck_peak_speed": puck_peak,
        "dx": float(d.qpos[qa] - start[0]),
        "dy_out": float(d.qpos[qa + 1] - start[1]),
        "fell": fell,
    }


def strike_probe(env):
    runs = [strike_run(env, a, k, 0.0) for a in STRIKE_ACTIONS for k in STRIKE_HOLDS]
    return runs + [strike_run(env, 1.0, 6, dy) for dy in STRIKE_SIDE_OFFSETS]


def strike_gap_probe(env):
    return [strike_run(env, a, STRIKE_GAP_HOLD, 0.0, gap) for a in STRIKE_ACTIONS for gap in STRIKE_GAPS]


def object_joint(env):
    m = env.unwrapped.model
    joint = m.joint("object0:joint")
    return int(joint.qposadr[0]), int(joint.dofadr[0]), m.geom("object0").id


def object_contacts(model, data, obj_geom):
    """Names of geoms currently touching the object, with contact distances."""
    out = []
    for i in range(data.ncon):
        c = data.contact[i]
        if obj_geom in (c.geom1, c.geom2):
            other = c.geom2 if c.geom1 == obj_geom else c.geom1
            out.append((model.geom(other).name or f"geom{other}", float(c.dist)))
    return out


def table_contacts_at_reset(env):
    """Geoms touching the table right after reset(seed=0), with contact distances (negative = penetration)."""
    m, d = env.unwrapped.model, env.unwrapped.data
    table = set(body_geoms(m, "table0"))
    env.reset(seed=0)
    out = []
    for i in range(d.ncon):
        c = d.contact[i]
        if (c.geom1 in table) != (c.geom2 in table):
            other = c.geom2 if c.geom1 in table else c.geom1
            out.append((m.geom(other).name or f"geom{other}", float(c.dist)))
    return out


def rest_check(env):
    """Object state right after reset(seed=0) and over REST_STEPS zero-action steps."""
    u = env.unwrapped
    m, d = u.model, u.data
    qa, va, obj_geom = object_joint(env)
    env.reset(seed=0)
    start = d.qpos[qa : qa + 3].copy()
    reset_qvel = d.qvel[va : va + 6].tolist()
    contacts0 = object_contacts(m, d, obj_geom)
    lin, ang = [], []
    for _ in range(REST_STEPS):
        env.step(np.zeros(4, dtype=np.float32))
        lin.append(np.linalg.norm(d.qvel[va : va + 3]))
        ang.append(np.linalg.norm(d.qvel[va + 3 : va + 6]))
    return {
        "reset_qvel": reset_qvel,
        "contacts_at_reset": contacts0,
        "steps": REST_STEPS,
        "max_linear_speed": float(max(lin)),
        "max_angular_speed": float(max(ang)),
        "xyz_drift": (d.qpos[qa : qa + 3] - start).tolist(),
    }


def coast_run(env, speed, start):
    """Launch the Slide puck along +x from `start`; step zero actions until it stops, falls or MAX_COAST_S."""
    u = env.unwrapped
    m, d = u.model, u.data
    qa, va, obj_geom = object_joint(env)
    x_edge = m.body("table0").pos[0] + m.geom_size[body_geoms(m, "table0")[0]][0]
    table_top = m.body("table0").pos[2] + m.geom_size[body_geoms(m, "table0")[0]][2]
    env.reset(seed=0)
    d.qpos[qa : qa + 7] = [*start, 1.0, 0.0, 0.0, 0.0]
    d.qvel[va : va + 6] = [speed, 0.0, 0.0, 0.0, 0.0, 0.0]
    mujoco.mj_forward(m, d)
    touched, samples, left_at = set(), [], None
    for step in range(1, int(round(MAX_COAST_S / u.dt)) + 1):
        env.step(np.zeros(4, dtype=np.float32))
        t = step * u.dt
        touched.update(name for name, _ in object_contacts(m, d, obj_geom))
        v = float(np.linalg.norm(d.qvel[va : va + 2]))
        samples.append((t, v, float(d.qpos[qa] - start[0])))
        if left_at is None and d.qpos[qa] > x_edge:
            left_at = t
        if v < STOP_SPEED or d.qpos[qa + 2] < table_top:
            break
    samples = np.array(samples)
    sliding = samples[(samples[:, 1] > SLIDE_PHASE * speed) & (samples[:, 0] < (left_at or np.inf))]
    decel = float(-np.polyfit(sliding[:, 0], sliding[:, 1], 1)[0]) if len(sliding) >= 3 else None
    slow = samples[samples[:, 1] < SLIDE_PHASE * speed]
    return {
        "stopped": bool(samples[-1, 1] < STOP_SPEED),
        "time_s": float(samples[-1, 0]),
        "final_speed": float(samples[-1, 1]),
        "distance_x": float(samples[-1, 2]),
        "left_table_at_s": left_at,
        "fell_off": bool(d.qpos[qa + 2] < table_top),
        "slide_phase_decel": decel,
        "slide_phase_end": {"t": float(slow[0, 0]), "x": float(slow[0, 2])} if len(slow) else None,
        "geoms_touched": sorted(touched),
        "trace_t_v_x": samples[TRACE_EVERY - 1 :: TRACE_EVERY].round(4).tolist(),
    }


def puck_coast(env):
    """Coasting runs per speed from COAST_STARTS lateral start positions near the table's -x end."""
    u = env.unwrapped
    m = u.model
    table_pos = m.body("table0").pos
    table_half = m.geom_size[body_geoms(m, "table0")[0]]
    g = float(np.linalg.norm(m.opt.gravity))
    mu = float(max(m.geom_friction[m.geom("object0").id, 0], m.geom_friction[body_geoms(m, "table0")[0], 0]))
    starts = [
        np.array([table_pos[0] - table_half[0] + 0.1, table_pos[1] + dy, u.height_offset]) for dy in COAST_STARTS
    ]
    out = {
        "setup": "reset(seed=0); object qpos=[start, quat 1 0 0 0], qvel=[v,0,0,0,0,0]; env.step(zeros) until "
        f"horizontal COM speed < {STOP_SPEED} m/s, z below table top, or {MAX_COAST_S} s",
        "starts": [s.tolist() for s in starts],
        "mu_sliding_max_of_pair": mu,
        "slide_phase_definition": f"samples with speed > {SLIDE_PHASE} * v0 and still over the table",
        "trace_every_steps": TRACE_EVERY,
        "runs": [],
    }
    for speed in SLIDE_SPEEDS:
        runs = [coast_run(env, speed, s) for s in starts]
        out["runs"].append(
            {
                "speed": speed,
                "coulomb_stop_distance": speed**2 / (2 * mu * g),
                "coulomb_stop_time": speed / (mu * g),
                "per_start": runs,
            }
        )
    return out


def measure_task(name, n_resets):
    env = gym.make(name)
    try:
        out = {
            "constants": task_constants(env),
            "model": model_info(env),
            "resets": reset_stats(env, n_resets),
            "action_probe": action_probe(env),
            "table_contacts_at_reset": table_contacts_at_reset(env),
        }
        if env.unwrapped.has_object:
            out["object_rest"] = rest_check(env)
        if name.startswith("FetchSlide"):
            out["puck_coast"] = puck_coast(env)
        return out
    finally:
        env.close()


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--resets", type=int, default=2000, help="seeded resets per task (seeds 0..N-1)")
    parser.add_argument("--grasp", action="store_true", help="only the FetchPickAndPlace grasp probes and the fingers' response")
    parser.add_argument("--strike", action="store_true", help="only the FetchSlide strike probe")
    args = parser.parse_args()
    gym.register_envs(gymnasium_robotics)
    if args.strike:
        env = gym.make("FetchSlide-v4")
        json.dump({"versions": {"mujoco": mujoco.__version__}, "slide_strike": strike_probe(env), "slide_strike_gaps": strike_gap_probe(env)}, sys.stdout, indent=1)
        sys.stdout.write("\n")
        return
    if args.grasp:
        env = gym.make("FetchPickAndPlace-v4")
        json.dump({"grasp_probe": grasp_probe(env), "grasp_basin": grasp_basin(env), "finger_response": finger_response(env)}, sys.stdout, indent=1)
        sys.stdout.write("\n")
        return
    report = {
        "versions": {"mujoco": mujoco.__version__, "gymnasium_robotics": gymnasium_robotics.__version__, "gymnasium": gym.__version__},
        "tasks": {name: measure_task(name, args.resets) for name in TASKS},
    }
    json.dump(report, sys.stdout, indent=1)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
