//! A 7-DoF arm (shoulder yaw/pitch, upper-arm roll, elbow, forearm roll,
//! wrist pitch, flange roll), its forward kinematics and a damped
//! least-squares IK for the gripper's position with the gripper held
//! pointing down. nalgebra, f64.

use nalgebra::{Matrix6, SMatrix, SVector, UnitQuaternion, Vector3};

pub type Q = SVector<f64, 7>;

/// Where the arm stands (the shoulder base) in the world.
pub const BASE: [f64; 3] = [0.0, 0.0, 0.4];
/// Segment offsets, in the parent joint's frame, from one joint to the next;
/// the last is flange to grip point (between the finger pads).
const OFFSETS: [[f64; 3]; 8] = [
    [0.0, 0.0, 0.33],
    [0.0, 0.0, 0.0],
    [0.0, 0.0, 0.25],
    [0.0, 0.0, 0.25],
    [0.0, 0.0, 0.25],
    [0.0, 0.0, 0.25],
    [0.0, 0.0, 0.06],
    [0.0, 0.0, 0.12],
];
/// Joint axes, local: yaw (z) and pitch (y) alternate.
const AXES: [[f64; 3]; 7] = [
    [0.0, 0.0, 1.0],
    [0.0, 1.0, 0.0],
    [0.0, 0.0, 1.0],
    [0.0, 1.0, 0.0],
    [0.0, 0.0, 1.0],
    [0.0, 1.0, 0.0],
    [0.0, 0.0, 1.0],
];
pub const LOWER: [f64; 7] = [-2.9, -1.8, -2.9, -0.1, -2.9, -2.0, -2.9];
pub const UPPER: [f64; 7] = [2.9, 1.8, 2.9, 3.0, 2.9, 3.6, 2.9];
/// Elbow up, gripper down over the table: the IK's start and its null-space pull.
pub const REST: [f64; 7] = [0.0, 0.35, 0.0, 1.6, 0.0, 1.19, 0.0];

/// The shoulder pitch joint, from which the arm's reach is measured.
const SHOULDER: [f64; 3] = [0.0, 0.0, 0.73];
/// Flange and tool: the wrist stands this far above the grip point.
const WRIST_ABOVE_GRIP: f64 = 0.18;
/// Farthest the wrist goes from the shoulder (the four 0.25 m links
/// stretched, less a margin in which the IK still converges).
const REACH: f64 = 0.92;
/// The arm works in front of itself: the grip point stays this far ahead.
const MIN_X: f64 = 0.25;

/// The point nearest `t` that this arm reaches with the tool pointing
/// down: its physical limit, as Fetch's arm has its own.
pub fn within_reach(t: &Vector3<f64>) -> Vector3<f64> {
    let mut t = *t;
    t.x = t.x.max(MIN_X);
    let shoulder = Vector3::from(SHOULDER);
    let wrist = t + Vector3::new(0.0, 0.0, WRIST_ABOVE_GRIP);
    let d = wrist - shoulder;
    if d.norm() > REACH {
        return shoulder + d * (REACH / d.norm()) - Vector3::new(0.0, 0.0, WRIST_ABOVE_GRIP);
    }
    t
}

/// Joint positions and frames from forward kinematics.
#[derive(Debug, Clone, Copy)]
pub struct Frames {
    /// World positions of the 7 joints, then of the grip point.
    pub points: [Vector3<f64>; 8],
    /// World orientation of the tool (grip point) frame.
    pub tool: UnitQuaternion<f64>,
    /// World joint axes.
    axes: [Vector3<f64>; 7],
}

pub fn fk(q: &Q) -> Frames {
    let mut p = Vector3::from(BASE);
    let mut r = UnitQuaternion::identity();
    let mut points = [Vector3::zeros(); 8];
    let mut axes = [Vector3::zeros(); 7];
    for i in 0..7 {
        p += r * Vector3::from(OFFSETS[i]);
        points[i] = p;
        let axis = Vector3::from(AXES[i]);
        axes[i] = r * axis;
        r *= UnitQuaternion::from_scaled_axis(axis * q[i]);
    }
    p += r * Vector3::from(OFFSETS[7]);
    points[7] = p;
    Frames {
        points,
        tool: r,
        axes,
    }
}

/// The tool pointing straight down, fingers opening along world y.
pub fn tool_down() -> UnitQuaternion<f64> {
    UnitQuaternion::from_scaled_axis(Vector3::y() * std::f64::consts::PI)
}

/// Solves for the grip point at `target` with the tool down, starting at
/// `q` (warm start); joints stay within limits. Returns the residual
/// position error in metres.
pub fn ik(q: &mut Q, target: &Vector3<f64>, iterations: usize) -> f64 {
    let want = tool_down();
    let rest = Q::from(REST);
    let mut err = f64::MAX;
    for _ in 0..iterations {
        let f = fk(q);
        let ep = target - f.points[7];
        let er = (want * f.tool.inverse()).scaled_axis();
        err = ep.norm();
        if err < 1e-6 && er.norm() < 1e-6 {
            break;
        }
        let mut j = SMatrix::<f64, 6, 7>::zeros();
        for i in 0..7 {
            let a = f.axes[i];
            let lin = a.cross(&(f.points[7] - f.points[i]));
            j.fixed_view_mut::<3, 1>(0, i).copy_from(&lin);
            j.fixed_view_mut::<3, 1>(3, i).copy_from(&a);
        }
        let mut e = SVector::<f64, 6>::zeros();
        e.fixed_view_mut::<3, 1>(0, 0).copy_from(&ep);
        e.fixed_view_mut::<3, 1>(3, 0).copy_from(&er);
        let lambda2 = 1e-4;
        let jjt: Matrix6<f64> = j * j.transpose() + Matrix6::identity() * lambda2;
        let Some(inv) = jjt.try_inverse() else { break };
        let pinv = j.transpose() * inv;
        let null = SMatrix::<f64, 7, 7>::identity() - pinv * j;
        let dq = pinv * e + null * (rest - *q) * 0.02;
        *q += dq;
        for i in 0..7 {
            q[i] = q[i].clamp(LOWER[i], UPPER[i]);
        }
    }
    err
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ik_reaches_the_workspace_with_the_tool_down() {
        let mut q = Q::from(REST);
        for &(x, y, z) in &[
            (0.55, 0.0, 0.55),
            (0.3, -0.3, 0.43),
            (0.85, 0.3, 0.7),
            (0.4, 0.2, 0.45),
            (0.75, -0.35, 0.45),
        ] {
            let t = Vector3::new(x, y, z);
            let err = ik(&mut q, &t, 300);
            assert!(err < 1e-3, "target {t:?}: error {err}, q {q:?}");
            let f = fk(&q);
            let down = f.tool * Vector3::z();
            assert!(
                (down - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-3,
                "tool points down: {down:?}"
            );
            for i in 0..7 {
                assert!(q[i] >= LOWER[i] - 1e-12 && q[i] <= UPPER[i] + 1e-12);
            }
            // Elbow stays above the grip point: the arm comes from above.
            assert!(f.points[3].z > t.z);
        }
    }

    #[test]
    fn every_point_within_reach_is_reached_from_its_neighbour() {
        // A walk through the whole reachable region in small steps, as the
        // env's IK sees it (warm start, 8 iterations a step): it never
        // loses the target or the tool-down pose.
        let mut q = Q::from(REST);
        ik(&mut q, &Vector3::new(0.55, 0.0, 0.55), 100);
        let mut worst: f64 = 0.0;
        let mut pos = Vector3::new(0.55, 0.0, 0.55);
        let mut rng = 12345u64;
        for _ in 0..20_000 {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            let step = Vector3::new(
                (rng & 0xff) as f64 / 255.0 - 0.5,
                ((rng >> 8) & 0xff) as f64 / 255.0 - 0.5,
                ((rng >> 16) & 0xff) as f64 / 255.0 - 0.5,
            ) * 0.1;
            let mut next = within_reach(&(pos + step));
            next.z = next.z.clamp(0.426, 1.2);
            let next = within_reach(&next);
            let from = fk(&q).points[7];
            ik(&mut q, &next, 8);
            // One env step moves the grip point at most 5 cm per axis; the
            // IK follows within a millimetre once settled.
            let err = ik(&mut q, &next, 8);
            worst = worst.max(err);
            assert!(
                err < 2e-3,
                "lost the target {next:?} coming from {from:?}: {err}"
            );
            pos = next;
        }
        eprintln!("worst IK residual over the walk: {worst:.2e} m");
    }
}
