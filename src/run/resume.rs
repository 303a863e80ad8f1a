//! What a launch may do with the folder it is given. A new run never goes
//! into a folder that holds one (nothing of it is touched); a resumed run
//! goes on only from files that pass every check its processes would make
//! of them, all made before any process starts, so a damaged file, or one
//! whose counters cannot be true, stops the resume within seconds, named,
//! with the ways on.
//! `metrics.jsonl` and `launches.jsonl` are only ever appended to.

use anyhow::{Context, Result, bail};
use protocol::RunConfig;
use protocol::run_folder::{CONFIG, LAUNCHES, RunFolder};
use protocol::tensorfile::previous_of;
use protocol::transport;
use std::path::Path;

use crate::outputs::{LaunchRecord, MetricsLine, Outcome, Summary};
use crate::run::supervisor::Earlier;

/// The settings a resumed run may change: its budget, to go on further.
const RESUMABLE_KEYS: [&str; 1] = ["run.total_env_steps"];

/// Refuses a new run in a folder that holds a run, before touching any
/// file, and says how to go on with that run or where to start afresh.
pub fn check_fresh(run_dir: &Path) -> Result<()> {
    let f = RunFolder(run_dir);
    let held = [
        f.config(),
        f.metrics(),
        f.launches(),
        f.summary(),
        f.checkpoints(),
    ];
    let Some(found) = held.iter().find(|p| p.exists()) else {
        return Ok(());
    };
    let what = match crate::outputs::read_json::<Summary>(&f.summary()) {
        Ok(s) if s.outcome == Outcome::Finished => {
            format!("a finished run ({} env steps)", s.env_steps)
        }
        Ok(s) if s.outcome == Outcome::Interrupted => "an interrupted run".to_string(),
        Ok(_) => "a failed run".to_string(),
        Err(_) => "a run that did not end (interrupted, or still going)".to_string(),
    };
    bail!(
        "{} holds {what} ({} is there): a new run would overwrite it, so nothing was touched.\n  \
         To go on with it: hindsight launch --resume {}\n  \
         To start afresh: give another --run-dir, or none for a new folder under runs/",
        run_dir.display(),
        found.file_name().unwrap_or_default().to_string_lossy(),
        run_dir.display()
    )
}

/// Reads what a run folder needs to go on: its configuration (with the
/// budget overridden, if asked), its metrics lines, and which launch this
/// is; and checks its learner state and replay snapshot as their processes
/// will. Refuses a folder that is no run, a run still going, a finished one
/// whose budget was not raised, and any damaged or implausible file.
pub(crate) fn resumable(run_dir: &Path, overrides: &[String]) -> Result<(RunConfig, Earlier)> {
    let folder = RunFolder(run_dir);
    let config = folder.config();
    if !config.is_file() {
        bail!(
            "{} has no {CONFIG}: not a run folder to resume",
            run_dir.display()
        );
    }
    for o in overrides {
        let key = o.split('=').next().unwrap_or_default().trim();
        if !RESUMABLE_KEYS.contains(&key) {
            bail!(
                "--set {key}: a resumed run keeps its settings; only {} may change",
                RESUMABLE_KEYS.join(", ")
            );
        }
    }
    let cfg = algos::load(&config.display().to_string(), overrides).with_context(|| {
        format!(
            "cannot resume {}: {} is damaged",
            run_dir.display(),
            config.display()
        )
    })?;
    if !transport::domain_shm_files(&cfg.domain()).is_empty() {
        bail!(
            "the run in {} is still going (its processes are alive): stop it first",
            run_dir.display()
        );
    }
    if let Ok(summary) = crate::outputs::read_json::<Summary>(&folder.summary())
        && summary.outcome == Outcome::Finished
        && summary.env_steps >= cfg.run.total_env_steps
    {
        bail!(
            "the run in {} has finished its budget of {} env steps; raise it to go on (--set run.total_env_steps=N)",
            run_dir.display(),
            cfg.run.total_env_steps
        );
    }
    let metrics = read_lines(&folder.metrics(), metrics_line)?;
    let launches = read_lines(&folder.launches(), launch_record)?;
    check_checkpoints(&cfg, run_dir, &counted(run_dir, metrics.lines.last()))?;
    // Every check passed: only now is anything changed.
    mend(&folder.metrics(), &metrics)?;
    mend(&folder.launches(), &launches)?;
    Ok((
        cfg,
        Earlier {
            launch: launches.lines.len().max(1) as u32,
            lines: metrics.lines,
        },
    ))
}

/// The JSON lines of an append-only file, and how its end is to be mended
/// before lines are appended to it.
#[derive(Debug)]
struct Lines<T> {
    lines: Vec<T>,
    mend: Mend,
}

#[derive(Debug)]
enum Mend {
    Nothing,
    /// A launcher killed mid-write left the last line cut short: cut the
    /// file back to this many bytes (the only change ever made to it).
    CutTo(u64),
    /// The last line is whole but lacks its newline.
    Newline,
}

fn metrics_line(line: &[u8]) -> Option<MetricsLine> {
    MetricsLine::parse(std::str::from_utf8(line).ok()?).ok()
}

fn launch_record(line: &[u8]) -> Option<LaunchRecord> {
    serde_json::from_slice(line).ok()
}

/// Reads an append-only file of JSON lines, each one that `parse` takes.
/// Any line but the last that is not one is damage, refused by line
/// number. Changes nothing: see [`mend`].
fn read_lines<T>(path: &Path, parse: fn(&[u8]) -> Option<T>) -> Result<Lines<T>> {
    let mut out = Lines {
        lines: Vec::new(),
        mend: Mend::Nothing,
    };
    let Ok(bytes) = std::fs::read(path) else {
        return Ok(out);
    };
    let mut start = 0;
    let mut number = 0;
    while start < bytes.len() {
        number += 1;
        let end = bytes[start..].iter().position(|&b| b == b'\n');
        let line = &bytes[start..end.map_or(bytes.len(), |e| start + e)];
        let parsed = parse(line);
        match (parsed, end) {
            (Some(v), Some(e)) => {
                out.lines.push(v);
                start += e + 1;
            }
            (Some(v), None) => {
                out.lines.push(v);
                out.mend = Mend::Newline;
                break;
            }
            (None, None) => {
                out.mend = Mend::CutTo(start as u64);
                break;
            }
            (None, Some(_)) => bail!(
                "cannot resume: {} is damaged: line {number} is not a line the launcher writes; \
                 mend or remove that line, then resume again",
                path.display()
            ),
        }
    }
    Ok(out)
}

/// Mends the end of a file [`read_lines`] read, so appended lines start
/// clean: done only once every check of the resume has passed.
fn mend<T>(path: &Path, lines: &Lines<T>) -> Result<()> {
    use std::io::Write;
    let done = match lines.mend {
        Mend::Nothing => return Ok(()),
        Mend::CutTo(len) => {
            eprintln!(
                "{}: its last line, cut short by the end of the last launch, is dropped",
                path.display()
            );
            std::fs::OpenOptions::new()
                .write(true)
                .open(path)
                .and_then(|f| f.set_len(len).and_then(|()| f.sync_all()))
        }
        Mend::Newline => std::fs::OpenOptions::new()
            .append(true)
            .open(path)
            .and_then(|mut f| f.write_all(b"\n").and_then(|()| f.sync_all())),
    };
    done.with_context(|| format!("cannot mend the end of {}", path.display()))
}

/// The learner state and the replay snapshot, each read and checked as its
/// process will read it, and their counters against what the actors' count
/// allows: at most a few epochs past the last metrics line.
fn check_checkpoints(cfg: &RunConfig, run_dir: &Path, counted: &Counted) -> Result<()> {
    let folder = RunFolder(run_dir);
    let allowed = counted.allowed(cfg);
    let beyond = |path: &Path, steps: u64| -> Result<()> {
        if steps > allowed {
            bail!(
                "{} claims {steps} env steps, but the run's actors had counted {} {}: a forged or damaged counter (or an evaluator that fell far behind)",
                path.display(),
                counted.steps,
                counted.at
            );
        }
        Ok(())
    };
    let state = folder.learner_state();
    let checked = learner::service::check_state(cfg, &state)
        .and_then(|s| s.map_or(Ok(()), |(steps, _)| beyond(&state, steps)));
    if let Err(e) = checked {
        bail!(
            "{}",
            refusal(
                run_dir,
                &state,
                e,
                "the learner state",
                |p| { learner::service::check_state(cfg, p).map(|_| ()) },
                "start the run afresh in another folder (its training is in this one's learner state)"
            )
        );
    }
    let snapshot = folder.replay_snapshot();
    if snapshot.exists() {
        let check = |p: &Path| {
            replay::snapshot::load_for(cfg, p)
                .and_then(|r| beyond(p, r.store.inserted_transitions()))
        };
        if let Err(e) = check(&snapshot) {
            bail!(
                "{}",
                refusal(
                    run_dir,
                    &snapshot,
                    e,
                    "the replay snapshot",
                    check,
                    &format!(
                        "resume without the replay's contents (the learner keeps its training; replay fills again from new episodes): mv {} {}",
                        snapshot.display(),
                        run_dir.join("replay.damaged.safetensors").display()
                    )
                )
            );
        }
    }
    Ok(())
}

/// The most env steps a run's records say its actors took, and where.
struct Counted {
    steps: u64,
    at: &'static str,
}

impl Counted {
    /// What a snapshot or state written after that record may count: three
    /// epochs more (the evaluator writes a line per epoch, a little behind)
    /// and what actors can still deliver.
    fn allowed(&self, cfg: &RunConfig) -> u64 {
        let in_flight = cfg.env_step_ceiling() - cfg.run.total_env_steps;
        self.steps + 3 * cfg.run.epoch_env_steps + in_flight
    }
}

/// The larger of the last metrics line's counts and a summary's (a run
/// that failed, its evaluator gone, counted on after its last line).
fn counted(run_dir: &Path, last: Option<&MetricsLine>) -> Counted {
    let line = last.map_or(0, |l| l.actor_env_steps.max(l.env_steps));
    let summary = crate::outputs::read_json::<Summary>(&RunFolder(run_dir).summary())
        .map_or(0, |s| s.actor_env_steps.max(s.env_steps));
    if summary > line {
        Counted {
            steps: summary,
            at: "by the end of its last launch",
        }
    } else {
        Counted {
            steps: line,
            at: "at its last metrics line",
        }
    }
}

/// Why a resume stops at a damaged `path`, with the ways on: the copy kept
/// before it, where that one passes the same `check`, and `otherwise`.
fn refusal(
    run_dir: &Path,
    path: &Path,
    e: anyhow::Error,
    what: &str,
    check: impl Fn(&Path) -> Result<()>,
    otherwise: &str,
) -> String {
    let prev = previous_of(path);
    let from_prev = if !prev.exists() {
        format!("(there is no copy of {what} before it)")
    } else if let Err(pe) = check(&prev) {
        format!(
            "(the copy before it, {}, is no good either: {pe:#})",
            prev.display()
        )
    } else {
        format!(
            "go on from the copy before it: mv {} {}",
            prev.display(),
            path.display()
        )
    };
    format!(
        "cannot resume {}: {what} is damaged or implausible, and no process was started.\n  {e:#}\n  \
         Ways on, then resume again:\n  - {from_prev}\n  - {otherwise}",
        run_dir.display()
    )
}

/// Adds this launch to the run's `launches.jsonl`: a new file for a run's
/// first launch (its folder held none), appended to for every other.
pub(crate) fn record_launch(run_dir: &Path, earlier: &Earlier) -> Result<()> {
    use std::io::Write;
    let unix_s = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let line = serde_json::to_string(&LaunchRecord {
        launch: earlier.launch,
        unix_s,
        from_epoch: earlier.lines.last().map(|l| l.epoch),
        from_env_steps: earlier.lines.last().map(|l| l.env_steps),
    })?;
    let path = run_dir.join(LAUNCHES);
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .with_context(|| format!("cannot open {}", path.display()))?;
    writeln!(f, "{line}").with_context(|| format!("cannot write {}", path.display()))?;
    f.sync_all()
        .with_context(|| format!("cannot write {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const LINES: &str = "{\"epoch\":1,\"env_steps\":50,\"test_success\":0.1}\n\
                         {\"epoch\":2,\"env_steps\":100,\"test_success\":0.5}\n\
                         {\"epoch\":3,\"env_steps\":150,\"test_success\":0.9,\"final\":true}\n";

    fn scratch(tag: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("hs-resume-{tag}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn a_cut_last_line_is_cut_off_and_the_rest_left_byte_for_byte() {
        let dir = scratch("cut");
        let path = dir.join(protocol::run_folder::METRICS);
        let cut = format!("{LINES}{{\"epoch\": 4, \"env_");
        std::fs::write(&path, &cut).unwrap();
        let lines = read_lines(&path, metrics_line).unwrap();
        assert_eq!(lines.lines.len(), 3);
        // Nothing changes before every check has passed; then only the cut line goes.
        assert_eq!(std::fs::read_to_string(&path).unwrap(), cut);
        mend(&path, &lines).unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), LINES);
        // A whole last line without its newline is kept, and gets one.
        let whole = LINES.trim_end();
        std::fs::write(&path, whole).unwrap();
        let lines = read_lines(&path, metrics_line).unwrap();
        assert_eq!(lines.lines.len(), 3);
        mend(&path, &lines).unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), LINES);
        // A damaged line that is not the last is refused by number.
        std::fs::write(&path, LINES.replace("{\"epoch\":2", "{\"epXch\":2")).unwrap();
        let e = read_lines(&path, metrics_line).unwrap_err().to_string();
        assert!(
            e.contains("line 2 is not a line the launcher writes"),
            "{e}"
        );
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn a_count_may_run_three_epochs_past_the_actors_last_and_a_failed_runs_summary_counts() {
        let cfg = RunConfig::load("push", &[]).unwrap();
        let dir = scratch("counted");
        let line = MetricsLine {
            epoch: 8,
            env_steps: 40_000,
            actor_env_steps: 40_500,
            ..MetricsLine::default()
        };
        let c = counted(&dir, Some(&line));
        assert_eq!((c.steps, c.at), (40_500, "at its last metrics line"));
        let in_flight = cfg.env_step_ceiling() - cfg.run.total_env_steps;
        assert_eq!(
            c.allowed(&cfg),
            40_500 + 3 * cfg.run.epoch_env_steps + in_flight
        );
        // Within the budget's ceiling, but far beyond what the actors took.
        assert!(c.allowed(&cfg) < cfg.env_step_ceiling() / 2);
        std::fs::write(
            dir.join(protocol::run_folder::SUMMARY),
            "{\"outcome\": \"failed\", \"actor_env_steps\": 90000}",
        )
        .unwrap();
        let c = counted(&dir, Some(&line));
        assert_eq!((c.steps, c.at), (90_000, "by the end of its last launch"));
        assert_eq!(counted(&scratch("none"), None).steps, 0);
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn a_new_run_is_refused_where_a_run_lies_and_allowed_in_an_empty_folder() {
        let dir = scratch("fresh");
        check_fresh(&dir).unwrap();
        check_fresh(&dir.join("not-yet")).unwrap();
        std::fs::write(dir.join(protocol::run_folder::METRICS), LINES).unwrap();
        let e = check_fresh(&dir).unwrap_err().to_string();
        assert!(e.contains("a run that did not end"), "{e}");
        assert!(e.contains("metrics.jsonl is there"), "{e}");
        std::fs::write(
            dir.join(protocol::run_folder::SUMMARY),
            "{\"outcome\": \"finished\", \"env_steps\": 150}",
        )
        .unwrap();
        let e = check_fresh(&dir).unwrap_err().to_string();
        assert!(e.contains("a finished run (150 env steps)"), "{e}");
        std::fs::remove_dir_all(dir).unwrap();
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(10_000))]

        /// `metrics.jsonl` cut short or with a byte changed anywhere: read
        /// back as whole lines or refused by line, never a panic, and the
        /// file only ever loses a cut last line.
        #[test]
        fn a_damaged_metrics_file_is_refused_or_read_never_a_panic(
            at in any::<prop::sample::Index>(),
            xor in 1u8..,
            truncate in any::<bool>(),
        ) {
            let dir = scratch("prop");
            let path = dir.join(protocol::run_folder::METRICS);
            let mut bytes = LINES.as_bytes().to_vec();
            let i = at.index(bytes.len());
            if truncate {
                bytes.truncate(i);
            } else {
                bytes[i] ^= xor;
            }
            std::fs::write(&path, &bytes).unwrap();
            if let Ok(lines) = read_lines(&path, metrics_line) {
                prop_assert_eq!(std::fs::read(&path).unwrap(), bytes.clone());
                mend(&path, &lines).unwrap();
                let after = std::fs::read(&path).unwrap();
                // Lost at most a cut last line; gained at most a newline.
                let kept = after.strip_suffix(b"\n").unwrap_or(&after);
                prop_assert!(bytes.starts_with(kept));
                prop_assert!(lines.lines.iter().all(|l| (0.0..=1.0).contains(&l.test_success)));
                prop_assert!(lines.lines.len() <= 3);
                prop_assert!(after.is_empty() || after.ends_with(b"\n"));
            } else {
                prop_assert_eq!(std::fs::read(&path).unwrap(), bytes);
            }
        }
    }
}
