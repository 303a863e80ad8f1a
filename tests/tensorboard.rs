//! A run's TensorBoard event files, read back with TensorBoard's own reader
//! (Python, from the test virtual environment `deploy/test.sh` makes),
//! hold every metrics line's scalars at its env step.

mod common;
use common::*;
use std::process::Command;
use std::time::Duration;

#[test]
fn a_runs_event_files_hold_its_metrics_lines() {
    let Some(python) = test_python() else { return };
    let dir = TempDir::new("tensorboard");
    let mut child = launch(
        &dir.0,
        "bitflip15",
        &["run.total_env_steps=15000", "run.epoch_env_steps=3000"],
    );
    let status = wait_timeout(&mut child, Duration::from_secs(600)).expect("run finished in time");
    assert!(status.success(), "launcher exit: {status}");
    assert_clean(&dir.0);
    let lines = metrics(&dir.0);
    assert!(
        (3..=5).contains(&lines.len()),
        "about one line per epoch: {lines:?}"
    );

    let out = Command::new(&python)
        .arg(repo_root().join("tests/python/read_tensorboard.py"))
        .arg(dir.0.join("tensorboard"))
        .output()
        .expect("python runs");
    assert!(
        out.status.success(),
        "TensorBoard's reader failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let read: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for (tag, _) in hindsight::run::tensorboard::SCALARS {
        let points = read[tag]
            .as_array()
            .unwrap_or_else(|| panic!("no scalar {tag} in {read}"));
        // What each line says of this tag (the mapping is unit-tested beside it).
        let want: Vec<(u64, f64)> = lines
            .iter()
            .filter_map(|l| {
                let v = hindsight::run::tensorboard::scalars_of(l)
                    .into_iter()
                    .find(|(t, _)| *t == tag)?
                    .1;
                Some((Some(l.env_steps)?, v))
            })
            .collect();
        assert!(!want.is_empty(), "{tag}: no line holds it");
        assert_eq!(points.len(), want.len(), "{tag}: {points:?} vs {want:?}");
        for (p, (step, v)) in points.iter().zip(&want) {
            assert_eq!(p[0].as_u64(), Some(*step), "{tag}");
            // Event files hold 32-bit floats.
            let got = p[1].as_f64().unwrap();
            assert!(
                (got - v).abs() <= 1e-6 * v.abs().max(1.0),
                "{tag} at {step}: {got} vs {v}"
            );
            assert!(p[2].as_f64().unwrap() > 1.7e9, "wall time is unix time");
        }
    }

    // The same files from the lines alone (`hindsight tensorboard`), for
    // runs that have none: a second folder, the same scalars.
    let copy = TempDir::new("tensorboard-copy");
    std::fs::copy(RunFolder(&dir.0).metrics(), RunFolder(&copy.0).metrics()).unwrap();
    let out = Command::new(bin_dir().join("hindsight"))
        .arg("tensorboard")
        .arg(&copy.0)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let again = Command::new(&python)
        .arg(repo_root().join("tests/python/read_tensorboard.py"))
        .arg(copy.0.join("tensorboard"))
        .output()
        .unwrap();
    let again: serde_json::Value = serde_json::from_slice(&again.stdout).unwrap();
    for (tag, _) in hindsight::run::tensorboard::SCALARS {
        let steps = |v: &serde_json::Value| -> Vec<u64> {
            v[tag]
                .as_array()
                .unwrap()
                .iter()
                .map(|p| p[0].as_u64().unwrap())
                .collect()
        };
        assert_eq!(steps(&again), steps(&read), "{tag}");
    }
}
