//! Runs on Gymnasium environments through the Python bridge, on real
//! processes: MuJoCo's FetchReach-v4 solved by hindsight's trainer, a
//! Python actor killed and one whose env raised restarted, and each bad
//! setting refused before any process starts.

mod common;
use common::*;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Where `bridgetest_envs` (envs that misbehave on purpose) lives.
fn test_envs() -> PathBuf {
    repo_root().join("python").join("tests")
}

fn python_set(python: &str) -> String {
    format!("env.python={python}")
}

/// `hindsight launch` with these settings, refused: what it said. Nothing
/// of a run may be left behind.
fn refused(run_dir: &Path, sets: &[&str]) -> String {
    let t = Instant::now();
    let mut cmd = hindsight(&["launch", "--preset", "fetch_reach", "--quiet", "--run-dir"]);
    cmd.arg(run_dir).env("PYTHONPATH", test_envs());
    for s in sets {
        cmd.arg("--set").arg(s);
    }
    let out = cmd.output().unwrap();
    let said = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!out.status.success(), "{sets:?} was not refused: {said}");
    assert!(
        t.elapsed() < Duration::from_secs(120),
        "refused only after {:?}",
        t.elapsed()
    );
    assert!(
        !RunFolder(run_dir).config().exists(),
        "a refused launch wrote a run: {said}"
    );
    said
}

#[test]
fn bad_settings_are_refused_before_any_process_starts() {
    let Some(python) = test_python() else { return };
    let dir = TempDir::new("gym-refused");
    let run = dir.0.join("run");
    let said = refused(&run, &["env.python=/nonexistent/python3"]);
    assert!(said.contains("cannot be run"), "{said}");
    assert!(said.contains("env.python"), "{said}");
    // An interpreter without the package: a bare virtual environment.
    let bare = dir.0.join("bare");
    let made = std::process::Command::new(&python)
        .args(["-m", "venv", "--without-pip"])
        .arg(&bare)
        .status()
        .unwrap();
    assert!(made.success());
    let bare_python = bare.join("bin").join("python").display().to_string();
    let said = refused(&run, &[&python_set(&bare_python)]);
    assert!(said.contains("pip install ./python"), "{said}");
    let py = python_set(&python);
    let said = refused(&run, &[&py, "env.id=gymnasium_robotics:FetchJuggle-v4"]);
    assert!(said.contains("not a registered"), "{said}");
    let said = refused(&run, &[&py, "env.id=no_such_package:Thing-v0"]);
    assert!(said.contains("pip install no_such_package"), "{said}");
    let said = refused(&run, &[&py, "env.id=CartPole-v1"]);
    assert!(said.contains("no goal interface"), "{said}");
    // The declared reward against the env's own: a mismatch names the env
    // and the first pair on which they differ.
    let said = refused(
        &run,
        &[&py, "env.id=bridgetest_envs:bridgetest_envs/Lying-v0"],
    );
    assert!(said.contains("bridgetest_envs/Lying-v0"), "{said}");
    assert!(said.contains("first: achieved"), "{said}");
    let said = refused(
        &run,
        &[&py, "env.id=bridgetest_envs:bridgetest_envs/Nan-v0"],
    );
    assert!(said.contains("not finite"), "{said}");
}

#[test]
fn hindsight_solves_mujoco_fetch_reach_through_the_bridge_and_a_killed_python_actor_is_restarted() {
    let Some(python) = test_python() else { return };
    let dir = TempDir::new("gym-reach");
    let py = python_set(&python);
    let mut child = launch(
        &dir.0,
        "fetch_reach",
        &[
            &py,
            // Both trainers solve it within about 5,000 env steps; one more
            // epoch's slack for a slow one.
            "run.total_env_steps=6000",
            "run.epoch_env_steps=500",
            // Ten test episodes an epoch: fifty (2,500 MuJoCo steps) would
            // outlast an epoch's training on a busy machine, and the
            // evaluator would skip epochs.
            "run.eval_episodes=10",
        ],
    );
    assert!(
        wait_for_lines(&dir.0, 2, Duration::from_secs(300)),
        "no epochs"
    );
    let cfg = config(&dir.0);
    let spec = cfg.env.spec.expect("the probed spec is in config.toml");
    assert_eq!((spec.obs_dim, spec.goal_dim, spec.act_dim), (10, 3, 4));
    // The actor is the Python process, and the launcher restarts it.
    let cmdline = std::fs::read_to_string(format!("/proc/{}/cmdline", pid_of(&dir.0, "actor-0")))
        .unwrap_or_default();
    assert!(cmdline.contains("hindsight.actor"), "{cmdline:?}");
    kill_and_await_restart(&dir.0, "actor-0");
    let status = wait_timeout(&mut child, Duration::from_secs(900)).expect("run finished in time");
    assert!(status.success(), "launcher exit: {status}");
    assert_clean(&dir.0);
    let s = summary(&dir.0);
    assert_eq!(s.outcome, Outcome::Finished, "{s:?}");
    assert!(s.restarts.actor_restarts >= 1, "{s:?}");
    assert!(
        s.solved_at.is_some_and(|e| e.env_steps <= 6_100),
        "FetchReach-v4 not solved (5 epochs averaging 0.9) within 6,000 env steps: {s:?}"
    );
    assert_eq!(metrics(&dir.0).last().unwrap().rejected, 0);
    // Its final policy scored after the run through the run's Python, on
    // fresh test episodes, as the evaluator saw it do.
    let e = evaluate(&dir.0, 100, None);
    assert_eq!(e.task, "gymnasium_robotics:FetchReach-v4", "{e:?}");
    assert_eq!(e.all.episodes, 100, "{e:?}");
    let rate = e.all.success;
    assert!(
        rate >= 0.8,
        "final FetchReach policy on 100 fresh episodes: {e:?}"
    );
    assert!(e.by_goal_distance.is_none(), "Reach has no object: {e:?}");
}

#[test]
fn a_python_exception_mid_run_is_logged_with_its_traceback_and_the_actor_restarted() {
    let Some(python) = test_python() else { return };
    let dir = TempDir::new("gym-raise");
    let marker = dir.0.join("raised");
    let mut cmd = hindsight(&["launch", "--preset", "fetch_reach", "--quiet", "--run-dir"]);
    cmd.arg(dir.0.join("run"))
        .env("PYTHONPATH", test_envs())
        .env("HINDSIGHT_TEST_RAISE_MARKER", &marker);
    for s in [
        python_set(&python),
        "env.id=bridgetest_envs:bridgetest_envs/RaisingOnce-v0".into(),
        "run.total_env_steps=2000".into(),
        "run.epoch_env_steps=500".into(),
    ] {
        cmd.arg("--set").arg(s);
    }
    let mut child = cmd.spawn().unwrap();
    let status = wait_timeout(&mut child, Duration::from_secs(600)).expect("run finished in time");
    assert!(status.success(), "launcher exit: {status}");
    let run = dir.0.join("run");
    assert_clean(&run);
    assert!(marker.exists(), "the env never raised");
    let s = summary(&run);
    assert_eq!(s.outcome, Outcome::Finished, "{s:?}");
    let restarts = s.restarts.actor_restarts + s.restarts.evaluator_restarts;
    assert!(restarts >= 1, "{s:?}");
    let logs: String = ["actor-0", "evaluator"]
        .iter()
        .map(|r| std::fs::read_to_string(RunFolder(&run).log(r)).unwrap_or_default())
        .collect();
    assert!(logs.contains("Traceback"), "no traceback logged");
    assert!(
        logs.contains("a deliberate failure inside the environment's step"),
        "the exception's message is not in the log"
    );
}
