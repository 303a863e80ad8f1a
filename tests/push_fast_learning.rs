//! The fast Push preset as a user launches it, unchanged: SAC + HER solves
//! Push (a 5-epoch moving mean of test success ≥ 0.9) within its budget of
//! 300,000 env steps and stays solved, and its final policy scores as well
//! on fresh episodes after the run. The budget is in env steps; how fast
//! that is on a given machine is in docs/BENCHMARKS.md.

mod common;
use common::*;
use std::time::Duration;

const BUDGET: u64 = 300_000;

#[test]
fn the_push_fast_preset_solves_push_within_its_budget() {
    let dir = TempDir::new("push-fast");
    let mut child = launch(&dir.0, "push_fast", &[]);
    let status = wait_timeout(&mut child, Duration::from_secs(3600)).expect("run finished in time");
    assert!(status.success(), "launcher exit: {status}");
    assert_clean(&dir.0);
    let c = config(&dir.0);
    assert_eq!(c.run.total_env_steps, BUDGET, "the preset as shipped");
    assert_eq!(c.learner.algo, "sac");

    let lines = metrics(&dir.0);
    assert_one_line_per_epoch(&lines);
    assert_solved_within(&dir.0, &lines, BUDGET);
    let f = final_success(&dir.0);
    assert!(f >= 0.9, "final test success {f}");
    assert_eq!(lines.last().unwrap().rejected, 0, "nothing malformed");
    let e = evaluate(&dir.0, 200, None);
    assert!(
        e.all.success >= 0.9,
        "final policy on 200 fresh episodes: {e:?}"
    );
}
