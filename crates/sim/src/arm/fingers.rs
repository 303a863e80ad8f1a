//! Where Fetch's fingers would be: the free PickAndPlace fingers follow
//! this model of Fetch's finger actuators, so that they open and close as
//! fast as Fetch's.
//!
//! Each Fetch finger is a slide joint (0 – 0.05 m, damping 1,000, armature
//! 100) driven by a position servo of gain 30,000 whose target is the
//! finger's position now plus the gripper action, clipped to 0 – 0.2 m:
//! four times the joint's range, so an opening action drives the finger
//! into its stop harder than a closing one drives it shut. A finger opens
//! fully in one or two steps and takes two or three to close (from open,
//! one full closing step leaves the pair 8 cm apart, room for the 5 cm
//! cube), where our motor alone closed in one. Our rapier finger is light
//! and its motor capped at 20 N; its target is moved along this model's
//! trajectory substep by substep.

use super::{FINGER_MAX_FORCE, FINGER_STIFFNESS, MAX_OPEN};

const KP: f32 = 30_000.0;
const DAMPING: f32 = 1_000.0;
const ARMATURE: f32 = 100.0;
/// Fetch's finger actuators' control range (its joints' is 0 – `MAX_OPEN`).
const CTRL_MAX: f32 = 0.2;
/// MuJoCo's timestep in Fetch: the model is integrated no coarser.
const MAX_DT: f32 = 0.002;
/// How far below a blocked finger the model is held: the gap at which our
/// finger motor squeezes with its full force (5 mm).
pub const SQUEEZE_LEAD: f32 = FINGER_MAX_FORCE / FINGER_STIFFNESS;

/// Fetch's two fingers summed after each step of `sim fidelity`'s
/// `finger_response` actions (`fetch_resets.py`'s, FetchPickAndPlace-v4,
/// reset 0; `finger_response` in `fetch_grasp.json`).
#[cfg(test)]
pub const FETCH_FINGER_RESPONSE: [f64; 20] = [
    0.0814, 0.1031, 0.1003, 0.1001, 0.1001, 0.0797, 0.0366, -0.0027, 0.0007, 0.0031, 0.045, 0.1071,
    0.1006, 0.1001, 0.1001, 0.0797, 0.0366, -0.0027, 0.0007, 0.0031,
];

/// The two model fingers: openings (inner face from the centre plane) and
/// their speeds.
#[derive(Debug, Clone, Copy, Default)]
pub struct FingerModel {
    pub pos: [f32; 2],
    pub vel: [f32; 2],
}

impl FingerModel {
    /// At rest at `pos`.
    pub fn at(pos: [f32; 2]) -> Self {
        FingerModel { pos, vel: [0.0; 2] }
    }

    /// Fetch's targets for gripper action `a` from the fingers' real
    /// openings, and the model brought to them: a finger held back by what
    /// it presses on (more than a millimetre behind the model) stands
    /// still there, the model `SQUEEZE_LEAD` inside it, so the squeeze goes
    /// on without a break; one that followed keeps the model's speed.
    pub fn command(&mut self, openings: [f32; 2], a: f32) -> [f32; 2] {
        for (k, &o) in openings.iter().enumerate() {
            if o - self.pos[k] > 0.001 {
                self.pos[k] = (o - SQUEEZE_LEAD).max(0.0);
                self.vel[k] = 0.0;
            }
        }
        openings.map(|o| (o + a).clamp(0.0, CTRL_MAX))
    }

    /// Moves the model `dt` seconds towards `ctrl` (MuJoCo's Euler: the
    /// damping implicit), the joint's stops included.
    pub fn advance(&mut self, ctrl: [f32; 2], dt: f32) {
        let n = (dt / MAX_DT).ceil().max(1.0);
        let h = dt / n;
        for _ in 0..n as usize {
            for (k, &c) in ctrl.iter().enumerate() {
                let (x, v) = (&mut self.pos[k], &mut self.vel[k]);
                *v = (*v + h * KP * (c - *x) / ARMATURE) / (1.0 + h * DAMPING / ARMATURE);
                *x += h * *v;
                if *x <= 0.0 {
                    (*x, *v) = (0.0, v.max(0.0));
                } else if *x >= MAX_OPEN {
                    (*x, *v) = (MAX_OPEN, v.min(0.0));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arm::CONTROL_DT;

    /// The model alone, free, each step's action from its own opening.
    fn run(actions: &[f32]) -> Vec<f32> {
        let mut m = FingerModel::at([0.0; 2]);
        actions
            .iter()
            .map(|&a| {
                let c = m.command(m.pos, a);
                m.advance(c, CONTROL_DT);
                m.pos[0] + m.pos[1]
            })
            .collect()
    }

    /// Fetch's own response (`FETCH_FINGER_RESPONSE`): open fully, shut, a
    /// tenth of the action each way.
    #[test]
    fn the_model_opens_and_closes_as_fetchs_fingers() {
        use crate::arm::fidelity::{FINGER_PROBE_ACTIONS, FINGER_PROBE_STEPS};
        let actions: Vec<f32> = FINGER_PROBE_ACTIONS
            .iter()
            .flat_map(|&g| [g; FINGER_PROBE_STEPS])
            .collect();
        for (k, (ours, theirs)) in run(&actions)
            .into_iter()
            .zip(FETCH_FINGER_RESPONSE)
            .enumerate()
        {
            assert!(
                (ours as f64 - theirs).abs() < 0.008,
                "step {k}: {ours} against {theirs}"
            );
        }
    }

    /// A small action moves them a little a step, as Fetch's (0.0081,
    /// 0.027, 0.0515, 0.0789 after 1 – 4 steps of +0.02).
    #[test]
    fn a_small_action_moves_the_model_a_little() {
        let s = run(&[0.02; 4]);
        for (ours, theirs) in s.into_iter().zip([0.0081, 0.027, 0.0515, 0.0789]) {
            assert!((ours - theirs).abs() < 0.004, "{ours} against {theirs}");
        }
    }

    /// A finger stopped by the cube holds the model just inside it, at
    /// rest, and a closing action keeps it there.
    #[test]
    fn a_blocked_finger_keeps_the_model_squeezing() {
        let mut m = FingerModel::at([0.0; 2]);
        let c = m.command([0.025; 2], -1.0);
        assert_eq!(c, [0.0; 2]);
        assert!((m.pos[0] - (0.025 - SQUEEZE_LEAD)).abs() < 1e-6);
        m.advance(c, CONTROL_DT);
        assert!(m.pos[0] < 0.025 - SQUEEZE_LEAD, "{:?}", m.pos);
    }
}
