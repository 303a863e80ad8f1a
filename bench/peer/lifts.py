"""How often a PickAndPlace run's own training episodes gripped and lifted the cube.

HER can relabel a goal in the air only from an episode whose cube left the
table, so a run learns to lift no faster than its exploration lifts. This
reads every training episode a run stored, oldest first, from either side:

  ours:      a replay snapshot, RUN/checkpoints/replay.safetensors (the store
             holds 1,000,000 transitions, so a run of the preset's budget keeps
             every episode it played)
  reference: a her_fetch.py checkpoint, runs/her-fetch/NAME-seed-S.pkl (its
             buffer, likewise, fills in order and keeps every episode)

Both sides observe as Fetch does (grip_pos 0:3, object_pos 3:6,
object_rel_pos 6:9, the two fingers' openings 9:11, ...) with a 5 cm cube.
Per window of env steps (50 per episode on both sides) it prints the share
of training episodes in which:

  reached   at some observation the grip point came within 5 cm of the
            cube's centre
  moved     the cube ended 2 cm or more from where it started, in the
            table plane
  gripped   at some observation the cube's centre lay within 2 cm of the
            grip point across and along the pads and 6 cm up or down (the
            pads' height: Fetch's reach from 1.85 cm below the grip point
            to 5.85 cm above it, ours 2.2 cm either way), with both pads
            on its faces (the two fingers' openings together within 6 mm
            of the cube's width; not each finger's, as the pair, pressing
            alike from both sides, shifts sideways in the hand)
  held      gripped for at least 3 observations in a row
  rose      the cube rose at least --rise above its start height (a tipped
            cube rises 1 cm, so this counts lifts and hard shoves)
  carried   it stayed that high for at least --held observations in a row
  fell_off  it ended more than 5 cm below its start (off the table)

and the share of all the window's observations in which the fingers stood
open wider than the cube (their two openings summed above 5 cm: room to
close on it), open_wide;

and, over all windows, how the grips ended (the next observation not
gripped): the fingers opened, or not (the cube moved out of that box
with the fingers on it, slipping or shifted in the grip); and the gripper
action (the fourth entry, added to each finger's opening) taken while
gripped; and, of the steps that began gripped with the fingers closing
(action below 0) and raised the hand 1 cm or more, the share in which the
cube came along (rose at least half as far): whether a grip holds when it
is used; and the same share by where the pads held the cube (its centre's
height from the grip point at the step's start). JSON on stdout.

    .venv-peer/bin/python bench/peer/lifts.py runs/results/pick_and_place/base/seed-1/checkpoints/replay.safetensors
    .venv-peer/bin/python bench/peer/lifts.py runs/her-fetch/pick_and_place-seed-2.pkl

Needs the scratch venv of bench/peer/README.md, with safetensors for ours
(`.venv-peer/bin/pip install safetensors`); torch unpickles the reference's.
"""

import argparse
import json
import pickle
import sys

import numpy as np

STEPS_PER_EPISODE = 50
CUBE_WIDTH = 0.05
NEAR = (0.02, 0.02, 0.06)  # m, the cube's centre from the grip point: x, y, z
WIDTH_TOL = 0.006  # m, the two openings' sum from the cube's width
HELD_GRIP = 3
REACHED = 0.05  # m, the grip point from the cube's centre
MOVED = 0.02  # m the cube ends from its start, in the table plane
LIFT_STEP = 0.01  # m the hand rises in a step that tries a lift
FELL_M = 0.05  # below its start: a cube resting on the table never sinks this far
# The cube's centre from the grip point, along z (m): bins of the lifting
# steps by where the pads held it. At our lowest grip point the cube's
# centre sits 1 mm below it and the palm's underside on the cube's top, so
# the bin from -3 mm up holds ours' grips with the palm on the cube.
GRIP_HEIGHT_BINS = (-0.06, -0.04, -0.03, -0.02, -0.01, -0.003, 0.06)


def episodes_ours(path):
    """(observations [E, T+1, 25], actions [E, T, 4]) from a hindsight replay snapshot."""
    from safetensors.numpy import load_file

    d = load_file(path)
    steps = d['steps'].astype(np.int64)
    if len(steps) == 0 or (steps != steps[0]).any():
        sys.exit(f'lifts: {path}: expected episodes of one length, got {sorted(set(steps.tolist()))}')
    e, t = len(steps), int(steps[0])
    return d['obs'].reshape(e, t + 1, -1), d['actions'].reshape(e, t, -1)


def episodes_reference(path):
    """Likewise from a her_fetch.py checkpoint's buffer (T-1 = 49 stored transitions)."""
    with open(path, 'rb') as f:
        state = pickle.load(f)
    n, b = state['buffer']['current_size'], state['buffer']['buffers']
    return np.asarray(b['o'][:n], np.float32), np.asarray(b['u'][:n], np.float32)


def longest_run(flags):
    """Per row, the longest stretch of consecutive True."""
    best = np.zeros(len(flags), np.int64)
    cur = np.zeros(len(flags), np.int64)
    for t in range(flags.shape[1]):
        cur = np.where(flags[:, t], cur + 1, 0)
        best = np.maximum(best, cur)
    return best


def share(flags):
    return round(float(flags.mean()), 4) if len(flags) else None


def measure(obs, actions, window_steps, rise, held):
    rel, fingers = obs[:, :, 6:9], obs[:, :, 9:11]
    gripped = ((np.abs(rel) < np.array(NEAR)).all(-1)
               & (np.abs(fingers.sum(-1) - CUBE_WIDTH) < WIDTH_TOL))
    z = obs[:, :, 5] - obs[:, :1, 5]
    up = z >= rise
    xy = obs[:, :, 3:5]
    rows = {
        'reached': (np.linalg.norm(rel, axis=-1) < REACHED).any(1),
        'moved': np.linalg.norm(xy[:, -1] - xy[:, 0], axis=-1) >= MOVED,
        'gripped': gripped.any(1),
        'held': longest_run(gripped) >= HELD_GRIP,
        'rose': up.any(1),
        'carried': longest_run(up) >= held,
        'fell_off': z[:, -1] < -FELL_M,
    }
    per = window_steps // STEPS_PER_EPISODE
    windows = []
    for start in range(0, len(obs), per):
        s = slice(start, start + per)
        n = len(obs[s])
        w = {'from_env_steps': start * STEPS_PER_EPISODE,
             'to_env_steps': (start + n) * STEPS_PER_EPISODE,
             'episodes': n}
        w.update({k: share(v[s]) for k, v in rows.items()})
        w['open_wide'] = share(fingers[s].sum(-1) > CUBE_WIDTH)
        windows.append(w)
    # A grip ends at an observation gripped whose next one is not.
    t_act = actions.shape[1]
    ends = gripped[:, :t_act] & ~gripped[:, 1:t_act + 1]
    after = fingers[:, 1:t_act + 1].sum(-1)
    opened = ends & (after > CUBE_WIDTH + WIDTH_TOL)
    grip_action = actions[:, :, 3][gripped[:, :t_act]]
    hand_up = obs[:, 1:t_act + 1, 2] - obs[:, :t_act, 2]
    cube_up = obs[:, 1:t_act + 1, 5] - obs[:, :t_act, 5]
    lifting = gripped[:, :t_act] & (actions[:, :, 3] < 0) & (hand_up >= LIFT_STEP)
    came = cube_up >= 0.5 * hand_up
    rel_z = rel[:, :t_act, 2]
    by_height = []
    for lo, hi in zip(GRIP_HEIGHT_BINS[:-1], GRIP_HEIGHT_BINS[1:]):
        m = lifting & (rel_z >= lo) & (rel_z < hi)
        by_height.append({'cube_centre_from_grip_z_m': [lo, hi], 'steps': int(m.sum()),
                          'cube_came_along': share(came[m])})
    return windows, {
        'grips_ended': int(ends.sum()),
        'by_the_fingers_opening': share(opened[ends]),
        'otherwise': share(~opened[ends]),
        'gripper_action_while_gripped': {
            'observations': int(len(grip_action)),
            'mean': round(float(grip_action.mean()), 3) if len(grip_action) else None,
            'share_opening': share(grip_action > 0),
        },
        'lifting_steps': {
            'steps': int(lifting.sum()),
            'cube_came_along': share(came[lifting]),
            'by_grip_height': by_height,
        },
    }


def main():
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('file', help='a replay.safetensors (ours) or a her_fetch.py checkpoint .pkl')
    p.add_argument('--window-env-steps', type=int, default=100_000)
    p.add_argument('--rise', type=float, default=0.02, help='metres above the start height')
    p.add_argument('--held', type=int, default=10, help='consecutive observations that high')
    a = p.parse_args()
    if a.window_env_steps < STEPS_PER_EPISODE or a.rise <= 0 or a.held < 1:
        sys.exit('lifts: --window-env-steps >= 50, --rise > 0 and --held >= 1')
    if a.file.endswith('.safetensors'):
        side, (obs, actions) = 'ours', episodes_ours(a.file)
    elif a.file.endswith('.pkl'):
        side, (obs, actions) = 'reference', episodes_reference(a.file)
    else:
        sys.exit(f'lifts: {a.file}: neither .safetensors (ours) nor .pkl (reference)')
    if obs.shape[-1] != 25 or actions.shape[-1] != 4:
        sys.exit(f'lifts: {a.file}: not PickAndPlace (observations {obs.shape}, actions {actions.shape})')
    windows, grips = measure(obs, actions, a.window_env_steps, a.rise, a.held)
    json.dump({'side': side, 'episodes': len(obs), 'rise_m': a.rise, 'held_observations': a.held,
               'windows': windows, 'grips': grips}, sys.stdout, indent=1)
    print()


if __name__ == '__main__':
    main()
