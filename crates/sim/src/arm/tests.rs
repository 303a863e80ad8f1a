//! Physics tests: what keeps the learning honest.

use super::scripted::{Scripted, walk};
use super::*;

fn run_scripted(task: Task, seed: u64) -> (bool, Fetch) {
    let mut env = Fetch::new(task);
    let mut obs = env.reset(seed).clone();
    let mut ctl = Scripted::new();
    let mut info = None;
    for _ in 0..MAX_STEPS {
        let a = ctl.act(task, &obs);
        info = Some(env.step(&a));
        obs = env.obs().clone();
    }
    (info.unwrap().is_success, env)
}

fn success_rate(task: Task, n: u64) -> f64 {
    (0..n).filter(|&s| run_scripted(task, 1000 + s).0).count() as f64 / n as f64
}

#[test]
fn scripted_controllers_solve_every_task() {
    let rates: Vec<(Task, f64, f64)> = [
        (Task::Reach, 0.95),
        (Task::Push, 0.95),
        (Task::PickAndPlace, 0.95),
        // The scripted strike solves 1.00 of these: hold it near there.
        (Task::Slide, 0.95),
    ]
    .into_iter()
    .map(|(task, need)| (task, success_rate(task, 100), need))
    .collect();
    eprintln!("scripted success over 100 seeded episodes: {rates:?}");
    for (task, rate, need) in rates {
        assert!(rate >= need, "{task:?}: scripted success {rate} < {need}");
    }
}

#[test]
#[ignore]
fn trace() {
    let task = Task::parse(&std::env::var("TASK").unwrap_or("push".into())).unwrap();
    let seed: u64 = std::env::var("SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1000);
    let mut env = Fetch::new(task);
    let mut obs = env.reset(seed).clone();
    let mut ctl = Scripted::new();
    for t in 0..MAX_STEPS {
        let a = ctl.act(task, &obs);
        let info = env.step(&a);
        obs = env.obs().clone();
        let o = &obs.observation;
        eprintln!(
            "{t:2} a=[{:+.2} {:+.2} {:+.2} {:+.2}] grip=[{:.3} {:.3} {:.3}] obj=[{:.3} {:.3} {:.3}] fingers=[{:.3} {:.3}] goal={:?} ok={}",
            a[0],
            a[1],
            a[2],
            a[3],
            o[0],
            o[1],
            o[2],
            obs.achieved_goal[0],
            obs.achieved_goal[1],
            obs.achieved_goal[2],
            if task.has_object() { o[9] } else { o[3] },
            if task.has_object() { o[10] } else { o[4] },
            obs.desired_goal,
            info.is_success
        );
    }
}

/// Grasps the cube at the start position with a fixed script: over it,
/// down, close, lift 0.2 m, carry 0.2 m sideways. Returns the largest
/// distance from the cube's centre to the point between the fingers while
/// it was held, the cube's final height gain, and the narrowest the
/// fingers stood apart while holding it.
fn scripted_grasp(seed: u64) -> (f32, f32, f32) {
    let mut env = Fetch::new(Task::PickAndPlace);
    env.reset(seed);
    let cube = env.object_pos();
    walk(&mut env, [cube[0], cube[1], cube[2] + 0.08], 1.0, 8);
    walk(&mut env, cube, 1.0, 6);
    walk(&mut env, cube, -1.0, 4);
    let start_z = env.object_pos()[2];
    let (mut worst, mut narrowest) = (0.0f32, f32::MAX);
    let lift = [cube[0], cube[1], cube[2] + 0.21];
    let carry = [
        cube[0],
        cube[1] + if cube[1] > 0.0 { -0.2 } else { 0.2 },
        cube[2] + 0.21,
    ];
    for (target, steps) in [(lift, 12), (carry, 12)] {
        for _ in 0..steps {
            walk(&mut env, target, -1.0, 1);
            worst = worst.max(offset_from_fingers(&env));
            let [a, b] = env.finger_openings();
            narrowest = narrowest.min(a + b);
        }
    }
    (worst, env.object_pos()[2] - start_z, narrowest)
}

/// The cube's distance from the point midway between the pads.
fn offset_from_fingers(env: &Fetch) -> f32 {
    let s = env.snapshot();
    let mid: [f32; 3] = std::array::from_fn(|i| 0.5 * (s.fingers[0][i] + s.fingers[1][i]));
    let o = env.object_pos();
    (0..3).map(|i| (o[i] - mid[i]).powi(2)).sum::<f32>().sqrt()
}

#[test]
fn closed_gripper_lifts_and_carries_the_cube_without_slipping() {
    for seed in 0..10 {
        let (worst, gain, narrowest) = scripted_grasp(seed);
        eprintln!(
            "seed {seed}: worst offset {worst:.4} m, lifted {gain:.3} m, fingers at least {narrowest:.4} m apart"
        );
        assert!(gain >= 0.2, "seed {seed}: cube lifted only {gain} m");
        assert!(
            worst < 0.01,
            "seed {seed}: cube {worst} m from between the fingers"
        );
        // The pads stop on the cube's faces, as Fetch's do: a squeezed
        // cube is not sunk into.
        assert!(
            narrowest > 2.0 * CUBE_HALF - 0.003,
            "seed {seed}: fingers {narrowest} m apart on a {} m cube",
            2.0 * CUBE_HALF
        );
    }
}

#[test]
fn random_actions_never_tunnel_or_pass_through_the_table() {
    use rand::{Rng, SeedableRng, rngs::SmallRng};
    let mut rng = SmallRng::seed_from_u64(5);
    let mut steps = 0;
    let (mut lowest, mut clearance) = (f32::MAX, f32::MAX);
    for task in [Task::Push, Task::PickAndPlace, Task::Slide] {
        let mut env = Fetch::new(task);
        let mut seed = 0;
        while steps < 3_400 * (1 + task as usize) {
            env.reset(seed);
            seed += 1;
            for _ in 0..MAX_STEPS {
                let a: [f32; 4] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
                env.step(&a);
                steps += 1;
                let (b, c) = (env.object_bottom().unwrap(), env.arm_clearance());
                let o = env.object_pos();
                // Knocked off the table's edge is falling, not tunnelling.
                let (centre, half) = task.table();
                let over_table = (o[0] - centre[0]).abs() < half[0] - 0.04
                    && (o[1] - centre[1]).abs() < half[1] - 0.04;
                let b = if over_table { b } else { 0.0 };
                if b < -0.005 || c < 0.0 {
                    eprintln!(
                        "{task:?} seed {seed}: object bottom {b:.4}, arm clearance {c:.4}, object {:?}, grip {:?}",
                        env.object_pos(),
                        env.grip()
                    );
                }
                lowest = lowest.min(b);
                clearance = clearance.min(c);
                assert!(
                    !env.object_inside_finger(),
                    "{task:?} seed {seed}: object passed into a finger"
                );
                let q = env.joints();
                for (i, qi) in q.iter().enumerate() {
                    assert!(
                        (kinematics::LOWER[i]..=kinematics::UPPER[i]).contains(qi),
                        "joint {i} out of its limits"
                    );
                }
            }
        }
    }
    assert!(steps >= 10_000);
    eprintln!(
        "{steps} random steps: object at most {:.4} m below the table top, arm {clearance:.4} m above it",
        -lowest.min(0.0)
    );
    // A knocked cube landing sinks a few millimetres into the soft contact
    // for a moment (over 100,000 random PickAndPlace steps: 3.5 mm at most,
    // 7 mm with the fingers that closed in one step); tunnelling would be
    // its whole height.
    assert!(lowest > -0.005, "object went {} m into the table", -lowest);
    assert!(
        clearance > 0.0,
        "the arm went {} m into the table",
        -clearance
    );
}

#[test]
fn a_scripted_strike_slides_the_puck() {
    let mut env = Fetch::new(Task::Slide);
    env.reset(3);
    let start = env.object_pos();
    // Behind the puck (in -x), down, then one strike forward.
    let behind = [start[0] - 0.06, start[1], TABLE_TOP + 0.03];
    walk(&mut env, behind, -1.0, 12);
    // A full action: 0.83 m/s, as fast as Fetch's gripper goes.
    for _ in 0..2 {
        env.step(&[1.0, 0.0, 0.0, -1.0]);
    }
    for _ in 0..35 {
        env.step(&[0.0, 0.0, 0.5, -1.0]);
    }
    let end = env.object_pos();
    let slid = end[0] - start[0] - 0.06;
    eprintln!("puck slid {slid:.3} m beyond the strike");
    assert!(slid >= 0.3, "puck slid only {slid} m");
    assert!((end[2] - start[2]).abs() < 0.002, "puck stays on the table");
}

#[test]
fn resets_are_exact() {
    use rand::{Rng, SeedableRng, rngs::SmallRng};
    for task in [Task::Reach, Task::Push, Task::Slide, Task::PickAndPlace] {
        let run = |env: &mut Fetch| {
            let mut rng = SmallRng::seed_from_u64(11);
            let mut trace: Vec<u32> = env
                .reset(42)
                .observation
                .iter()
                .map(|v| v.to_bits())
                .collect();
            for _ in 0..MAX_STEPS {
                let a: [f32; 4] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
                env.step(&a);
                trace.extend(
                    env.obs()
                        .observation
                        .iter()
                        .chain(&env.obs().achieved_goal)
                        .map(|v| v.to_bits()),
                );
            }
            trace
        };
        let mut env = Fetch::new(task);
        let first = run(&mut env);
        // The same env after other episodes, and a fresh one: bit-identical.
        env.reset(7);
        env.step(&[1.0, 1.0, 1.0, 1.0]);
        assert_eq!(first, run(&mut env), "{task:?}: reset is not exact");
        assert_eq!(
            first,
            run(&mut Fetch::new(task)),
            "{task:?}: a new env differs"
        );
    }
}

#[test]
fn compute_reward_agrees_with_is_success_and_takes_achieved_then_desired() {
    use rand::{Rng, SeedableRng, rngs::SmallRng};
    let mut rng = SmallRng::seed_from_u64(2);
    for task in [Task::Reach, Task::Push, Task::Slide, Task::PickAndPlace] {
        let mut env = Fetch::new(task);
        assert_eq!(env.spec().obs_dim, env.reset(0).observation.len());
        assert_eq!(
            env.spec().obs_dim,
            if task == Task::Reach { 10 } else { 25 }
        );
        for _ in 0..50 {
            let info = env.step(&[
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                0.0,
            ]);
            let o = env.obs();
            assert_eq!(
                info.reward,
                env.compute_reward(&o.achieved_goal, &o.desired_goal)
            );
            assert_eq!(info.is_success, info.reward == 0.0);
            assert!(!info.terminated, "Fetch episodes end by truncation only");
        }
        // Random pairs, some within the threshold.
        let n = 1000;
        let achieved: Vec<f32> = (0..3 * n).map(|_| rng.random_range(0.3..0.9)).collect();
        let desired: Vec<f32> = achieved
            .iter()
            .map(|a| a + rng.random_range(-0.06..0.06))
            .collect();
        let mut out = vec![0.0; n];
        env.compute_rewards(&achieved, &desired, &mut out);
        for i in 0..n {
            let (a, d) = (&achieved[3 * i..3 * i + 3], &desired[3 * i..3 * i + 3]);
            let dist = (0..3).map(|k| (a[k] - d[k]).powi(2)).sum::<f32>().sqrt();
            assert_eq!(out[i] == 0.0, dist <= DISTANCE_THRESHOLD);
            assert_eq!(env.is_success(a, d), dist <= DISTANCE_THRESHOLD);
        }
    }
}

#[test]
fn a_grasped_start_holds_the_cube_while_squeezed_and_drops_it_when_opened() {
    for seed in 0..10 {
        let mut env = Fetch::with_grasped_start(1.0);
        let obs = env.reset(seed).clone();
        // The goal is the one this seed always draws.
        assert_eq!(
            obs.desired_goal,
            Fetch::new(Task::PickAndPlace).reset(seed).desired_goal
        );
        let rel = &obs.observation[6..9];
        assert!(rel.iter().all(|v| v.abs() < 0.005), "seed {seed}: {rel:?}");
        for o in env.finger_openings() {
            assert!((o - CUBE_HALF).abs() < 0.003, "seed {seed}: finger at {o}");
        }
        assert_eq!(env.grip(), obs.observation[..3]);
        // Squeezing, it carries the cube up and sideways.
        let start_z = env.object_pos()[2];
        for _ in 0..10 {
            env.step(&[0.0, 0.5, 0.5, -1.0]);
            let d = offset_from_fingers(&env);
            assert!(d < 0.01, "seed {seed}: cube {d} m from between the fingers");
        }
        assert!(
            env.object_pos()[2] > start_z + 0.1,
            "seed {seed}: not lifted"
        );
        // Opened, it falls to the table.
        for _ in 0..15 {
            env.step(&[0.0, 0.0, 0.0, 1.0]);
        }
        let z = env.object_pos()[2];
        assert!(
            (z - (TABLE_TOP + CUBE_HALF)).abs() < 0.005,
            "seed {seed}: dropped cube at z = {z}"
        );
    }
}

#[test]
fn grasped_starts_come_at_their_share_and_leave_other_resets_as_they_were() {
    let mut plain = Fetch::new(Task::PickAndPlace);
    let mut none = Fetch::with_grasped_start(0.0);
    let mut half = Fetch::with_grasped_start(0.5);
    let mut held = 0;
    let n = 400;
    for seed in 0..n {
        let expected = plain.reset(seed).clone();
        assert_eq!(&expected, none.reset(seed));
        let obs = half.reset(seed).clone();
        assert_eq!(obs.desired_goal, expected.desired_goal);
        if obs != expected {
            held += 1;
            assert!(obs.observation[6..9].iter().all(|v| v.abs() < 0.005));
        }
    }
    let share = held as f64 / n as f64;
    assert!((0.43..=0.57).contains(&share), "share held {share}");
}
