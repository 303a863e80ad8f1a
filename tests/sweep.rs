//! `hindsight sweep` end to end with real runs: two seeds of bit flipping
//! along a strategy axis, the aggregate files, an interrupted sweep that
//! keeps its finished runs, and a rerun that skips them.

mod common;
use common::*;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const SETS: [&str; 3] = [
    "env.bits=10",
    "run.total_env_steps=24000",
    "run.epoch_env_steps=2000",
];

fn sweep(dir: &std::path::Path) -> Command {
    let mut cmd = Command::new(bin_dir().join("hindsight"));
    cmd.current_dir(repo_root())
        .args(["sweep", "--preset", "bitflip15", "--seeds", "1,2"])
        .args(["--axis", "replay.strategy=future,none", "--quiet", "--dir"])
        .arg(dir)
        .stdin(Stdio::null());
    for s in SETS {
        cmd.arg("--set").arg(s);
    }
    cmd
}

fn finished(dir: &std::path::Path, variant: &str, seed: u64) -> bool {
    std::fs::read_to_string(dir.join(variant).join(format!("seed-{seed}/summary.json")))
        .is_ok_and(|s| s.contains("\"finished\""))
}

#[test]
fn a_sweep_aggregates_its_seeds_survives_an_interrupt_and_skips_finished_runs() {
    let tmp = TempDir::new("sweep");
    let dir = tmp.0.join("sweep");
    let (her, none) = ("replay.strategy=future", "replay.strategy=none");

    // Interrupt it (Ctrl-C) once the first run has finished.
    let mut child = sweep(&dir).stdout(Stdio::null()).spawn().unwrap();
    let t = Instant::now();
    while !finished(&dir, her, 1) {
        assert!(
            t.elapsed() < Duration::from_secs(300),
            "first run never finished"
        );
        assert!(child.try_wait().unwrap().is_none(), "sweep ended early");
        std::thread::sleep(Duration::from_millis(100));
    }
    std::thread::sleep(Duration::from_millis(1500));
    // SAFETY: a plain kill(2) of our own child.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let status = wait_timeout(&mut child, Duration::from_secs(60)).expect("sweep stopped");
    assert_eq!(status.code(), Some(130), "an interrupted sweep exits 130");
    assert!(finished(&dir, her, 1), "the finished run is kept");
    assert!(
        !finished(&dir, none, 1),
        "the interrupted run is not counted"
    );

    // Rerun: the finished run is skipped, the rest run.
    let out = sweep(&dir).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "sweep failed: {text}");
    assert!(
        text.contains("replay.strategy=future seed 1: finished before, skipped"),
        "{text}"
    );
    for (v, s) in [(her, 1), (her, 2), (none, 1), (none, 2)] {
        assert!(finished(&dir, v, s), "{v} seed {s} did not finish");
        assert_clean(&dir.join(v).join(format!("seed-{s}")));
    }

    let csv = std::fs::read_to_string(dir.join("aggregate/results.csv")).unwrap();
    let rows: Vec<Vec<&str>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    assert_eq!(rows.len(), 2, "{csv}");
    for r in &rows {
        assert_eq!(r[1], "2", "two seeds per configuration: {csv}");
    }
    // (lowest, highest) seed's final test success.
    let finals_of = |label: &str| -> (f64, f64) {
        let r = rows.iter().find(|r| r[0].contains(label)).unwrap();
        assert_eq!(r[2].split(';').count(), 2, "every seed's value: {csv}");
        (r[3].parse().unwrap(), r[4].parse().unwrap())
    };
    assert!(finals_of("future").0 >= 0.9, "HER on 10 bits: {csv}");
    assert!(finals_of("none").1 <= 0.5, "no HER on 10 bits: {csv}");
    for r in &rows {
        // Two seeds are too few for an interval: its columns stay empty.
        assert_eq!(&r[5..11], ["", "", "", "", "", ""], "{csv}");
    }
    let md = std::fs::read_to_string(dir.join("aggregate/results.md")).unwrap();
    assert!(md.contains("| replay.strategy=future | 2 | 1: "), "{md}");
    assert!(md.contains("(2 seeds: no interval)"), "{md}");
    let png = std::fs::read(dir.join("aggregate/curve.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");

    // A second rerun runs nothing.
    let out = sweep(&dir).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success());
    assert_eq!(
        text.matches("finished before, skipped").count(),
        4,
        "{text}"
    );

    // Another sweep into the same folder is refused.
    let out = Command::new(bin_dir().join("hindsight"))
        .current_dir(repo_root())
        .args(["sweep", "--preset", "bitflip15", "--seeds", "1", "--dir"])
        .arg(&dir)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("holds another sweep"));
}
