//! `hindsight sweep`: one preset over several seeds, optionally along
//! comparison axes (`replay.strategy=future,none`), one run after another.
//! Each run gets its own folder; a finished run is never run again, so an
//! interrupted sweep goes on where it stopped. After every run the
//! aggregate folder is rewritten from the finished runs: `results.csv`,
//! `results.md` and `curve.png` (mean test success with a band across
//! seeds, one line per configuration).

use crate::outputs::Evaluation;
use crate::outputs::{MetricsLine, Summary, read_json};
use crate::run::curve::{describe, unshown};
use crate::stats::{
    FINAL_EPOCHS, OverSeeds, SMOOTHING, SOLVED, median_if_all, one_per_epoch, range, thousands,
};
use crate::{LaunchOptions, Outcome};
use actor::evaluate::Share;
use anyhow::{Context, Result, bail};
use plot::{Chart, Line};
use protocol::RunConfig;
use protocol::run_folder::RunFolder;
use protocol::tensorfile::write_atomic;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// One configuration of a sweep: its label and the overrides that make it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Variant {
    pub label: String,
    pub overrides: Vec<String>,
}

/// What a sweep runs; kept in the sweep folder as `sweep.json`, so a rerun
/// into the same folder must be the same sweep (more seeds are fine).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    pub preset: String,
    /// Overrides common to every run.
    pub overrides: Vec<String>,
    pub variants: Vec<Variant>,
}

pub struct SweepOptions {
    pub plan: Plan,
    pub seeds: Vec<u64>,
    pub dir: PathBuf,
    pub bin_dir: Option<PathBuf>,
    pub quiet: bool,
    /// Figures draw each seed's 5-epoch moving mean, and say so.
    pub smooth: bool,
    /// Start no run: rewrite the aggregate from the runs already finished.
    pub aggregate_only: bool,
}

/// `key=v1,v2` into its key and values. A comma inside brackets belongs
/// to its value: `learner.hidden=[128,128],[256,256]` is two arrays.
pub fn parse_axis(text: &str) -> Result<(String, Vec<String>)> {
    let Some((key, values)) = text.split_once('=') else {
        bail!("axis {text:?} is not of the form section.key=value1,value2");
    };
    let (mut out, mut depth, mut value) = (Vec::new(), 0i32, String::new());
    for c in values.chars() {
        match c {
            '[' => depth += 1,
            ']' if depth == 0 => bail!("axis {text:?} has unbalanced brackets"),
            ']' => depth -= 1,
            ',' if depth == 0 => {
                out.push(std::mem::take(&mut value).trim().to_string());
                continue;
            }
            _ => {}
        }
        value.push(c);
    }
    out.push(value.trim().to_string());
    if depth != 0 {
        bail!("axis {text:?} has unbalanced brackets");
    }
    let values = out;
    if key.trim().is_empty() || values.iter().any(String::is_empty) {
        bail!("axis {text:?} is not of the form section.key=value1,value2");
    }
    Ok((key.trim().to_string(), values))
}

/// `RUNS/sweep-PRESET`, plus the axes' keys: where a sweep goes unless told.
pub fn default_dir(runs: &Path, preset: &str, axes: &[(String, Vec<String>)]) -> PathBuf {
    let mut name = format!("sweep-{preset}");
    for (key, _) in axes {
        name.push('-');
        name.push_str(key);
    }
    runs.join(name)
}

/// Every combination of the axes' values (one variant without axes).
pub fn variants(axes: &[(String, Vec<String>)]) -> Vec<Variant> {
    let mut out = vec![Variant {
        label: String::new(),
        overrides: Vec::new(),
    }];
    for (key, values) in axes {
        out = out
            .into_iter()
            .flat_map(|v| {
                values.iter().map(move |value| {
                    let set = format!("{key}={value}");
                    Variant {
                        label: if v.label.is_empty() {
                            set.clone()
                        } else {
                            format!("{} {set}", v.label)
                        },
                        overrides: v.overrides.iter().cloned().chain([set]).collect(),
                    }
                })
            })
            .collect();
    }
    out
}

impl Variant {
    /// How tables and logs call it: its label, "base" for a sweep without axes.
    pub fn name(&self) -> &str {
        if self.label.is_empty() {
            "base"
        } else {
            &self.label
        }
    }

    /// Its folder name inside the sweep folder.
    fn folder(&self) -> String {
        if self.label.is_empty() {
            "base".into()
        } else {
            self.label
                .chars()
                .map(|c| {
                    if c.is_ascii_alphanumeric() || "=.,-_".contains(c) {
                        c
                    } else {
                        '_'
                    }
                })
                .collect()
        }
    }
}

impl Plan {
    fn overrides(&self, v: &Variant, seed: u64) -> Vec<String> {
        let mut o = self.overrides.clone();
        o.extend(v.overrides.iter().cloned());
        o.push(format!("run.seed={seed}"));
        o
    }

    pub fn run_dir(&self, dir: &Path, v: &Variant, seed: u64) -> PathBuf {
        dir.join(v.folder()).join(format!("seed-{seed}"))
    }
}

/// A run of the sweep that finished, as the aggregate needs it.
#[derive(Debug, Clone)]
pub struct RunResult {
    pub seed: u64,
    pub final_test_success: f64,
    /// The first epoch closing `SMOOTHING` epochs whose mean reached `SOLVED`.
    pub solved_at: Option<Evaluation>,
    pub evaluations: Vec<Evaluation>,
    /// The final policy scored on many fresh test episodes after the run
    /// (`hindsight evaluate`, `evaluate.json` beside the metrics), if it was.
    pub final_policy: Option<Share>,
}

/// An `evaluate.json`'s overall share (`all`), read back from its counts:
/// its rate and Wilson interval are computed again, not believed. `None`
/// when there is no such file; one that is there but not an evaluation is
/// an error, not a silent gap in a table.
pub fn read_final_policy(path: &Path) -> Result<Option<Share>> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Ok(None);
    };
    let e: actor::evaluate::Evaluation = serde_json::from_str(&text)
        .with_context(|| format!("{} is not an evaluation", path.display()))?;
    let (episodes, successes) = (e.all.episodes, e.all.successes);
    if successes > episodes || episodes == 0 {
        bail!(
            "{}: {successes} successes of {episodes} episodes",
            path.display()
        );
    }
    Ok(Some(Share::of(successes, episodes)))
}

impl RunResult {
    /// A run's figures from its evaluations (one per epoch is kept).
    pub fn new(seed: u64, evaluations: &[Evaluation], final_policy: Option<Share>) -> Self {
        let evaluations = one_per_epoch(evaluations);
        RunResult {
            seed,
            final_test_success: crate::stats::final_test_success(&evaluations).unwrap_or(0.0),
            solved_at: crate::stats::solved_at(&evaluations),
            evaluations,
            final_policy,
        }
    }
}

/// The evaluations in a `metrics.jsonl` (or any file of metrics lines, as
/// the reference's curves are), in file order; `one_per_epoch` makes them a run's.
pub fn read_evaluations(path: &Path) -> Result<Vec<Evaluation>> {
    Ok(crate::outputs::read_metrics(path)?
        .iter()
        .map(MetricsLine::evaluation)
        .collect())
}

/// Reads a finished run's folder; `None` while it has not finished.
pub fn read_run(run_dir: &Path, seed: u64) -> Result<Option<RunResult>> {
    let path = RunFolder(run_dir).summary();
    if !path.exists() {
        return Ok(None);
    }
    if read_json::<Summary>(&path)?.outcome != Outcome::Finished {
        return Ok(None);
    }
    let evaluations = read_evaluations(&RunFolder(run_dir).metrics())?;
    let final_policy = read_final_policy(&run_dir.join(EVALUATE))?;
    Ok(Some(RunResult::new(seed, &evaluations, final_policy)))
}

/// The final policy's score on many fresh test episodes, beside its run
/// (`deploy/results.sh` writes it with `hindsight evaluate`).
pub const EVALUATE: &str = "evaluate.json";

/// Whether a run folder holds a run that was stopped (interrupted, or its
/// launcher or machine went down) after saving its learner's state: such a
/// run goes on with `--resume` rather than from scratch.
fn resumable(run_dir: &Path) -> bool {
    let outcome = read_json::<Summary>(&RunFolder(run_dir).summary())
        .ok()
        .map(|s| s.outcome);
    RunFolder(run_dir).config().is_file()
        && RunFolder(run_dir).learner_state().is_file()
        && matches!(outcome, None | Some(Outcome::Interrupted))
}

/// Where a sweep keeps what a failed attempt at a run left: beside it,
/// `seed-N.failed-1`, `seed-N.failed-2`, … (no aggregate reads those).
fn failed_aside(run_dir: &Path) -> PathBuf {
    let name = run_dir.file_name().unwrap_or_default().to_string_lossy();
    (1..)
        .map(|i| run_dir.with_file_name(format!("{name}.failed-{i}")))
        .find(|p| !p.exists())
        .expect("some name is free")
}

/// Runs every (seed, variant) not yet finished, then writes the aggregate.
pub fn sweep(o: &SweepOptions) -> Result<Outcome> {
    let manifest = check_plan(o)?;
    if o.aggregate_only {
        // Writes the aggregate alone: a folder of published results
        // (docs/results/NAME) gets no manifest.
        print!("{}", aggregate(o)?);
        return Ok(Outcome::Finished);
    }
    write_atomic(
        &manifest,
        (serde_json::to_string_pretty(&o.plan)? + "\n").as_bytes(),
    )?;

    let total = o.seeds.len() * o.plan.variants.len();
    let mut done = 0;
    let mut failed = Vec::new();
    for &seed in &o.seeds {
        for v in &o.plan.variants {
            done += 1;
            let name = format!("{} seed {seed}", v.name());
            let Some(launch) = next_launch(o, v, seed, &format!("[{done}/{total}] {name}"))? else {
                continue;
            };
            match crate::launch(&launch)?.0 {
                Outcome::Finished => {}
                Outcome::Interrupted => {
                    aggregate(o)?;
                    println!("sweep interrupted; finished runs are kept, a rerun skips them");
                    return Ok(Outcome::Interrupted);
                }
                Outcome::Failed => failed.push(name),
            }
            aggregate(o)?;
        }
    }
    let table = aggregate(o)?;
    print!("{table}");
    if failed.is_empty() {
        Ok(Outcome::Finished)
    } else {
        eprintln!("runs that failed (see their logs/): {}", failed.join(", "));
        Ok(Outcome::Failed)
    }
}

/// Every configuration resolved and the folder's manifest (if any) this
/// sweep's, before the first run starts; the manifest's path.
fn check_plan(o: &SweepOptions) -> Result<PathBuf> {
    if o.seeds.is_empty() {
        bail!("--seeds lists no seed");
    }
    // Every configuration must resolve before the first run starts.
    for v in &o.plan.variants {
        algos::load(&o.plan.preset, &o.plan.overrides(v, o.seeds[0]))
            .with_context(|| format!("configuration {:?}", v.name()))?;
    }
    std::fs::create_dir_all(&o.dir)
        .with_context(|| format!("cannot create {}", o.dir.display()))?;
    let manifest = o.dir.join("sweep.json");
    if let Ok(text) = std::fs::read_to_string(&manifest) {
        let old: Plan = serde_json::from_str(&text)
            .with_context(|| format!("{} is not a sweep manifest", manifest.display()))?;
        if old != o.plan {
            bail!(
                "{} holds another sweep (preset {}, overrides {:?}, {} configurations): give another --dir",
                o.dir.display(),
                old.preset,
                old.overrides,
                old.variants.len()
            );
        }
    }
    Ok(manifest)
}

/// How seed `seed` of configuration `v` is to be launched: None when it
/// finished before; resumed where it was stopped after saving its state;
/// afresh otherwise, what an earlier attempt left kept aside.
fn next_launch(
    o: &SweepOptions,
    v: &Variant,
    seed: u64,
    name: &str,
) -> Result<Option<LaunchOptions>> {
    let run_dir = o.plan.run_dir(&o.dir, v, seed);
    if read_run(&run_dir, seed)?.is_some() {
        println!("{name}: finished before, skipped");
        return Ok(None);
    }
    let resume = resumable(&run_dir);
    if run_dir.exists() && !resume {
        // What a failed run, or one stopped before it saved anything,
        // left: kept aside (its logs say why), and the run starts afresh.
        let aside = failed_aside(&run_dir);
        std::fs::rename(&run_dir, &aside)
            .with_context(|| format!("cannot move {} aside", run_dir.display()))?;
        println!(
            "  what an earlier attempt left is kept in {}",
            aside.display()
        );
    }
    println!(
        "{name}: {}{}",
        run_dir.display(),
        if resume { " (resumed)" } else { "" }
    );
    Ok(Some(LaunchOptions {
        preset: o.plan.preset.clone(),
        // A resumed run keeps the settings in its folder (this plan's).
        overrides: if resume {
            Vec::new()
        } else {
            o.plan.overrides(v, seed)
        },
        run_dir: Some(run_dir),
        runs_root: o.dir.clone(),
        bin_dir: o.bin_dir.clone(),
        quiet: o.quiet,
        resume,
        head: None,
    }))
}

/// The figures of one configuration across its finished seeds.
#[derive(Debug, Clone)]
pub struct Aggregate {
    pub label: String,
    pub runs: Vec<RunResult>,
}

impl Aggregate {
    pub fn finals(&self) -> Vec<f64> {
        self.runs.iter().map(|r| r.final_test_success).collect()
    }

    /// Each seed's value of a solved-at figure (None: never solved).
    fn to_solve(&self, f: impl Fn(&Evaluation) -> f64) -> Vec<Option<f64>> {
        self.runs
            .iter()
            .map(|r| r.solved_at.as_ref().map(&f))
            .collect()
    }

    fn solving(&self) -> usize {
        self.runs.iter().filter(|r| r.solved_at.is_some()).count()
    }

    /// "1: 0.996, 2: 1.000": every seed's final figure.
    fn per_seed_finals(&self) -> String {
        per_seed(&self.runs, |r| Some(format!("{:.3}", r.final_test_success)))
    }

    /// The median over seeds when every seed solved, else each seed's.
    fn solve_cell(&self, f: impl Fn(&Evaluation) -> f64, show: impl Fn(f64) -> String) -> String {
        let v = self.to_solve(&f);
        match median_if_all(&v) {
            Some(m) if v.len() > 1 => format!("median {}", show(m)),
            Some(m) => show(m),
            None if self.solving() == 0 => "never".into(),
            None => per_seed(&self.runs, |r| {
                Some(r.solved_at.as_ref().map_or("never".into(), |e| show(f(e))))
            }),
        }
    }

    fn final_policy_cell(&self) -> String {
        if self.runs.iter().all(|r| r.final_policy.is_none()) {
            return "—".into();
        }
        per_seed(&self.runs, |r| {
            Some(r.final_policy.as_ref().map_or("—".into(), |p| {
                format!(
                    "{:.3} [{:.3}, {:.3}]",
                    p.success, p.interval_95[0], p.interval_95[1]
                )
            }))
        })
    }

    fn csv_row(&self) -> String {
        let finals = self.finals();
        let over = OverSeeds::of(&finals);
        let (lo, hi) = range(&finals).unzip();
        let num =
            |v: Option<f64>, digits: usize| v.map(|x| format!("{x:.digits$}")).unwrap_or_default();
        let ci = |v: &Option<(f64, (f64, f64))>| {
            [
                num(v.map(|c| c.0), 4),
                num(v.map(|c| c.1.0), 4),
                num(v.map(|c| c.1.1), 4),
            ]
            .join(",")
        };
        let seeds = |f: &dyn Fn(&RunResult) -> String| {
            self.runs
                .iter()
                .map(|r| format!("{}:{}", r.seed, f(r)))
                .collect::<Vec<_>>()
                .join(";")
        };
        let steps = self.to_solve(|e| e.env_steps as f64);
        format!(
            "\"{}\",{},{},{},{},{},{},{},{},{},{},{},{},{}",
            self.label,
            self.runs.len(),
            seeds(&|r| format!("{:.4}", r.final_test_success)),
            num(lo, 4),
            num(hi, 4),
            ci(&over.mean),
            ci(&over.iqm),
            self.solving(),
            seeds(&|r| r
                .solved_at
                .map(|e| e.env_steps.to_string())
                .unwrap_or_default()),
            num(median_if_all(&steps), 0),
            num(median_if_all(&self.to_solve(|e| e.updates as f64)), 0),
            num(median_if_all(&self.to_solve(|e| e.wall_s)), 1),
            seeds(&|r| r
                .final_policy
                .as_ref()
                .map(|p| format!("{:.4}", p.success))
                .unwrap_or_default()),
            seeds(&|r| r
                .final_policy
                .as_ref()
                .map(|p| format!("{:.4}-{:.4}", p.interval_95[0], p.interval_95[1]))
                .unwrap_or_default()),
        )
    }

    /// One table row: | label | seeds | per seed | across seeds | solving |
    /// env steps to solve | updates | wall clock | final policy |.
    pub fn md_row(&self) -> String {
        if self.runs.is_empty() {
            return format!("| {} | 0 | — | — | — | — | — | — | — |", self.label);
        }
        format!(
            "| {} | {} | {} | {} | {} of {} | {} | {} | {} | {} |",
            self.label,
            self.runs.len(),
            self.per_seed_finals(),
            OverSeeds::of(&self.finals()).aggregate(3),
            self.solving(),
            self.runs.len(),
            self.solve_cell(|e| e.env_steps as f64, thousands),
            self.solve_cell(|e| e.updates as f64, thousands),
            self.solve_cell(|e| e.wall_s, |s| format!("{} s", thousands(s))),
            self.final_policy_cell(),
        )
    }
}

/// "1: a, 2: b": one value per seed, `f`'s None shown as "—".
fn per_seed(runs: &[RunResult], f: impl Fn(&RunResult) -> Option<String>) -> String {
    runs.iter()
        .map(|r| format!("{}: {}", r.seed, f(r).unwrap_or_else(|| "—".into())))
        .collect::<Vec<_>>()
        .join(", ")
}

/// What a table's figures mean, said once above every table.
pub fn table_legend() -> String {
    format!(
        "Final test success: the mean test success of a seed's last {FINAL_EPOCHS} epochs (fresh test episodes each epoch), every seed's shown. Across seeds: with {min} seeds or more, the mean and the interquartile mean (IQM), each with a 95 % percentile bootstrap interval over seeds; with fewer, the range only. Solved: the first epoch at which the {SMOOTHING}-epoch moving mean of test success is ≥ {SOLVED}; env steps, updates and wall clock to it are a median over seeds only when every seed solved, else each seed's. Final policy: the run's last policy on fresh test episodes after the run (`hindsight evaluate`), with its 95 % Wilson interval.",
        min = crate::stats::MIN_SEEDS_FOR_INTERVAL,
    )
}

/// The header of a table of `Aggregate::md_row`s, its first column named `first`.
pub fn table_header(first: &str) -> String {
    format!(
        "| {first} | seeds | final test success per seed | across seeds | seeds solving | env steps to solve | updates to solve | wall clock to solve | final policy per seed (95 % interval) |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- |\n"
    )
}

/// Reads every finished run of the sweep's seeds, per configuration.
pub fn collect(o: &SweepOptions) -> Result<Vec<Aggregate>> {
    let mut out = Vec::new();
    for v in &o.plan.variants {
        let mut runs = Vec::new();
        for &seed in &o.seeds {
            if let Some(r) = read_run(&o.plan.run_dir(&o.dir, v, seed), seed)? {
                runs.push(r);
            }
        }
        out.push(Aggregate {
            label: v.name().to_string(),
            runs,
        });
    }
    Ok(out)
}

const CSV_HEADER: &str = "configuration,seeds,final_test_success_per_seed,final_test_success_min,final_test_success_max,final_test_success_mean,final_test_success_mean_ci95_low,final_test_success_mean_ci95_high,final_test_success_iqm,final_test_success_iqm_ci95_low,final_test_success_iqm_ci95_high,seeds_solving,env_steps_to_solve_per_seed,median_env_steps_to_solve,median_updates_to_solve,median_wall_s_to_solve,final_policy_success_per_seed,final_policy_wilson95_per_seed";

fn markdown(plan: &Plan, seeds: &[String], aggs: &[Aggregate]) -> String {
    let mut md = format!(
        "# Sweep: preset `{}`{}\n\n{}\n\n{}",
        plan.preset,
        if plan.overrides.is_empty() {
            String::new()
        } else {
            format!(" with `{}`", plan.overrides.join(" "))
        },
        table_legend(),
        table_header("configuration"),
    );
    for a in aggs {
        let _ = writeln!(md, "{}", a.md_row());
    }
    let _ = writeln!(
        md,
        "\nSeeds asked for: {}. Raw data: each run's `metrics.jsonl` and `summary.json` in `CONFIGURATION/seed-N/`.",
        seeds.join(", ")
    );
    md
}

/// Writes `aggregate/results.csv`, `results.md` and `curve.png`; returns the table.
pub fn aggregate(o: &SweepOptions) -> Result<String> {
    let aggs = collect(o)?;
    let dir = o.dir.join("aggregate");
    std::fs::create_dir_all(&dir)?;
    let cfg = RunConfig::load(
        &o.plan.preset,
        &o.plan.overrides(&o.plan.variants[0], o.seeds[0]),
    )?;
    let seeds: Vec<String> = o.seeds.iter().map(u64::to_string).collect();
    let mut csv = format!("{CSV_HEADER}\n");
    for a in &aggs {
        let _ = writeln!(csv, "{}", a.csv_row());
    }
    let md = markdown(&o.plan, &seeds, &aggs);
    write_atomic(&dir.join("results.csv"), csv.as_bytes())?;
    write_atomic(&dir.join("results.md"), md.as_bytes())?;
    draw_mean_curves(
        &aggs,
        &cfg,
        o,
        &seeds,
        &dir.join(protocol::run_folder::CURVE),
    )?;
    Ok(md)
}

/// One method's lines on a figure: each seed's test success as a thin
/// pale line (no legend entry), the mean over seeds per epoch bold, and,
/// from `MIN_SEEDS_FOR_INTERVAL` seeds on, the 95 % bootstrap interval of
/// that mean as a band. `smooth`: every seed's curve is its
/// `SMOOTHING`-epoch moving mean first.
pub fn seed_lines(
    label: String,
    colour: plot::Rgb,
    runs: &[&[Evaluation]],
    smooth: bool,
) -> Vec<Line> {
    let curve = |evals: &[Evaluation]| -> Vec<(u64, f64, f64)> {
        let ys: Vec<f64> = if smooth {
            crate::stats::moving_mean(evals)
        } else {
            evals.iter().map(|e| e.test_success).collect()
        };
        evals
            .iter()
            .zip(ys)
            .map(|(e, y)| (e.epoch, e.env_steps as f64, y))
            .collect()
    };
    let mut lines = Vec::new();
    let mut by_epoch: BTreeMap<u64, Vec<(f64, f64)>> = BTreeMap::new();
    for evals in runs {
        let c = curve(evals);
        if runs.len() > 1 {
            let mut thin = Line::new("", colour, c.iter().map(|p| (p.1, p.2)).collect());
            thin.width = 1;
            thin.opacity = 0.35;
            lines.push(thin);
        }
        for (epoch, x, y) in c {
            by_epoch.entry(epoch).or_default().push((x, y));
        }
    }
    let mut bold = Line::new(label, colour, Vec::new());
    bold.width = if runs.len() > 1 { 3 } else { 2 };
    let banded = runs.len() >= crate::stats::MIN_SEEDS_FOR_INTERVAL;
    for v in by_epoch.values() {
        // An epoch only some seeds reached (a run still going, a shorter
        // budget) would make the mean jump: the bold line ends with the first.
        if v.len() < runs.len() {
            break;
        }
        let x = crate::stats::mean(&v.iter().map(|p| p.0).collect::<Vec<_>>());
        let ys: Vec<f64> = v.iter().map(|p| p.1).collect();
        bold.points.push((x, crate::stats::mean(&ys)));
        if banded {
            let (lo, hi) = crate::stats::stratified_bootstrap(&[&ys], crate::stats::mean);
            bold.band.push((x, lo, hi));
        }
    }
    lines.push(bold);
    lines
}

/// What a figure of `seed_lines` shows, for its y axis.
pub fn seed_lines_caption(smooth: bool, most_seeds: usize) -> String {
    format!(
        "test success{}; thin: a seed, bold: mean{}",
        if smooth {
            format!(" ({SMOOTHING}-epoch moving mean)")
        } else {
            String::new()
        },
        if most_seeds >= crate::stats::MIN_SEEDS_FOR_INTERVAL {
            ", band: its 95 % interval"
        } else {
            ""
        }
    )
}

/// The seeds a figure draws: those asked for, or, while some have not
/// finished, the finished ones and the ones asked for.
fn seeds_drawn(aggs: &[Aggregate], asked: &[String]) -> String {
    let mut done: Vec<u64> = aggs
        .iter()
        .flat_map(|a| a.runs.iter().map(|r| r.seed))
        .collect();
    done.sort_unstable();
    done.dedup();
    let done: Vec<String> = done.iter().map(u64::to_string).collect();
    let mut all = asked.to_vec();
    all.sort_by_key(|s| s.parse::<u64>().unwrap_or(u64::MAX));
    if done == all {
        asked.join(", ")
    } else {
        format!("{} finished of {}", done.join(", "), asked.join(", "))
    }
}

/// The overrides of a configuration that set its panel: all but the
/// strategy, which is what a panel compares.
fn panel_key(v: &Variant) -> Vec<String> {
    v.overrides
        .iter()
        .filter(|o| !o.starts_with("replay.strategy="))
        .cloned()
        .collect()
}

/// Mean test success per configuration, each seed thin under it: one
/// panel, or with axes other than the strategy a panel per setting of them
/// (bit flipping: a panel per n), each spanning its own budget.
/// A configuration's label in its panel: what sets it apart there.
fn line_label(plan: &Plan, cfg: &RunConfig, panel: &[String], v: &Variant) -> String {
    if plan.variants.len() == 1 {
        return describe(cfg);
    }
    let own: Vec<&str> = v
        .overrides
        .iter()
        .filter(|o| !panel.contains(o))
        .map(String::as_str)
        .collect();
    if own.is_empty() {
        v.name().to_string()
    } else {
        own.join(" ")
    }
}

/// The sweep figure's title: what was trained, by which axes, which seeds,
/// and the settings no panel shows.
fn figure_title(plan: &Plan, cfg: &RunConfig, seeds: &str) -> String {
    let title = if plan.variants.len() == 1 {
        format!("{}, seeds {seeds}", describe(cfg))
    } else {
        let by: Vec<&str> = plan.variants[0]
            .overrides
            .iter()
            .filter_map(|o| o.split_once('=').map(|(k, _)| k))
            .filter(|k| !k.starts_with("run."))
            .collect();
        format!("{} by {}, seeds {seeds}", cfg.env.kind, by.join(", "))
    };
    let unshown = unshown(&plan.overrides);
    if unshown.is_empty() {
        title
    } else {
        format!("{title}; {}", unshown.join(" "))
    }
}

fn draw_mean_curves(
    aggs: &[Aggregate],
    cfg: &RunConfig,
    o: &SweepOptions,
    seeds: &[String],
    out: &Path,
) -> Result<()> {
    let plan = &o.plan;
    let mut keys: Vec<Vec<String>> = Vec::new();
    for v in &plan.variants {
        let k = panel_key(v);
        if !keys.contains(&k) {
            keys.push(k);
        }
    }
    let most_seeds = aggs.iter().map(|a| a.runs.len()).max().unwrap_or(0);
    let mut charts = Vec::new();
    for key in &keys {
        let members: Vec<(&Variant, &Aggregate)> = plan
            .variants
            .iter()
            .zip(aggs)
            .filter(|(v, _)| &panel_key(v) == key)
            .collect();
        let labels: Vec<String> = members
            .iter()
            .map(|(v, _)| line_label(plan, cfg, key, v))
            .collect();
        let colours =
            plot::method_colour_of(&labels.iter().map(String::as_str).collect::<Vec<_>>());
        let mut lines = Vec::new();
        // Configurations with no finished run yet draw nothing (and get no legend entry).
        for (((_, a), label), colour) in members.iter().zip(labels).zip(colours) {
            if a.runs.is_empty() {
                continue;
            }
            let runs: Vec<&[Evaluation]> =
                a.runs.iter().map(|r| r.evaluations.as_slice()).collect();
            lines.extend(seed_lines(label, colour, &runs, o.smooth));
        }
        let panel_cfg = RunConfig::load(&plan.preset, &plan.overrides(members[0].0, o.seeds[0]))?;
        let shown: Vec<&str> = key
            .iter()
            .filter(|k| !k.starts_with("run."))
            .map(String::as_str)
            .collect();
        charts.push(Chart {
            title: shown.join(" "),
            x_label: "environment steps".into(),
            y_label: seed_lines_caption(o.smooth, most_seeds),
            x_range: (0.0, panel_cfg.run.total_env_steps as f64),
            y_range: (0.0, 1.0),
            lines,
            size: if keys.len() == 1 {
                (760, 440)
            } else {
                (420, 300)
            },
        });
    }
    let title = figure_title(plan, cfg, &seeds_drawn(aggs, seeds));
    if charts.len() == 1 {
        let mut chart = charts.pop().expect("one chart");
        chart.title = title;
        plot::draw_chart(&chart, out)
    } else {
        plot::draw_panels(&title, &charts, 4, out)
    }
}

/// The HER paper's Fig. 1 as a sweep: bit flipping with and without HER
/// for each number of bits, a budget of `steps_per_bit * n` env steps each.
pub fn bits_plan(preset: &str, overrides: &[String], bits: &[usize], steps_per_bit: u64) -> Plan {
    let mut variants = Vec::new();
    for strategy in ["future", "none"] {
        for &n in bits {
            let budget = steps_per_bit * n as u64;
            variants.push(Variant {
                label: format!("replay.strategy={strategy} env.bits={n}"),
                overrides: vec![
                    format!("replay.strategy={strategy}"),
                    format!("env.bits={n}"),
                    format!("run.total_env_steps={budget}"),
                    // 20 evaluations a run: the last 5 make its final figure.
                    format!("run.epoch_env_steps={}", (budget / 20).max(1)),
                ],
            });
        }
    }
    Plan {
        preset: preset.to_string(),
        overrides: overrides.to_vec(),
        variants,
    }
}

/// Final test success against the number of bits, one line per strategy
/// (each seed's a pale dot, the mean bold; from enough seeds a bootstrap
/// band), into `aggregate/bits.png` and `aggregate/bits.csv`.
pub fn draw_bits_figure(o: &SweepOptions, bits: &[usize], steps_per_bit: u64) -> Result<()> {
    let aggs = collect(o)?;
    let dir = o.dir.join("aggregate");
    std::fs::create_dir_all(&dir)?;
    let mut csv = String::from(
        "strategy,bits,budget_env_steps,seeds,final_test_success_per_seed,final_test_success_min,final_test_success_max,final_test_success_mean,final_test_success_mean_ci95_low,final_test_success_mean_ci95_high\n",
    );
    let mut lines = Vec::new();
    let labels = ["DQN + HER (future)", "DQN"];
    let colours = plot::method_colour_of(&labels);
    let mut most_seeds = 0;
    for (k, strategy) in ["future", "none"].iter().enumerate() {
        let mut line = Line::new(labels[k], colours[k], Vec::new());
        line.dots = true;
        let mut seeds = Line::new("", colours[k], Vec::new());
        seeds.dots = true;
        seeds.width = 0;
        seeds.opacity = 0.35;
        for (&n, a) in bits.iter().zip(&aggs[k * bits.len()..(k + 1) * bits.len()]) {
            let finals = a.finals();
            let Some((lo, hi)) = range(&finals) else {
                continue;
            };
            most_seeds = most_seeds.max(finals.len());
            let over = OverSeeds::of(&finals);
            let m = crate::stats::mean(&finals);
            line.points.push((n as f64, m));
            seeds.points.extend(finals.iter().map(|&f| (n as f64, f)));
            if let Some((_, (l, h))) = over.mean {
                line.band.push((n as f64, l, h));
            }
            let ci = over
                .mean
                .map(|(_, (l, h))| format!("{l:.4},{h:.4}"))
                .unwrap_or_else(|| ",".into());
            let per_seed: Vec<String> = a
                .runs
                .iter()
                .map(|r| format!("{}:{:.4}", r.seed, r.final_test_success))
                .collect();
            let _ = writeln!(
                csv,
                "{strategy},{n},{},{},{},{lo:.4},{hi:.4},{m:.4},{ci}",
                steps_per_bit * n as u64,
                finals.len(),
                per_seed.join(";"),
            );
        }
        // A band only where every n has one, or the polygon folds.
        if line.band.len() != line.points.len() {
            line.band.clear();
        }
        lines.push(seeds);
        lines.push(line);
    }
    write_atomic(&dir.join("bits.csv"), csv.as_bytes())?;
    let seeds: Vec<String> = o.seeds.iter().map(u64::to_string).collect();
    let chart = Chart {
        title: format!(
            "Bit flipping: final test success, {} env steps per bit, seeds {}",
            plot::short_number(steps_per_bit as f64),
            seeds.join(", ")
        ),
        x_label: "number of bits n".into(),
        y_label: format!(
            "final test success; pale: a seed, bold: mean{}",
            if most_seeds >= crate::stats::MIN_SEEDS_FOR_INTERVAL {
                ", band: its 95 % interval"
            } else {
                ""
            }
        ),
        x_range: (0.0, *bits.iter().max().unwrap_or(&50) as f64 + 2.0),
        y_range: (0.0, 1.0),
        lines,
        size: (760, 440),
    };
    plot::draw_chart(&chart, &dir.join("bits.png"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axes_multiply_into_labelled_variants() {
        let axes = vec![
            parse_axis("replay.strategy=future,none").unwrap(),
            parse_axis("env.bits=5,10").unwrap(),
        ];
        let v = variants(&axes);
        assert_eq!(v.len(), 4);
        assert_eq!(v[0].label, "replay.strategy=future env.bits=5");
        assert_eq!(v[3].overrides, vec!["replay.strategy=none", "env.bits=10"]);
        assert_eq!(v[0].folder(), "replay.strategy=future_env.bits=5");
        assert_eq!(variants(&[]).len(), 1);
        assert!(parse_axis("replay.strategy").is_err());
        assert!(parse_axis("replay.strategy=future,").is_err());
        let (key, values) = parse_axis("learner.hidden=[128, 128],[256,256,256]").unwrap();
        assert_eq!(key, "learner.hidden");
        assert_eq!(values, ["[128, 128]", "[256,256,256]"]);
        assert!(parse_axis("learner.hidden=[128,128").is_err());
        assert!(parse_axis("learner.hidden=1],[2").is_err());
    }

    #[test]
    fn a_figure_names_only_the_seeds_that_finished() {
        let agg = |seeds: &[u64]| Aggregate {
            label: "base".into(),
            runs: seeds
                .iter()
                .map(|&seed| RunResult::new(seed, &[], None))
                .collect(),
        };
        let asked = ["2".to_string(), "1".to_string()];
        assert_eq!(seeds_drawn(&[agg(&[1, 2])], &asked), "2, 1");
        assert_eq!(seeds_drawn(&[agg(&[1])], &asked), "1 finished of 2, 1");
        assert_eq!(seeds_drawn(&[agg(&[1]), agg(&[2])], &asked), "2, 1");
    }
}
