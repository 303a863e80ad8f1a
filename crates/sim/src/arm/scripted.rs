//! Scripted controllers that read only the observation and the goal. They
//! prove each task solvable and its success measure right, and they drive
//! the physics tests and the picture command.

use super::{CUBE_HALF, PAD_HALF, PUCK_RADIUS, TABLE_TOP, Task};
use crate::Obs;

/// Step towards `target`, as far as one action (5 cm) allows.
fn towards(from: [f32; 3], to: [f32; 3], gain: f32) -> [f32; 3] {
    std::array::from_fn(|i| ((to[i] - from[i]) / 0.05 * gain).clamp(-1.0, 1.0))
}

fn xy_dist(a: [f32; 3], b: [f32; 3]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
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
    /// Slide: the strike has started from this point, at this speed.
    strike: Option<([f32; 3], f32)>,
    struck: bool,
}

impl Scripted {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn act(&mut self, task: Task, obs: &Obs) -> [f32; 4] {
        let o = &obs.observation;
        let grip = [o[0], o[1], o[2]];
        let goal = [obs.desired_goal[0], obs.desired_goal[1], obs.desired_goal[2]];
        match task {
            Task::Reach => {
                let m = towards(grip, goal, 1.0);
                [m[0], m[1], m[2], -1.0]
            }
            Task::PickAndPlace => pick_and_place(grip, [o[3], o[4], o[5]], [o[9], o[10]], goal),
            Task::Push => push(grip, [o[3], o[4], o[5]], goal),
            Task::Slide => self.slide(grip, [o[3], o[4], o[5]], goal),
        }
    }

    fn slide(&mut self, grip: [f32; 3], puck: [f32; 3], goal: [f32; 3]) -> [f32; 4] {
        if self.struck {
            // Stay clear of the sliding puck.
            let m = towards(grip, [grip[0], grip[1], TABLE_TOP + 0.15], 1.0);
            return [0.0, 0.0, m[2], -1.0];
        }
        if let Some((start, speed)) = self.strike {
            let dir = heading(start, goal);
            let travelled = xy_dist(grip, start);
            if travelled > 0.09 {
                self.struck = true;
                return [0.0, 0.0, 0.0, -1.0];
            }
            let step = speed * super::CONTROL_DT / 0.05;
            return [dir[0] * step, dir[1] * step, 0.0, -1.0];
        }
        let dir = heading(puck, goal);
        let back = PUCK_RADIUS + PAD_HALF[0] + 0.035;
        let behind = [puck[0] - dir[0] * back, puck[1] - dir[1] * back, TABLE_TOP + 0.03];
        let low = behind[2];
        let high = TABLE_TOP + 0.09;
        if xy_dist(grip, behind) > 0.01 {
            let z = if grip[2] < high - 0.01 && xy_dist(grip, behind) > 0.02 { high } else { grip[2].max(low) };
            let m = towards(grip, [behind[0], behind[1], z.max(high * (grip[2] < high - 0.01) as u8 as f32)], 1.0);
            return [m[0], m[1], m[2], -1.0];
        }
        if grip[2] > low + 0.005 {
            let m = towards(grip, behind, 1.0);
            return [m[0], m[1], m[2], -1.0];
        }
        // v^2 = 2 mu g d, with mu the table-puck friction and d the distance to the goal.
        let d = xy_dist(puck, goal);
        let speed = (2.0 * 0.08 * 9.81 * d).sqrt() * 1.08;
        self.strike = Some((grip, speed.min(1.25)));
        [0.0, 0.0, 0.0, -1.0]
    }
}

fn pick_and_place(grip: [f32; 3], obj: [f32; 3], fingers: [f32; 2], goal: [f32; 3]) -> [f32; 4] {
    let held = dist(grip, obj) < 0.02 && fingers[0] + fingers[1] < 2.0 * CUBE_HALF + 0.01;
    if held {
        let m = towards(grip, goal, 1.0);
        return [m[0], m[1], m[2], -1.0];
    }
    let above = [obj[0], obj[1], obj[2] + 0.07];
    if xy_dist(grip, obj) > 0.012 {
        // Over the cube first, fingers open, from above.
        let z = if xy_dist(grip, obj) > 0.03 { above[2].max(grip[2].min(above[2] + 0.05)) } else { grip[2] };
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
    let back = CUBE_HALF + PAD_HALF[0] + 0.012;
    let behind = [obj[0] - dir[0] * back, obj[1] - dir[1] * back, TABLE_TOP + CUBE_HALF];
    let high = TABLE_TOP + 2.0 * CUBE_HALF + 0.08;
    let target = if xy_dist(grip, behind) > 0.02 {
        if grip[2] < high - 0.02 {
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
        [behind[0] + dir[0] * step, behind[1] + dir[1] * step, behind[2]]
    };
    let m = towards(grip, target, 1.0);
    [m[0], m[1], m[2], -1.0]
}
