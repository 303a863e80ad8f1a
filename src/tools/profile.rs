//! `hindsight profile RUN`: where a run's time went, from the profile its
//! metrics lines carry (CPU time per process from `/proc`, and the
//! learner's and the replay's own timers per activity), over the whole run
//! or between two of its epochs.

use crate::outputs::{MetricsLine, Profile, read_metrics};
use crate::stats::thousands;
use anyhow::{Context, Result, bail};
use protocol::run_folder::RunFolder;
use std::fmt::Write;
use std::path::Path;

/// The profile between epoch `from` (the run's start when None) and the
/// run's last line, as markdown tables.
pub fn profile(run: &Path, from: Option<u64>) -> Result<String> {
    let path = RunFolder(run).metrics();
    let lines = read_metrics(&path)?;
    let with: Vec<&MetricsLine> = lines.iter().filter(|l| l.profile.is_some()).collect();
    let Some(last) = with.last() else {
        bail!(
            "{} holds no profile (it was written by a version before the profile was measured)",
            path.display()
        );
    };
    // A run begun by a version before the profile was measured: its
    // profile counts from the first line that has one.
    let first_with = with[0];
    let from = match from {
        None if first_with.epoch != lines[0].epoch => Some(first_with.epoch),
        f => f,
    };
    let (start, wall) = match from {
        None => (None, last.wall_s),
        Some(e) => {
            let start = with
                .iter()
                .rfind(|l| l.epoch == e)
                .with_context(|| format!("{} has no epoch {e} with a profile", path.display()))?;
            if start.epoch >= last.epoch {
                bail!("epoch {e} is the run's last: nothing after it to profile");
            }
            (Some(*start), last.wall_s - start.wall_s)
        }
    };
    let p = last.profile.unwrap_or_default();
    let p = start.map_or(p, |s| p.since(s.profile.unwrap_or_default()));
    // A restarted learner may resume a little behind its predecessor.
    let steps = last
        .env_steps
        .saturating_sub(start.map_or(0, |s| s.env_steps));
    let updates = last.updates.saturating_sub(start.map_or(0, |s| s.updates));
    let mut out = String::new();
    let span = match start {
        None => format!("the whole run, to epoch {}", last.epoch),
        Some(s) => format!("epochs {} to {}", s.epoch, last.epoch),
    };
    writeln!(
        out,
        "Profile of {}: {span}, {} env steps and {} updates in {} s of wall clock.\n",
        run.display(),
        thousands(steps as f64),
        thousands(updates as f64),
        thousands(wall.round()),
    )?;
    processes(&mut out, &p, wall)?;
    if last.remote.is_some() {
        writeln!(
            out,
            "Actors on other hosts are not in these rows: their CPU time is their hosts'.\n"
        )?;
    }
    learner(&mut out, &p, wall)?;
    replay(&mut out, &p, wall)?;
    Ok(out)
}

fn share(s: f64, wall: f64) -> String {
    format!("{:.1} %", 100.0 * s / wall.max(1e-9))
}

fn processes(out: &mut String, p: &Profile, wall: f64) -> Result<()> {
    writeln!(
        out,
        "| process | CPU s | cores busy | voluntary switches/s | involuntary switches/s |"
    )?;
    writeln!(out, "|---|---:|---:|---:|---:|")?;
    let mut all = crate::outputs::CpuTime::default();
    for (name, t) in p.cpu.kinds() {
        all = all.plus(t);
        row(out, name, t, wall)?;
    }
    row(out, "all", all, wall)?;
    writeln!(
        out,
        "\nCores busy: CPU seconds per second of wall clock (a process of several \
         threads can pass 1; how long each waited is in its activity table).\n"
    )?;
    Ok(())
}

fn row(out: &mut String, name: &str, t: crate::outputs::CpuTime, wall: f64) -> Result<()> {
    let w = wall.max(1e-9);
    writeln!(
        out,
        "| {name} | {} | {:.2} | {:.0} | {:.0} |",
        thousands(t.cpu_s.round()),
        t.cpu_s / w,
        t.voluntary_switches as f64 / w,
        t.involuntary_switches as f64 / w,
    )?;
    Ok(())
}

fn learner(out: &mut String, p: &Profile, wall: f64) -> Result<()> {
    let l = p.learner;
    let rows = [
        ("waiting for batches (idle)", l.wait_s),
        ("checking batches", l.check_s),
        ("updates: forward, backward, Adam", l.update_s),
        ("Polyak steps of the targets", l.polyak_s),
        ("publishing policy snapshots", l.publish_s),
        ("writing its state and kept policies", l.checkpoint_s),
    ];
    activities(out, "learner activity", &rows, wall)?;
    let inside = l.backward_thread_s + l.adam_thread_s;
    writeln!(
        out,
        "Inside updates, the threads spent {} s in backward passes and {} s in Adam steps \
         (Adam {:.0} % of the two; summed over the threads, as the networks step side by side).\n",
        thousands(l.backward_thread_s.round()),
        thousands(l.adam_thread_s.round()),
        100.0 * l.adam_thread_s / inside.max(1e-9),
    )?;
    Ok(())
}

fn replay(out: &mut String, p: &Profile, wall: f64) -> Result<()> {
    let r = p.replay;
    let rows = [
        ("receiving and checking episodes", r.receive_s),
        ("inserting into the store", r.insert_s),
        ("updating the normaliser", r.normalizer_s),
        (
            "sampling batches (relabelling in the same pass)",
            r.sample_s,
        ),
        ("encoding snapshots", r.snapshot_s),
        ("waiting, nothing to do (idle)", r.idle_s),
    ];
    activities(out, "replay activity", &rows, wall)
}

/// One process's activities as wall seconds and shares of the run's wall
/// clock; what its timers do not cover is "other".
fn activities(out: &mut String, title: &str, rows: &[(&str, f64)], wall: f64) -> Result<()> {
    writeln!(out, "| {title} | wall s | share of wall |")?;
    writeln!(out, "|---|---:|---:|")?;
    for (name, s) in rows {
        writeln!(
            out,
            "| {name} | {} | {} |",
            thousands(s.round()),
            share(*s, wall)
        )?;
    }
    let other = (wall - rows.iter().map(|r| r.1).sum::<f64>()).max(0.0);
    writeln!(
        out,
        "| other (its loop, stats, starting) | {} | {} |\n",
        thousands(other.round()),
        share(other, wall)
    )?;
    Ok(())
}
