//! Figures to set beside Gymnasium-Robotics' MuJoCo Fetch tasks: the reset
//! distributions (gripper, object and goal, relative to the initial
//! gripper, since the two arms stand in different frames), how far a puck
//! coasts on the Slide table from a given speed, and how a strike sends it.

use super::scripted::walk;
use super::{Fetch, TABLE_TOP, Task};
use crate::GoalEnv;
use serde::Serialize;

/// Per-axis mean, min and max.
#[derive(Debug, Clone, Serialize)]
pub struct Spread {
    pub mean: [f64; 3],
    pub min: [f64; 3],
    pub max: [f64; 3],
}

impl Spread {
    fn of(points: &[[f64; 3]]) -> Spread {
        let mut s = Spread {
            mean: [0.0; 3],
            min: [f64::INFINITY; 3],
            max: [f64::NEG_INFINITY; 3],
        };
        for p in points {
            for (i, &v) in p.iter().enumerate() {
                s.mean[i] += v / points.len() as f64;
                s.min[i] = s.min[i].min(v);
                s.max[i] = s.max[i].max(v);
            }
        }
        s
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct ResetStats {
    pub resets: usize,
    /// The grip point at reset, its height measured from the table top.
    pub grip_above_table: [f64; 3],
    /// Object and goal positions minus the initial grip point.
    pub object_minus_grip: Option<Spread>,
    pub goal_minus_grip: Spread,
    /// Goal and object heights above the table top.
    pub goal_z_above_table: (f64, f64),
    /// Share of goals more than 1 mm above where the object rests.
    pub goals_in_the_air: f64,
    /// Smallest object-to-gripper distance in the table plane.
    pub min_object_grip_xy: Option<f64>,
}

/// Resets `task` from seeds `0..n` and summarises where things start.
pub fn reset_stats(task: Task, n: usize) -> ResetStats {
    let mut env = Fetch::new(task);
    let (mut objects, mut goals) = (Vec::new(), Vec::new());
    let (mut in_air, mut min_xy, mut grip0) = (0usize, f64::INFINITY, [0.0; 3]);
    let (mut zlo, mut zhi) = (f64::INFINITY, f64::NEG_INFINITY);
    for seed in 0..n as u64 {
        let obs = env.reset(seed).clone();
        let g: [f64; 3] = std::array::from_fn(|i| obs.observation[i] as f64);
        grip0 = g;
        let goal: [f64; 3] = std::array::from_fn(|i| obs.desired_goal[i] as f64 - g[i]);
        goals.push(goal);
        zlo = zlo.min(obs.desired_goal[2] as f64 - TABLE_TOP as f64);
        zhi = zhi.max(obs.desired_goal[2] as f64 - TABLE_TOP as f64);
        if task.has_object() {
            let o: [f64; 3] = std::array::from_fn(|i| obs.observation[3 + i] as f64 - g[i]);
            min_xy = min_xy.min((o[0] * o[0] + o[1] * o[1]).sqrt());
            in_air += task.goal_in_the_air(&obs) as usize;
            objects.push(o);
        }
    }
    ResetStats {
        resets: n,
        grip_above_table: [grip0[0], grip0[1], grip0[2] - TABLE_TOP as f64],
        object_minus_grip: task.has_object().then(|| Spread::of(&objects)),
        goal_minus_grip: Spread::of(&goals),
        goal_z_above_table: (zlo, zhi),
        goals_in_the_air: in_air as f64 / n as f64,
        min_object_grip_xy: task.has_object().then_some(min_xy),
    }
}

/// How long a coast or a strike is followed before it counts as ended, s.
const PROBE_SECONDS: f32 = 5.0;

/// A puck on the Slide table set moving along +x at `speed` (m/s) from
/// 0.1 m inside the table's near end, the gripper idle elsewhere.
#[derive(Debug, Clone, Serialize)]
pub struct Coast {
    pub speed: f64,
    /// When its speed has fallen to 30 % of the start: seconds, metres.
    pub t_at_30_percent: Option<f64>,
    pub x_at_30_percent: Option<f64>,
    /// Distance when it stopped (below 1 mm/s), fell off, or 5 s passed.
    pub distance: f64,
    pub stopped_after_s: Option<f64>,
    pub fell_off: bool,
}

pub fn coast(speed: f64) -> Coast {
    let mut env = Fetch::new(Task::Slide);
    env.reset(0);
    let (centre, half) = Task::Slide.table();
    let start = [
        centre[0] - half[0] + 0.1,
        centre[1] + 0.3,
        TABLE_TOP + super::PUCK_HALF_HEIGHT,
    ];
    env.set_object_motion(start, [speed as f32, 0.0, 0.0]);
    let mut out = Coast {
        speed,
        t_at_30_percent: None,
        x_at_30_percent: None,
        distance: 0.0,
        stopped_after_s: None,
        fell_off: false,
    };
    let steps = (PROBE_SECONDS / super::CONTROL_DT) as usize;
    for k in 1..=steps {
        env.step(&[0.0; 4]);
        let (p, v) = env.object_motion();
        let t = k as f64 * super::CONTROL_DT as f64;
        out.distance = (p[0] - start[0]) as f64;
        let s = ((v[0] * v[0] + v[1] * v[1]) as f64).sqrt();
        if out.t_at_30_percent.is_none() && s <= 0.3 * speed {
            out.t_at_30_percent = Some(t);
            out.x_at_30_percent = Some(out.distance);
        }
        if p[2] < TABLE_TOP - 0.05 {
            out.fell_off = true;
            break;
        }
        if s < 1e-3 {
            out.stopped_after_s = Some(t);
            break;
        }
    }
    out
}

/// A strike on the Slide puck: the puck at rest `gap` ahead of the
/// gripper (and `dy` to the side), the action `a` along +x held for `k`
/// env steps, then zero until the puck stops, falls or 5 s pass. Set beside
/// the same strike in MuJoCo (`bench/peer/fetch_resets.py --strike`).
#[derive(Debug, Clone, Serialize)]
pub struct Strike {
    pub a: f64,
    pub k: usize,
    pub dy: f64,
    pub gap: f64,
    /// The gripper's fastest step, m/s.
    pub grip_peak_speed: f64,
    /// The puck's fastest, m/s: its speed when the strike lets it go.
    pub puck_peak_speed: f64,
    /// Where the puck ended, from where it started.
    pub dx: f64,
    pub dy_out: f64,
    pub fell: bool,
}

pub fn strike(a: f64, k: usize, dy: f64) -> Strike {
    strike_from(0.1, a, k, dy)
}

/// `strike` with the puck `gap` (m) ahead of the gripper.
pub fn strike_from(gap: f64, a: f64, k: usize, dy: f64) -> Strike {
    let mut env = Fetch::new(Task::Slide);
    env.reset(0);
    let g = env.grip();
    let start = [
        g[0] + gap as f32,
        g[1] + dy as f32,
        TABLE_TOP + super::PUCK_HALF_HEIGHT,
    ];
    env.set_object_motion(start, [0.0; 3]);
    let mut out = Strike {
        a,
        k,
        dy,
        gap,
        grip_peak_speed: 0.0,
        puck_peak_speed: 0.0,
        dx: 0.0,
        dy_out: 0.0,
        fell: false,
    };
    let steps = (PROBE_SECONDS / super::CONTROL_DT) as usize;
    for step in 0..steps {
        let before = env.grip();
        let x = if step < k { a as f32 } else { 0.0 };
        env.step(&[x, 0.0, 0.0, 0.0]);
        let after = env.grip();
        let moved: f32 = (0..3)
            .map(|i| (after[i] - before[i]).powi(2))
            .sum::<f32>()
            .sqrt();
        out.grip_peak_speed = out.grip_peak_speed.max((moved / super::CONTROL_DT) as f64);
        let (p, v) = env.object_motion();
        let s = ((v[0] * v[0] + v[1] * v[1]) as f64).sqrt();
        out.puck_peak_speed = out.puck_peak_speed.max(s);
        out.dx = (p[0] - start[0]) as f64;
        out.dy_out = (p[1] - start[1]) as f64;
        if p[2] < TABLE_TOP - 0.05 {
            out.fell = true;
            break;
        }
        if step > k && s < 1e-3 {
            break;
        }
    }
    out
}

/// The action sizes every strike probe uses (`STRIKE_ACTIONS` in
/// `fetch_resets.py`).
pub const STRIKE_ACTIONS: [f64; 3] = [0.25, 0.5, 1.0];

/// The strikes `sim fidelity` reports, the grid of `fetch_resets.py
/// --strike`: three action sizes held 2 to 12 steps, then a full-speed
/// strike 6 steps long from three offsets to the side.
pub fn strike_probe() -> Vec<Strike> {
    let square = STRIKE_ACTIONS
        .into_iter()
        .flat_map(|a| [2, 3, 4, 5, 6, 8, 10, 12].map(|k| strike(a, k, 0.0)));
    let offset = [0.005, 0.01, 0.02].map(|dy| strike(1.0, 6, dy));
    square.chain(offset).collect()
}

/// Where in its stride the gripper meets the puck changes the bounce, in
/// MuJoCo as here: the strikes of `strike_gap_probe` start the puck at
/// these distances (m) ahead of the gripper.
pub const STRIKE_GAPS: [f64; 7] = [0.07, 0.08, 0.09, 0.1, 0.11, 0.12, 0.13];
/// Long enough to reach the furthest of `STRIKE_GAPS` at a quarter action.
pub const STRIKE_GAP_HOLD: usize = 16;

/// Each of `STRIKE_ACTIONS`, held `STRIKE_GAP_HOLD` steps, from each of
/// `STRIKE_GAPS`: the grid of `fetch_resets.py --strike`'s `slide_strike_gaps`.
pub fn strike_gap_probe() -> Vec<Strike> {
    STRIKE_ACTIONS
        .into_iter()
        .flat_map(|a| STRIKE_GAPS.map(|gap| strike_from(gap, a, STRIKE_GAP_HOLD, 0.0)))
        .collect()
}

/// Offsets (m) of the grasp basin's grip point from the cube's centre along
/// each table axis, and its heights above the centre (`GRASP_OFFSETS` and
/// `GRASP_HEIGHTS` in `fetch_resets.py`).
pub const GRASP_OFFSETS: [f64; 7] = [-0.03, -0.02, -0.01, 0.0, 0.01, 0.02, 0.03];
pub const GRASP_HEIGHTS: [f64; 4] = [0.0, 0.01, 0.02, 0.03];
/// How far (m) the cube must rise for a grasp to count.
pub const GRASP_LIFTED: f64 = 0.1;

#[derive(Debug, Clone, Serialize)]
pub struct Grasp {
    pub dx: f64,
    pub dy: f64,
    pub dz: f64,
    pub lifted_m: f64,
}

/// From reset 0 of PickAndPlace, a scripted grasp with the grip point at
/// the cube's centre plus (dx, dy, dz): over it with the fingers open,
/// down, close for 6 steps, then up 0.21 m for 12; how far the cube rose.
/// The steps of `fetch_resets.py`'s `grasp_from`.
pub fn grasp_from(dx: f64, dy: f64, dz: f64) -> Grasp {
    let mut env = Fetch::new(Task::PickAndPlace);
    env.reset(0);
    let cube = env.object_pos();
    let at = [
        cube[0] + dx as f32,
        cube[1] + dy as f32,
        cube[2] + dz as f32,
    ];
    walk(&mut env, [at[0], at[1], at[2] + 0.08], 1.0, 15);
    walk(&mut env, at, 1.0, 10);
    walk(&mut env, at, -1.0, 6);
    let start_z = env.object_pos()[2];
    walk(&mut env, [at[0], at[1], cube[2] + 0.21], -1.0, 12);
    Grasp {
        dx,
        dy,
        dz,
        lifted_m: (env.object_pos()[2] - start_z) as f64,
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct GraspBasin {
    pub runs: Vec<Grasp>,
    /// Share of the runs that lifted the cube `GRASP_LIFTED` or more.
    pub grasped: f64,
}

/// Where, off the cube's centre, a scripted grasp still lifts it: every
/// height of `GRASP_HEIGHTS` by every offset of `GRASP_OFFSETS` in x and y.
pub fn grasp_basin() -> GraspBasin {
    let runs: Vec<Grasp> = GRASP_HEIGHTS
        .into_iter()
        .flat_map(|dz| {
            GRASP_OFFSETS.into_iter().flat_map(move |dx| {
                GRASP_OFFSETS
                    .into_iter()
                    .map(move |dy| grasp_from(dx, dy, dz))
            })
        })
        .collect();
    let grasped =
        runs.iter().filter(|g| g.lifted_m >= GRASP_LIFTED).count() as f64 / runs.len() as f64;
    GraspBasin { runs, grasped }
}

/// The gripper entries of `finger_response`: held for `FINGER_PROBE_STEPS`
/// each, in turn, from reset 0 of PickAndPlace (fingers closed, no cube
/// between them). The same as `fetch_resets.py`'s `finger_response`.
pub const FINGER_PROBE_ACTIONS: [f32; 4] = [1.0, -1.0, 0.1, -0.1];
pub const FINGER_PROBE_STEPS: usize = 5;

/// How the fingers answer the gripper action, step by step.
#[derive(Debug, Clone, Serialize)]
pub struct FingerResponse {
    pub actions: Vec<f32>,
    /// The two fingers' openings summed, after each step.
    pub opening_sum: Vec<f64>,
}

pub fn finger_response() -> FingerResponse {
    let mut env = Fetch::new(Task::PickAndPlace);
    env.reset(0);
    let actions: Vec<f32> = FINGER_PROBE_ACTIONS
        .iter()
        .flat_map(|&g| [g; FINGER_PROBE_STEPS])
        .collect();
    let opening_sum = actions
        .iter()
        .map(|&g| {
            env.step(&[0.0, 0.0, 0.0, g]);
            env.finger_openings().iter().map(|&o| o as f64).sum()
        })
        .collect();
    FingerResponse {
        actions,
        opening_sum,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arm::{CUBE_HALF, GRIP_MIN_Z, MIN_OBJECT_GRIP_DISTANCE, PUCK_HALF_HEIGHT};

    const N: usize = 2000;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    /// Fetch's ranges: a uniform draw of half-width `r` around `centre` spans
    /// nearly all of it over 2,000 resets and never leaves it.
    fn spans(s: &Spread, axis: usize, centre: f64, r: f64) -> bool {
        s.min[axis] >= centre - r - 1e-5
            && s.max[axis] <= centre + r + 1e-5
            && s.min[axis] < centre - 0.95 * r
            && s.max[axis] > centre + 0.95 * r
            && close(s.mean[axis], centre, 0.15 * r)
    }

    #[test]
    fn start_poses_follow_fetchs_gripper_extra_height() {
        for (task, above) in [
            (Task::Reach, 0.1347),
            (Task::PickAndPlace, 0.1347),
            (Task::Push, (GRIP_MIN_Z - TABLE_TOP) as f64),
            (Task::Slide, (GRIP_MIN_Z - TABLE_TOP) as f64),
        ] {
            let s = reset_stats(task, 20);
            assert!(
                close(s.grip_above_table[2], above, 0.004),
                "{task:?}: grip starts {} above the table, Fetch's {above}",
                s.grip_above_table[2]
            );
            assert!(close(s.grip_above_table[0], 0.55, 0.004), "{task:?} {s:?}");
            assert!(close(s.grip_above_table[1], 0.0, 0.004), "{task:?} {s:?}");
        }
    }

    #[test]
    fn goals_and_objects_span_fetchs_ranges() {
        let reach = reset_stats(Task::Reach, N);
        for axis in 0..3 {
            assert!(spans(&reach.goal_minus_grip, axis, 0.0, 0.15), "{reach:?}");
        }
        for task in [Task::Push, Task::PickAndPlace] {
            let s = reset_stats(task, N);
            let obj = s.object_minus_grip.as_ref().unwrap();
            for axis in 0..2 {
                assert!(spans(obj, axis, 0.0, 0.15), "{task:?} object {obj:?}");
                assert!(spans(&s.goal_minus_grip, axis, 0.0, 0.15), "{task:?} {s:?}");
            }
            assert!(close(s.goal_z_above_table.0, CUBE_HALF as f64, 1e-5));
        }
        let push = reset_stats(Task::Push, N);
        assert_eq!(push.goals_in_the_air, 0.0);
        assert!(close(push.goal_z_above_table.1, CUBE_HALF as f64, 1e-5));
        // Half of PickAndPlace's goals are lifted, by up to 0.45 m.
        let pnp = reset_stats(Task::PickAndPlace, N);
        assert!(close(pnp.goals_in_the_air, 0.5, 0.04), "{pnp:?}");
        assert!(pnp.goal_z_above_table.1 > CUBE_HALF as f64 + 0.43);
        assert!(pnp.goal_z_above_table.1 <= CUBE_HALF as f64 + 0.45);
        // Slide: puck within 0.1, goal 0.4 ahead within 0.3.
        let slide = reset_stats(Task::Slide, N);
        let obj = slide.object_minus_grip.as_ref().unwrap();
        for axis in 0..2 {
            assert!(obj.min[axis] >= -0.1 - 1e-5 && obj.max[axis] <= 0.1 + 1e-5);
        }
        assert!(spans(&slide.goal_minus_grip, 0, 0.4, 0.3), "{slide:?}");
        assert!(spans(&slide.goal_minus_grip, 1, 0.0, 0.3), "{slide:?}");
        assert!(close(
            slide.goal_z_above_table.0,
            PUCK_HALF_HEIGHT as f64,
            1e-5
        ));
    }

    #[test]
    fn every_object_starts_at_least_a_tenth_of_a_metre_from_the_gripper() {
        for task in [Task::Push, Task::Slide, Task::PickAndPlace] {
            let s = reset_stats(task, N);
            let d = s.min_object_grip_xy.unwrap();
            assert!(
                d >= MIN_OBJECT_GRIP_DISTANCE as f64 - 1e-4,
                "{task:?}: object {d} m from the gripper"
            );
            assert!(d < MIN_OBJECT_GRIP_DISTANCE as f64 + 0.01, "{task:?}: {d}");
        }
    }

    #[test]
    fn observation_entries_mean_what_fetchs_mean() {
        use rand::{Rng, SeedableRng, rngs::SmallRng};
        let mut rng = SmallRng::seed_from_u64(4);
        let dt = super::super::CONTROL_DT;
        for task in [Task::Push, Task::PickAndPlace, Task::Slide, Task::Reach] {
            let mut env = Fetch::new(task);
            env.reset(9);
            let mut prev = env.obs().clone();
            for _ in 0..30 {
                let a: [f32; 4] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
                env.step(&a);
                let obs = env.obs().clone();
                let o = &obs.observation;
                let p = &prev.observation;
                let grip = &o[0..3];
                let near = |x: f32, y: f32, tol: f32| (x - y).abs() <= tol;
                if task.has_object() {
                    for i in 0..3 {
                        // object_rel_pos = object_pos - grip_pos.
                        assert!(near(o[6 + i], o[3 + i] - grip[i], 1e-6));
                        // Velocities are per env step (scaled by dt): a step's
                        // displacement, the object's relative to the gripper's.
                        assert!(near(o[20 + i], grip[i] - p[i], 1e-5), "{task:?} grip_velp");
                        assert!(near(obs.achieved_goal[i], o[3 + i], 0.0));
                    }
                    // gripper_state: the fingers' openings, within their range.
                    assert!(o[9..11].iter().all(|&f| (-0.002..=0.052).contains(&f)));
                    // object_velp + grip_velp is the object's own velocity x dt,
                    // about its displacement over the step.
                    let (_, v) = env.object_motion();
                    for i in 0..3 {
                        assert!(near(o[14 + i] + o[20 + i], v[i] * dt, 1e-5));
                    }
                } else {
                    for i in 0..3 {
                        assert!(near(o[5 + i], grip[i] - p[i], 1e-5), "Reach grip_velp");
                        assert!(near(obs.achieved_goal[i], grip[i], 0.0));
                    }
                }
                assert_eq!(obs.desired_goal, prev.desired_goal, "the goal stays");
                prev = obs;
            }
        }
    }

    /// Against Fetch's (`FETCH_FINGER_RESPONSE`): open in one or two steps,
    /// shut in two or three, a tenth of the action as fast.
    #[test]
    fn the_fingers_open_and_close_as_fast_as_fetchs() {
        let r = finger_response();
        let fetch = crate::arm::fingers::FETCH_FINGER_RESPONSE;
        for (k, (&ours, theirs)) in r.opening_sum.iter().zip(fetch).enumerate() {
            assert!(
                (ours - theirs).abs() < 0.02,
                "step {k} (action {}): {ours:.4} against Fetch's {theirs}",
                r.actions[k]
            );
        }
        // One closing step from open leaves room for the cube, two do not.
        let cube = 2.0 * CUBE_HALF as f64;
        assert!(
            r.opening_sum[5] > cube && r.opening_sum[6] < cube,
            "{:?}",
            r.opening_sum
        );
    }

    #[test]
    fn the_gripper_action_moves_the_fingers_from_where_they_are() {
        let mut env = Fetch::new(Task::PickAndPlace);
        env.reset(3);
        assert!(
            env.finger_openings().iter().all(|f| f.abs() < 0.003),
            "start closed"
        );
        for _ in 0..3 {
            env.step(&[0.0, 0.0, 0.0, 1.0]);
        }
        let open = env.finger_openings();
        assert!(open.iter().all(|&f| f > 0.045), "fully open {open:?}");
        // A small action moves them a little from there, not to an absolute opening.
        for _ in 0..3 {
            env.step(&[0.0, 0.0, 0.0, -0.01]);
        }
        let after = env.finger_openings();
        for k in 0..2 {
            assert!(
                after[k] < open[k] - 0.01 && after[k] > open[k] - 0.045,
                "{open:?} -> {after:?}"
            );
        }
    }

    #[test]
    fn every_object_and_goal_lies_within_the_arms_reach() {
        use crate::arm::reach;
        use nalgebra::Vector3;
        for task in [Task::Reach, Task::Push, Task::Slide, Task::PickAndPlace] {
            let mut env = Fetch::new(task);
            for seed in 0..N as u64 {
                let obs = env.reset(seed).clone();
                let o = &obs.observation;
                let goal = Vector3::new(
                    obs.desired_goal[0],
                    obs.desired_goal[1],
                    obs.desired_goal[2],
                );
                // Slide's goals lie ahead, where the puck slides and the hand need not go.
                if task != Task::Slide {
                    let mut g = goal;
                    g.z = g.z.max(GRIP_MIN_Z);
                    // Reached within the 5 cm of success.
                    assert!((reach(g) - goal).norm() < 0.05, "{task:?} goal {goal:?}");
                }
                if task.has_object() {
                    let obj = Vector3::new(o[3], o[4], o[5].max(GRIP_MIN_Z));
                    assert!((reach(obj) - obj).norm() < 1e-6, "{task:?} object {obj:?}");
                }
            }
        }
    }

    #[test]
    fn the_gripper_moves_a_step_as_far_as_fetchs() {
        // Fetch's gripper under a held action, steps 2 to 10 (its first is
        // shorter, from rest): 3.2-3.4 cm a step along +z and -y at full
        // action, 1.5-1.65 cm along +x at half (FetchPush-v4, reset seed 0).
        let per_step = |a: [f32; 4], axis: usize| {
            let mut env = Fetch::new(Task::Push);
            env.reset(0);
            let mut at = env.grip()[axis];
            let mut steps = Vec::new();
            for _ in 0..10 {
                env.step(&a);
                steps.push((env.grip()[axis] - at).abs());
                at = env.grip()[axis];
            }
            steps
        };
        for (a, axis, lo, hi) in [
            ([0.0, 0.0, 1.0, 0.0], 2, 0.031, 0.035),
            ([0.0, -1.0, 0.0, 0.0], 1, 0.031, 0.035),
            ([0.5, 0.0, 0.0, 0.0], 0, 0.015, 0.0175),
        ] {
            let s = per_step(a, axis);
            assert!(
                s[1..].iter().all(|&d| (lo..=hi).contains(&d)),
                "{a:?}: {s:?}"
            );
        }
    }

    #[test]
    fn a_strike_sends_the_puck_off_as_fetchs_does() {
        // FetchSlide-v4 (`fetch_resets.py --strike`, `slide_strike_gaps`):
        // over start distances 0.07 - 0.13 m the puck leaves a strike at
        // 1.32 times the gripper's speed on average at full action, 1.41 at
        // half and 1.58 at a quarter.
        let probe = strike_gap_probe();
        for (a, lo, hi) in [(1.0, 1.24, 1.40), (0.5, 1.30, 1.50), (0.25, 1.40, 1.70)] {
            let ratios: Vec<f64> = probe
                .iter()
                .filter(|s| s.a == a)
                .map(|s| s.puck_peak_speed / s.grip_peak_speed)
                .collect();
            let mean = ratios.iter().sum::<f64>() / ratios.len() as f64;
            assert!(
                (lo..=hi).contains(&mean),
                "{a}: {mean:.2} from {ratios:.2?}"
            );
        }
        // Where it ends does not depend on how long the action is held.
        for (a, k_short, k_long) in [(1.0, 3, 12), (0.5, 6, 12), (0.25, 10, 12)] {
            let short = strike(a, k_short, 0.0);
            let long = strike(a, k_long, 0.0);
            assert!((short.dx - long.dx).abs() < 0.01, "{short:?} {long:?}");
            assert!(short.dy_out.abs() < 0.02, "{short:?}");
        }
        assert!(strike(1.0, 3, 0.0).dx > 0.45);
    }

    #[test]
    fn the_gripper_goes_as_far_as_the_arm_reaches_not_to_a_box() {
        // Fetch has no workspace box. The one this arm once had stopped the
        // gripper 0.45 m to the side of its start and 0.3 m above it.
        let far = |dir: [f32; 3]| {
            let mut env = Fetch::new(Task::Reach);
            env.reset(0);
            let g0 = env.grip();
            for _ in 0..30 {
                env.step(&[dir[0], dir[1], dir[2], 0.0]);
            }
            let g = env.grip();
            (0..3).map(|i| (g[i] - g0[i]) * dir[i]).sum::<f32>()
        };
        let (side, up, ahead, back) = (
            far([0.0, 1.0, 0.0]),
            far([0.0, 0.0, 1.0]),
            far([1.0, 0.0, 0.0]),
            far([-1.0, 0.0, 0.0]),
        );
        eprintln!(
            "from the start: {side:.3} m sideways, {up:.3} m up, {ahead:.3} m ahead, {back:.3} m back"
        );
        assert!(side > 0.6 && up > 0.5 && ahead > 0.3, "{side} {up} {ahead}");
        // Towards the arm's base it stops 0.3 m back (the arm works in front of itself).
        assert!((back - 0.3).abs() < 0.01, "{back}");
    }

    /// A cube on the fingers' centre plane is taken from anywhere along the
    /// pads, and one up to 2 cm off it either way from within 2 cm along
    /// them, from up to 3 cm above its centre, as Fetch's fingers take it
    /// (`grasp_basin` in `fetch_grasp.json`). With rapier's default 2 cm
    /// contact prediction a pad passing 2 – 5 mm beside the cube's edge
    /// caught on it, and most grasps 2 cm off the centre plane failed.
    #[test]
    fn grasps_near_the_centre_lift_the_cube() {
        let basin = grasp_basin();
        let near: Vec<&Grasp> = basin
            .runs
            .iter()
            .filter(|g| g.dy == 0.0 || (g.dx.abs() <= 0.02 && g.dy.abs() <= 0.02))
            .collect();
        assert_eq!(near.len(), GRASP_HEIGHTS.len() * (7 + 5 * 4));
        for g in near {
            assert!(g.lifted_m >= GRASP_LIFTED, "{g:?}");
        }
    }
}
