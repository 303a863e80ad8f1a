//! A run's profile: every metrics line carries its processes' CPU time
//! (read from /proc) and the learner's and the replay's time per activity,
//! plausible against the wall clock, and `hindsight profile` reads it back.

mod common;
use common::*;
use std::process::Command;
use std::time::Duration;

#[test]
fn a_runs_metrics_say_where_its_time_went() {
    let dir = TempDir::new("profile");
    let mut child = launch(
        &dir.0,
        "push",
        &[
            "run.total_env_steps=10000",
            "run.epoch_env_steps=2500",
            // Small networks and a quarter of the updates: the test times
            // the pieces, it does not train.
            "learner.hidden=[64,64]",
            "replay.samples_per_insert=25.6",
            "learner.checkpoint_every=200",
        ],
    );
    let status = wait_timeout(&mut child, Duration::from_secs(600)).expect("run finished in time");
    assert!(status.success(), "launcher exit: {status}");
    assert_clean(&dir.0);
    let lines = metrics(&dir.0);
    assert!(lines.len() >= 4, "{lines:?}");
    let cores = std::thread::available_parallelism().map_or(2, |n| n.get()) as f64;
    let mut before = hindsight::outputs::Profile::default();
    for l in &lines {
        let p = l.profile.expect("every line has a profile");
        // Totals never go back: nothing of the line before is above this one.
        assert_eq!(before.since(p), Default::default(), "epoch {}", l.epoch);
        before = p;
        let cpu: f64 = p.cpu.kinds().iter().map(|(_, t)| t.cpu_s).sum();
        assert!(
            cpu <= l.wall_s * cores * 1.25 + 2.0,
            "{cpu} CPU s in {} s",
            l.wall_s
        );
        let learner = p.learner;
        let timed = learner.wait_s
            + learner.check_s
            + learner.update_s
            + learner.polyak_s
            + learner.publish_s
            + learner.checkpoint_s;
        assert!(
            timed <= l.wall_s,
            "learner: {timed} s timed in {} s",
            l.wall_s
        );
        let r = p.replay;
        let timed =
            r.receive_s + r.insert_s + r.normalizer_s + r.sample_s + r.snapshot_s + r.idle_s;
        assert!(
            timed <= l.wall_s,
            "replay: {timed} s timed in {} s",
            l.wall_s
        );
    }
    let p = before;
    for (name, t) in p.cpu.kinds() {
        assert!(t.cpu_s > 0.0, "{name} spent no CPU time: {p:?}");
        assert!(t.voluntary_switches + t.involuntary_switches > 0, "{name}");
    }
    let l = p.learner;
    for (name, s) in [
        ("update", l.update_s),
        ("backward", l.backward_thread_s),
        ("adam", l.adam_thread_s),
        ("polyak", l.polyak_s),
        ("publish", l.publish_s),
        ("checkpoint", l.checkpoint_s),
        ("check", l.check_s),
    ] {
        assert!(s > 0.0, "learner {name}: {l:?}");
    }
    assert!(l.update_s > l.polyak_s + l.publish_s, "{l:?}");
    let r = p.replay;
    for (name, s) in [
        ("receive", r.receive_s),
        ("insert", r.insert_s),
        ("normalizer", r.normalizer_s),
        ("sample", r.sample_s),
    ] {
        assert!(s > 0.0, "replay {name}: {r:?}");
    }

    let profile = |args: &[&str]| {
        Command::new(bin_dir().join("hindsight"))
            .arg("profile")
            .arg(&dir.0)
            .args(args)
            .output()
            .unwrap()
    };
    let out = profile(&[]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    for row in [
        "| learner |",
        "| actors |",
        "| replay |",
        "| evaluator |",
        "| launcher |",
        "| updates: forward, backward, Adam |",
        "| sampling batches",
    ] {
        assert!(text.contains(row), "no {row:?} in\n{text}");
    }
    let from = lines[1].epoch.to_string();
    let out = profile(&["--from-epoch", &from]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains(&format!("epochs {from} to")));
    // The last epoch has nothing after it; an epoch not there is named.
    let last = lines.last().unwrap().epoch.to_string();
    for bad in [last.as_str(), "9999"] {
        let out = profile(&["--from-epoch", bad]);
        assert!(!out.status.success());
        assert!(String::from_utf8_lossy(&out.stderr).contains("epoch"));
    }
}
