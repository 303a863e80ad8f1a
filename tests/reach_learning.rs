//! FetchReach with DDPG + HER, end to end on real processes: solved (a
//! 5-epoch moving mean of test success ≥ 0.9) within 10,000 environment
//! steps (the reference implementation's README: under 5,000), and a final
//! test success (mean of the last epochs, fresh test episodes each) ≥ 0.9.
//! TD3 and SAC with HER solve it too, and their runs resume.

mod common;
use common::*;
use std::time::Duration;

const BUDGET: u64 = 10_000;

#[test]
fn ddpg_her_solves_reach_within_10k_steps() {
    let dir = TempDir::new("reach");
    let budget = format!("run.total_env_steps={BUDGET}");
    let mut child = launch(
        &dir.0,
        "reach",
        &[
            &budget,
            "run.epoch_env_steps=1000",
            "learner.keep_policy_every=2500",
        ],
    );
    let status = wait_timeout(&mut child, Duration::from_secs(900)).expect("run finished in time");
    assert!(status.success(), "launcher exit: {status}");
    assert_clean(&dir.0);

    let lines = metrics(&dir.0);
    assert_one_line_per_epoch(&lines);
    // Solved as every table counts it: a 5-epoch moving mean of test
    // success at or above 0.9, within the budget.
    assert_solved_within(&dir.0, &lines, BUDGET);
    // And it stays solved: the mean of the last epochs, on fresh test episodes.
    let f = final_success(&dir.0);
    assert!(f >= 0.9, "final test success {f}");
    let last = lines.last().unwrap();
    assert!(last.is_final);
    assert_eq!(last.rejected, 0, "nothing malformed in a clean run");
    // It was DDPG that learned: the actor loss is reported, the critic's Q
    // values sit inside the clipped target range [-1/(1-gamma), 0].
    assert!(last.actor_loss != 0.0, "{last:?}");
    let q = last.mean_q;
    assert!((-50.0..=0.0).contains(&q), "mean Q {q}");

    let meta = metadata(&dir.0.join("checkpoints/policy-final.safetensors"));
    assert_eq!(meta["kind"], "ddpg-actor");
    assert_eq!(meta["sizes"], "[13, 256, 256, 256, 4]");

    // The checkpoint read back and scored on fresh episodes after the run
    // solves Reach as the evaluator saw it do.
    let e = evaluate(&dir.0, 200, None);
    assert_eq!(e.task, "reach");
    assert_eq!(e.all.episodes, 200);
    let s = e.all.success;
    assert!(s >= 0.9, "checkpoint success {s} on 200 fresh episodes");
    assert!(e.goal_in_the_air.is_none(), "Reach has no object: {e:?}");
    assert!(e.by_goal_distance.is_none(), "Reach has no object: {e:?}");

    // The policies kept on the way (`learner.keep_policy_every`), each
    // written as its env steps passed the name's; one read back and scored.
    for at in [2_500u64, 5_000, 7_500] {
        let kept = dir
            .0
            .join(format!("checkpoints/policy-{at}-steps.safetensors"));
        let steps: u64 = metadata(&kept)["env_steps"]
            .as_str()
            .unwrap()
            .parse()
            .unwrap();
        assert!(
            (at..at + 1_000).contains(&steps),
            "{}: kept at {steps}",
            kept.display()
        );
    }
    let kept = dir.0.join("checkpoints/policy-7500-steps.safetensors");
    let e = evaluate(&dir.0, 50, Some(&kept));
    assert_eq!(e.all.episodes, 50);

    // The default run's checkpoint as an animation: a GIF with a frame per
    // step of each episode, and the episodes' outcomes said.
    let gif = dir.0.join("episodes.gif");
    let out = std::process::Command::new(bin_dir().join("hindsight"))
        .args(["animate", "--episodes", "2", "--run-dir"])
        .arg(&dir.0)
        .arg("--out")
        .arg(&gif)
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(said.contains("2 episodes"), "{said}");
    let bytes = std::fs::read(&gif).unwrap();
    assert_eq!(&bytes[..6], b"GIF89a");
}

/// Each of the other continuous slices, end to end: solved within 15,000
/// env steps, its final policy (SAC's: the mean action) scored on fresh
/// episodes, and its run resumed from its learner state (twin critics,
/// their targets, the Adam states and SAC's temperature) to a raised budget.
#[test]
fn td3_and_sac_with_her_solve_reach_and_their_runs_resume() {
    for (algo, head) in [("td3", "ddpg-actor"), ("sac", "squashed-gaussian")] {
        let dir = TempDir::new(&format!("reach-{algo}"));
        let with = format!("learner.algo={algo}");
        let sets = [
            "run.total_env_steps=15000",
            "run.epoch_env_steps=1000",
            &with,
        ];
        let mut child = launch(&dir.0, "reach", &sets);
        let status =
            wait_timeout(&mut child, Duration::from_secs(900)).expect("run finished in time");
        assert!(status.success(), "{algo}: launcher exit: {status}");
        assert_clean(&dir.0);
        assert_eq!(config(&dir.0).learner.algo, algo);
        let s = summary(&dir.0);
        assert!(
            s.solved_at.is_some_and(|e| e.env_steps <= 15_100),
            "{algo} did not solve Reach within 15,000 env steps: {s:?}"
        );
        assert_eq!(metadata(&RunFolder(&dir.0).final_policy())["kind"], head);
        let e = evaluate(&dir.0, 100, None);
        assert!(
            e.all.success >= 0.9,
            "{algo}: final policy on 100 fresh episodes: {e:?}"
        );

        let run_dir = dir.0.display().to_string();
        let out = hindsight(&["launch", "--resume", &run_dir, "--quiet"])
            .args(["--set", "run.total_env_steps=17000"])
            .output()
            .unwrap();
        let said = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{algo}: resume failed: {said}");
        assert_clean(&dir.0);
        let s = summary(&dir.0);
        assert_eq!(s.outcome, Outcome::Finished, "{algo}: {s:?}");
        assert!(s.env_steps >= 17_000, "{algo}: {s:?}");
        assert_eq!((s.learner_rollbacks, s.rejected), (0, 0), "{algo}: {s:?}");
        // Went on from where it was: still solved, no relearning from scratch.
        let after = metrics(&dir.0);
        let resumed: Vec<f64> = after
            .iter()
            .filter(|l| l.env_steps > 15_100)
            .map(|l| l.test_success)
            .collect();
        assert!(!resumed.is_empty(), "{algo}: no epoch after the resume");
        assert!(
            resumed.iter().sum::<f64>() / resumed.len() as f64 >= 0.8,
            "{algo}: test success after the resume {resumed:?}"
        );
    }
}

/// A safetensors file's `__metadata__`.
fn metadata(path: &std::path::Path) -> serde_json::Value {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    header["__metadata__"].clone()
}
