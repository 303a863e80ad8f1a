//! Physics tests: what keeps the learning honest.

use super::scripted::Scripted;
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
    let rates: Vec<(Task, f64, f64)> = [(Task::Reach, 0.95), (Task::Push, 0.95), (Task::PickAndPlace, 0.95), (Task::Slide, 0.5)]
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
    let seed: u64 = std::env::var("SEED").ok().and_then(|s| s.parse().ok()).unwrap_or(1000);
    let mut env = Fetch::new(task);
    let mut obs = env.reset(seed).clone();
    let mut ctl = Scripted::new();
    for t in 0..MAX_STEPS {
        let a = ctl.act(task, &obs);
        let info = env.step(&a);
        obs = env.obs().clone();
        let o = &obs.observation;
        eprintln!("{t:2} a=[{:+.2} {:+.2} {:+.2} {:+.2}] grip=[{:.3} {:.3} {:.3}] obj=[{:.3} {:.3} {:.3}] fingers=[{:.3} {:.3}] goal={:?} ok={}",
            a[0], a[1], a[2], a[3], o[0], o[1], o[2], obs.achieved_goal[0], obs.achieved_goal[1], obs.achieved_goal[2],
            if task.has_object() { o[9] } else { o[3] }, if task.has_object() { o[10] } else { o[4] }, obs.desired_goal, info.is_success);
    }
}

/// Grasps the cube at the start position with a fixed script: over it,
/// down, close, lift 0.2 m, carry 0.2 m sideways. Returns the largest
/// distance from the cube's centre to the point between the fingers while
/// it was held, and the cube's final height gain.
fn scripted_grasp(seed: u64) -> (f32, f32) {
    let mut env = Fetch::new(Task::PickAndPlace);
    env.reset(seed);
    let cube = env.object_pos();
    let mut go = |env: &mut Fetch, target: [f32; 3], open: f32, steps: usize| {
        for _ in 0..steps {
            let g = env.grip();
            let a: [f32; 3] = std::array::from_fn(|i| ((target[i] - g[i]) / 0.05).clamp(-1.0, 1.0));
            env.step(&[a[0], a[1], a[2], open]);
        }
    };
    go(&mut env, [cube[0], cube[1], cube[2] + 0.08], 1.0, 8);
    go(&mut env, cube, 1.0, 6);
    go(&mut env, cube, -1.0, 4);
    let start_z = env.object_pos()[2];
    let mut worst = 0.0f32;
    let lift = [cube[0], cube[1], cube[2] + 0.21];
    let carry = [cube[0], cube[1] + if cube[1] > 0.0 { -0.2 } else { 0.2 }, cube[2] + 0.21];
    for (target, steps) in [(lift, 12), (carry, 12)] {
        for _ in 0..steps {
            go(&mut env, target, -1.0, 1);
            let s = env.snapshot();
            let mid: [f32; 3] = std::array::from_fn(|i| 0.5 * (s.fingers[0][i] + s.fingers[1][i]));
            let o = env.object_pos();
            let d = (0..3).map(|i| (o[i] - mid[i]).powi(2)).sum::<f32>().sqrt();
            worst = worst.max(d);
        }
    }
    (worst, env.object_pos()[2] - start_z)
}

#[test]
fn closed_gripper_lifts_and_carries_the_cube_without_slipping() {
    for seed in 0..10 {
        let (worst, gain) = scripted_grasp(seed);
        eprintln!("seed {seed}: worst offset {worst:.4} m, lifted {gain:.3} m");
        assert!(gain >= 0.2, "seed {seed}: cube lifted only {gain} m");
        assert!(worst < 0.01, "seed {seed}: cube {worst} m from between the fingers");
    }
}

#[test]
#[ignore]
fn slide_report() {
    for seed in 1000..1020 {
        let mut env = Fetch::new(Task::Slide);
        let mut obs = env.reset(seed).clone();
        let start = env.object_pos();
        let goal = obs.desired_goal.clone();
        let mut ctl = Scripted::new();
        for _ in 0..MAX_STEPS {
            let a = ctl.act(Task::Slide, &obs);
            env.step(&a);
            obs = env.obs().clone();
        }
        let end = env.object_pos();
        let want = ((goal[0] - start[0]).powi(2) + (goal[1] - start[1]).powi(2)).sqrt();
        let got = ((end[0] - start[0]).powi(2) + (end[1] - start[1]).powi(2)).sqrt();
        let err = ((goal[0] - end[0]).powi(2) + (goal[1] - end[1]).powi(2)).sqrt();
        eprintln!("seed {seed}: want {want:.3} got {got:.3} err {err:.3} struck {} end z {:.3}", ctl.struck, end[2]);
    }
}
