//! Bit flipping with n = 15 (HER paper §3.1): DQN + HER solves it within
//! the budget, DQN alone does not. Real processes, real shared memory.

mod common;
use common::*;
use std::time::Duration;

/// Environment steps both runs get.
const BUDGET: u64 = 60_000;

/// The run's final test success (mean of its last epochs, from summary.json).
fn run(strategy: &str) -> f64 {
    let dir = TempDir::new(&format!("bitflip-{strategy}"));
    let budget = format!("run.total_env_steps={BUDGET}");
    let strat = format!("replay.strategy={strategy}");
    let mut child = launch(&dir.0, "bitflip15", &[&budget, &strat]);
    let status = wait_timeout(&mut child, Duration::from_secs(900)).expect("run finished in time");
    assert!(status.success(), "launcher exit: {status}");
    assert_clean(&dir.0);
    let lines = metrics(&dir.0);
    assert!(RunFolder(&dir.0).config().is_file());
    let png = std::fs::read(dir.0.join("curve.png")).expect("run folder has curve.png");
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    assert!(
        RunFolder(&dir.0).final_policy().is_file(),
        "final checkpoint written"
    );
    let last = lines.last().expect("at least one metrics line");
    assert!(last.is_final);
    // The budget is a whole number of epochs: the last one is the final
    // policy's alone.
    assert_one_line_per_epoch(&lines);
    assert_eq!(last.epoch, BUDGET / config(&dir.0).run.epoch_env_steps);
    assert!(last.env_steps >= BUDGET);
    assert!(last.env_steps < BUDGET + 1_000, "budget respected");
    // As written in the file, every key a reader looks for.
    let text = std::fs::read_to_string(RunFolder(&dir.0).metrics()).unwrap();
    let raw: serde_json::Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
    for key in [
        "episodes",
        "updates",
        "wall_s",
        "train_success",
        "loss",
        "mean_q",
        "policy_lag",
        "steps_per_s",
        "updates_per_s",
        "replay_size",
        "rejected",
    ] {
        assert!(raw.get(key).is_some(), "metrics line lacks {key}: {raw}");
    }
    assert_eq!(last.rejected, 0, "nothing malformed in a clean run");
    // The final policy on fresh test episodes after the run agrees with
    // what the evaluator saw.
    let e = evaluate(&dir.0, 200, None);
    assert_eq!((e.task.as_str(), e.all.episodes), ("bitflip", 200));
    let after = e.all.success;
    let f = final_success(&dir.0);
    assert!(
        (after - f).abs() <= 0.25,
        "final {f}, on 200 fresh episodes {after}"
    );
    f
}

#[test]
fn her_solves_bitflip15_and_dqn_alone_does_not() {
    // One after the other: the two cores are theirs in turn.
    let her = run("future");
    assert!(
        her >= 0.9,
        "DQN + HER (future, k = 4): final test success {her} after {BUDGET} steps"
    );
    let none = run("none");
    assert!(
        none <= 0.2,
        "DQN without HER: final test success {none}: the task is too easy to prove anything"
    );
}
