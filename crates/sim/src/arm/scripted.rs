//! Scripted controllers that read only the observation and the goal. They
//! prove each task solvable and its success measure right, and they drive
//! the physics tests and the picture command.

use super::{CUBE_HALF, Fetch, GRIP_STEP, PAD_HALF, PUCK_RADIUS, TABLE_TOP, Task};
use crate::{GoalEnv, Obs};

/// Step towards `target`, as far as one action (`GRIP_STEP`) allows.
fn towards(from: [f32; 3], to: [f32; 3], gain: f32) -> [f32; 3] {
    std::array::from_fn(|i| ((to[i] - from[i]) / GRIP_STEP * gain).clamp(-1.0, 1.0))
}

/// Moves the gripper towards `target` for `steps` steps, the fingers'
/// action `fingers` throughout: the moves of the scripted grasps and
/// strikes that probe the physics.
pub(super) fn walk(env: &mut Fetch, target: [f32; 3], fingers: f32, steps: usize) {
    for _ in 0..steps {
        let [x, y, z] = towards(env.grip(), target, 1.0);
        env.step(&[x, y, z, fingers]);
    }
}

fn xy_dist(a: [f32; 3], b: [f32; 3]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// Distance in the table plane from `p` to the segment `a`–`b`.
fn xy_segment_dist(p: [f32; 3], a: [f32; 3], b: [f32; 3]) -> f32 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len2 = (dx * dx + dy * dy).max(1e-12);
    let t = (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / len2).clamp(0.0, 1.0);
    xy_dist(p, [a[0] + t * dx, a[1] + t * dy, 0.0])
}

fn dist(a: [f32; 3], b: [f32; 3]) -> f32 {
    (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f32>().sqrt()
}

/// Unit vector in the table plane from `a` to `b`.
fn heading(a: [f32; 3], b: [f32; 3]) -> [f32; 2] {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let n = (dx * dx + dy * dy).sqrt().max(1e-6);
    [dx / n, dy / n]
}

#[derive(Debug, Clone, Default)]
pub struct Scripted {
    /// Slide: the strike is under way, the fingers moving at this speed (m/s).
    strike: Option<f32>,
    struck: bool,
}

impl Scripted {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn act(&mut self, task: Task, obs: &Obs) -> [f32; 4] {
        let o = &obs.observation;
        let grip = [o[0], o[1], o[2]];
        let goal = [
            obs.desired_goal[0],
            obs.desired_goal[1],
            obs.desired_goal[2],
        ];
        match task {
            Task::Reach => {
                let m = towards(grip, goal, 1.0);
                [m[0], m[1], m[2], -1.0]
            }
            Task::PickAndPlace => pick_and_place(grip, [o[3], o[4], o[5]], [o[9], o[10]], goal),
            Task::Push => push(grip, [o[3], o[4], o[5]], goal),
            Task::Slide => {
                // Object velocity: (relative velocity + gripper velocity), both scaled by the control period.
                let v: [f32; 3] =
                    std::array::from_fn(|i| (o[14 + i] + o[20 + i]) / super::CONTROL_DT);
                self.slide(grip, [o[3], o[4], o[5]], v, goal)
            }
        }
    }

    fn slide(
        &mut self,
        grip: [f32; 3],
        puck: [f32; 3],
        puck_vel: [f32; 3],
        goal: [f32; 3],
    ) -> [f32; 4] {
        if self.struck {
            // Stand still, then rise clear of the sliding puck.
            let m = towards(grip, [grip[0], grip[1], TABLE_TOP + 0.15], 0.5);
            return [0.0, 0.0, m[2], -1.0];
        }
        let dir = heading(puck, goal);
        let left = xy_dist(puck, goal);
        if let Some(speed) = self.strike {
            // Carry the puck, speeding up, until what it would slide on its
            // own covers what is left; then let go.
            let v = puck_vel[0] * dir[0] + puck_vel[1] * dir[1];
            // The speed from which the puck slides exactly what is left.
            let wanted = (2.0 * SLIDE_DECEL * left).sqrt();
            if v > 0.0 && v >= 0.98 * wanted {
                self.struck = true;
                return [0.0, 0.0, 0.0, -1.0];
            }
            // Up to as fast as the gripper goes, 0.1 m/s faster a step: the
            // puck bounces off each touch (more the slower the touch), and
            // faster steps overshoot the goal (0.2 solved 0.90 of the
            // seeded episodes in the test, this 1.00).
            let speed = (speed + 0.1).min(wanted).min(GRIP_STEP / super::CONTROL_DT);
            self.strike = Some(speed);
            let step = speed * super::CONTROL_DT / GRIP_STEP;
            return [dir[0] * step, dir[1] * step, 0.0, -1.0];
        }
        // Closed pads form a square block; touch the puck with the block's
        // point that makes the contact normal run along `dir` (its corner,
        // or a face when `dir` is along an axis).
        let half = [PAD_HALF[0], 2.0 * PAD_HALF[1]];
        let corner = [
            dir[0].signum() * half[0] * (dir[0].abs() > 1e-3) as u8 as f32,
            dir[1].signum() * half[1] * (dir[1].abs() > 1e-3) as u8 as f32,
        ];
        let touch = [
            puck[0] - dir[0] * (PUCK_RADIUS + 0.002) - corner[0],
            puck[1] - dir[1] * (PUCK_RADIUS + 0.002) - corner[1],
            TABLE_TOP + 0.03,
        ];
        let clear = [touch[0] - dir[0] * 0.03, touch[1] - dir[1] * 0.03, touch[2]];
        let high = TABLE_TOP + 0.1;
        let target = if xy_dist(grip, clear) > 0.012 && xy_dist(grip, touch) > 0.012 {
            if grip[2] < high - 0.02 {
                [grip[0], grip[1], high]
            } else {
                [clear[0], clear[1], high]
            }
        } else if grip[2] > clear[2] + 0.005 {
            clear
        } else if xy_dist(grip, touch) > 0.004 {
            touch
        } else {
            self.strike = Some(0.0);
            return self.slide(grip, puck, puck_vel, goal);
        };
        let m = towards(grip, target, 0.8);
        [m[0], m[1], m[2], -1.0]
    }
}

/// How fast a free puck slows on the Slide table, m/s^2: Coulomb friction
/// 0.1 times g (`sim fidelity` measures it; MuJoCo Fetch's puck slows the same).
const SLIDE_DECEL: f32 = 0.981;

fn pick_and_place(grip: [f32; 3], obj: [f32; 3], fingers: [f32; 2], goal: [f32; 3]) -> [f32; 4] {
    let held = dist(grip, obj) < 0.03 && fingers[0] + fingers[1] < 2.0 * CUBE_HALF + 0.01;
    if held {
        let m = towards(grip, goal, 1.0);
        return [m[0], m[1], m[2], -1.0];
    }
    let above = [obj[0], obj[1], obj[2] + 0.07];
    if xy_dist(grip, obj) > 0.012 {
        // Over the cube first, fingers open, from above.
        let z = if xy_dist(grip, obj) > 0.03 {
            above[2].max(grip[2].min(above[2] + 0.05))
        } else {
            grip[2]
        };
        let m = towards(grip, [obj[0], obj[1], z], 1.0);
        return [m[0], m[1], m[2], 1.0];
    }
    if grip[2] - obj[2] > 0.008 {
        let open = fingers[0] + fingers[1] > 2.0 * CUBE_HALF + 0.02;
        let m = towards(grip, obj, 1.0);
        return [m[0], m[1], if open { m[2] } else { 0.0 }, 1.0];
    }
    let m = towards(grip, obj, 1.0);
    [m[0], m[1], m[2], -1.0]
}

fn push(grip: [f32; 3], obj: [f32; 3], goal: [f32; 3]) -> [f32; 4] {
    let left = xy_dist(obj, goal);
    if left < 0.015 {
        return [0.0, 0.0, 0.0, -1.0];
    }
    let dir = heading(obj, goal);
    // Clear of the cube along `dir`: the cube's and the closed pads'
    // (square) footprints both reach further along a diagonal.
    let reach = dir[0].abs() + dir[1].abs();
    let back = (CUBE_HALF + PAD_HALF[0]) * reach + 0.012;
    let behind = [
        obj[0] - dir[0] * back,
        obj[1] - dir[1] * back,
        TABLE_TOP + CUBE_HALF,
    ];
    let high = TABLE_TOP + 2.0 * CUBE_HALF + 0.08;
    // Low already with nothing in the way (Push starts with the pads on
    // the table): straight there.
    let clear = xy_segment_dist(obj, grip, behind) > CUBE_HALF * 1.5 + PAD_HALF[0] + 0.015;
    let target = if xy_dist(grip, behind) > 0.02 {
        if clear && grip[2] < behind[2] + 0.03 {
            behind
        } else if grip[2] < high - 0.02 {
            // Up first, clear of the cube, then across.
            [grip[0], grip[1], high]
        } else {
            [behind[0], behind[1], high]
        }
    } else if grip[2] > behind[2] + 0.01 {
        behind
    } else {
        // Slower near the goal: a pushed cube slides on.
        let step = (0.3 * left + 0.005).min(0.03);
        [
            behind[0] + dir[0] * step,
            behind[1] + dir[1] * step,
            behind[2],
        ]
    };
    let m = towards(grip, target, 1.0);
    [m[0], m[1], m[2], -1.0]
}
