//! `hindsight sweep`: one preset over several seeds, optionally along
//! comparison axes (`replay.strategy=future,none`), one run after another.
//! Each run gets its own folder; a finished run is never run again, so an
//! interrupted sweep goes on where it stopped. After every run the
//! aggregate folder is rewritten from the finished runs: `results.csv`,
//! `results.md` and `curve.png` (mean test success with a band across
//! seeds, one line per configuration).

use crate::curve::{describe, unshown};
use crate::metrics::{Evaluation, SOLVED};
use crate::{LaunchOptions, Outcome};
use anyhow::{Context, Result, bail};
use plot::{Chart, Line, PALETTE};
use protocol::RunConfig;
use protocol::run_folder::RunFolder;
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
    /// Start no run: rewrite the aggregate from the runs already finished.
    pub aggregate_only: bool,
}

/// `key=v1,v2` into its key and values.
pub fn parse_axis(text: &str) -> Result<(String, Vec<String>)> {
    let Some((key, values)) = text.split_once('=') else {
        bail!("axis {text:?} is not of the form section.key=value1,value2");
    };
    let values: Vec<String> = values.split(',').map(|v| v.trim().to_string()).collect();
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
    pub first_solved: Option<Evaluation>,
    pub evaluations: Vec<Evaluation>,
}

/// The evaluations in a `metrics.jsonl` (or any file of JSON lines with its
/// `epoch`, `env_steps`, `updates`, `wall_s`, `test_success` keys).
pub fn read_evaluations(path: &Path) -> Result<Vec<Evaluation>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut evaluations = Vec::new();
    for (i, line) in text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
    {
        let m: serde_json::Value = serde_json::from_str(line)
            .with_context(|| format!("line {} of {} is not JSON", i + 1, path.display()))?;
        evaluations.push(Evaluation {
            epoch: m["epoch"].as_u64().unwrap_or(0),
            env_steps: m["env_steps"].as_u64().unwrap_or(0),
            updates: m["updates"].as_u64().unwrap_or(0),
            wall_s: m["wall_s"].as_f64().unwrap_or(0.0),
            test_success: m["test_success"].as_f64().unwrap_or(0.0),
        });
    }
    Ok(evaluations)
}

/// Reads a finished run's folder; `None` while it has not finished.
pub fn read_run(run_dir: &Path, seed: u64) -> Result<Option<RunResult>> {
    let Ok(text) = std::fs::read_to_string(RunFolder(run_dir).summary()) else {
        return Ok(None);
    };
    let summary: serde_json::Value = serde_json::from_str(&text)
        .with_context(|| format!("{} is not JSON", RunFolder(run_dir).summary().display()))?;
    if summary["outcome"] != "finished" {
        return Ok(None);
    }
    let evaluations = read_evaluations(&RunFolder(run_dir).metrics())?;
    Ok(Some(RunResult {
        seed,
        final_test_success: crate::metrics::final_test_success(&evaluations).unwrap_or(0.0),
        first_solved: crate::metrics::first_solved(&evaluations),
        evaluations,
    }))
}

/// Whether a run folder holds a run that was stopped (interrupted, or its
/// launcher or machine went down) after saving its learner's state: such a
/// run goes on with `--resume` rather than from scratch.
fn resumable(run_dir: &Path) -> bool {
    let outcome = std::fs::read_to_string(RunFolder(run_dir).summary())
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .map(|s| s["outcome"].as_str().unwrap_or_default().to_string());
    RunFolder(run_dir).config().is_file()
        && RunFolder(run_dir).learner_state().is_file()
        && matches!(outcome.as_deref(), None | Some("interrupted"))
}

/// Runs every (seed, variant) not yet finished, then writes the aggregate.
pub fn sweep(o: &SweepOptions) -> Result<Outcome> {
    if o.seeds.is_empty() {
        bail!("--seeds lists no seed");
    }
    // Every configuration must resolve before the first run starts.
    for v in &o.plan.variants {
        RunConfig::load(&o.plan.preset, &o.plan.overrides(v, o.seeds[0]))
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
    std::fs::write(&manifest, serde_json::to_string_pretty(&o.plan)? + "\n")?;
    if o.aggregate_only {
        print!("{}", aggregate(o)?);
        return Ok(Outcome::Finished);
    }

    let total = o.seeds.len() * o.plan.variants.len();
    let mut done = 0;
    let mut failed = Vec::new();
    for &seed in &o.seeds {
        for v in &o.plan.variants {
            done += 1;
            let run_dir = o.plan.run_dir(&o.dir, v, seed);
            let name = format!("{} seed {seed}", v.name());
            if read_run(&run_dir, seed)?.is_some() {
                println!("[{done}/{total}] {name}: finished before, skipped");
                continue;
            }
            let resume = resumable(&run_dir);
            if run_dir.exists() && !resume {
                // What a failed run, or one stopped before it saved
                // anything, left: start that run afresh.
                std::fs::remove_dir_all(&run_dir)
                    .with_context(|| format!("cannot clear {}", run_dir.display()))?;
            }
            println!(
                "[{done}/{total}] {name}: {}{}",
                run_dir.display(),
                if resume { " (resumed)" } else { "" }
            );
            let launch = LaunchOptions {
                preset: o.plan.preset.clone(),
                // A resumed run keeps the settings in its folder (this plan's).
                overrides: if resume {
                    Vec::new()
                } else {
                    o.plan.overrides(v, seed)
                },
                run_dir: Some(run_dir.clone()),
                runs_root: o.dir.clone(),
                bin_dir: o.bin_dir.clone(),
                quiet: o.quiet,
                resume,
                head: None,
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

    /// Median over seeds of a first-≥-0.9 figure; a seed that never got
    /// there counts as later than any that did (so "never" when most did not).
    fn median_to_solved(&self, f: impl Fn(&Evaluation) -> f64) -> Option<f64> {
        let mut v: Vec<f64> = self
            .runs
            .iter()
            .map(|r| r.first_solved.as_ref().map(&f).unwrap_or(f64::INFINITY))
            .collect();
        median(&mut v).filter(|m| m.is_finite())
    }
}

pub fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

pub fn median(v: &mut [f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    })
}

/// Half-width of the 95 % confidence interval of the mean (Student's t),
/// `None` for fewer than two values.
pub fn ci95(v: &[f64]) -> Option<f64> {
    const T975: [f64; 30] = [
        12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160,
        2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056,
        2.052, 2.048, 2.045, 2.042,
    ];
    let n = v.len();
    if n < 2 {
        return None;
    }
    let m = mean(v);
    let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1) as f64;
    let t = T975.get(n - 2).copied().unwrap_or(1.96);
    Some(t * (var / n as f64).sqrt())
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

fn fmt_opt(v: Option<f64>, f: impl Fn(f64) -> String) -> String {
    v.map(f).unwrap_or_else(|| "never".into())
}

/// Lowest and highest of `v` (infinities when empty).
fn range(v: &[f64]) -> (f64, f64) {
    v.iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &x| {
            (l.min(x), h.max(x))
        })
}

/// One configuration's figures across its finished seeds.
struct Figures {
    finals: Vec<f64>,
    solved: usize,
    steps: Option<f64>,
    updates: Option<f64>,
    wall: Option<f64>,
}

impl Aggregate {
    fn figures(&self) -> Figures {
        Figures {
            finals: self.finals(),
            solved: self
                .runs
                .iter()
                .filter(|r| r.first_solved.is_some())
                .count(),
            steps: self.median_to_solved(|e| e.env_steps as f64),
            updates: self.median_to_solved(|e| e.updates as f64),
            wall: self.median_to_solved(|e| e.wall_s),
        }
    }

    fn csv_row(&self) -> String {
        let f = self.figures();
        let (lo, hi) = range(&f.finals);
        let some = !f.finals.is_empty();
        let num =
            |v: Option<f64>, digits: usize| v.map(|x| format!("{x:.digits$}")).unwrap_or_default();
        let per_seed: Vec<String> = self
            .runs
            .iter()
            .map(|r| format!("{}:{:.3}", r.seed, r.final_test_success))
            .collect();
        format!(
            "\"{}\",{},{},{},{},{},{},{},{},{},{}",
            self.label,
            self.runs.len(),
            num(some.then(|| mean(&f.finals)), 4),
            num(ci95(&f.finals), 4),
            num(some.then_some(lo), 4),
            num(some.then_some(hi), 4),
            f.solved,
            num(f.steps, 0),
            num(f.updates, 0),
            num(f.wall, 4),
            per_seed.join(";")
        )
    }

    fn md_row(&self) -> String {
        if self.runs.is_empty() {
            return format!("| {} | 0 | — | — | — | — | — | — |", self.label);
        }
        let f = self.figures();
        let (lo, hi) = range(&f.finals);
        format!(
            "| {} | {} | {:.3}{} | {lo:.2} – {hi:.2} | {} of {} | {} | {} | {} |",
            self.label,
            self.runs.len(),
            mean(&f.finals),
            ci95(&f.finals)
                .map(|c| format!(" ± {c:.3}"))
                .unwrap_or_default(),
            f.solved,
            self.runs.len(),
            fmt_opt(f.steps, |x| format!("{x:.0}")),
            fmt_opt(f.updates, |x| format!("{x:.0}")),
            fmt_opt(f.wall, |x| format!("{x:.1} s")),
        )
    }
}

const CSV_HEADER: &str = "configuration,seeds,final_test_success_mean,final_test_success_ci95,final_test_success_min,final_test_success_max,seeds_solved,median_env_steps_to_solved,median_updates_to_solved,median_wall_s_to_solved,final_test_success_per_seed";

fn markdown(plan: &Plan, seeds: &[String], aggs: &[Aggregate]) -> String {
    let mut md = format!(
        "# Sweep: preset `{}`{}\n\nFinal test success = mean test success of a run's last {} epochs; mean and 95 % confidence interval (Student's t) across seeds. \"To ≥ {SOLVED}\": the first epoch whose test success reached {SOLVED}, median over seeds (a seed that never got there counts as later than all that did).\n\n| configuration | seeds | final test success | min – max | seeds ≥ {SOLVED} | env steps to ≥ {SOLVED} | updates to it | wall clock to it |\n| --- | --- | --- | --- | --- | --- | --- | --- |\n",
        plan.preset,
        if plan.overrides.is_empty() {
            String::new()
        } else {
            format!(" with `{}`", plan.overrides.join(" "))
        },
        crate::metrics::FINAL_EPOCHS,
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
    std::fs::write(dir.join("results.csv"), csv)?;
    std::fs::write(dir.join("results.md"), &md)?;
    draw_mean_curves(
        &aggs,
        &cfg,
        &o.plan,
        &seeds,
        &dir.join(protocol::run_folder::CURVE),
    )?;
    Ok(md)
}

/// Mean test success per epoch across seeds, a band from the lowest to the
/// highest seed, one line per configuration.
/// One line of mean test success per epoch across seeds, with a band from
/// the lowest to the highest seed.
pub fn seed_curve(label: String, colour_index: usize, runs: &[&[Evaluation]]) -> Line {
    let mut by_epoch: BTreeMap<u64, Vec<(f64, f64)>> = BTreeMap::new();
    for evals in runs {
        for e in evals.iter() {
            by_epoch
                .entry(e.epoch)
                .or_default()
                .push((e.env_steps as f64, e.test_success));
        }
    }
    let mut line = Line::new(label, PALETTE[colour_index % PALETTE.len()], Vec::new());
    for v in by_epoch.values() {
        let x = mean(&v.iter().map(|p| p.0).collect::<Vec<_>>());
        let ys: Vec<f64> = v.iter().map(|p| p.1).collect();
        line.points.push((x, mean(&ys)));
        let (lo, hi) = range(&ys);
        line.band.push((x, lo, hi));
    }
    line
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

fn draw_mean_curves(
    aggs: &[Aggregate],
    cfg: &RunConfig,
    plan: &Plan,
    seeds: &[String],
    out: &Path,
) -> Result<()> {
    let mut lines = Vec::new();
    // Configurations with no finished run yet draw nothing (and get no legend entry).
    for (k, a) in aggs.iter().enumerate().filter(|(_, a)| !a.runs.is_empty()) {
        let label = if plan.variants.len() == 1 {
            describe(cfg)
        } else {
            a.label.clone()
        };
        let runs: Vec<&[Evaluation]> = a.runs.iter().map(|r| r.evaluations.as_slice()).collect();
        lines.push(seed_curve(label, k, &runs));
    }
    let seeds = seeds_drawn(aggs, seeds);
    let mut title = if plan.variants.len() == 1 {
        format!("{}, seeds {seeds}", describe(cfg))
    } else {
        let by: Vec<&str> = plan.variants[0]
            .overrides
            .iter()
            .filter_map(|o| o.split_once('=').map(|(k, _)| k))
            .collect();
        format!("{} by {}, seeds {seeds}", cfg.env.kind, by.join(", "))
    };
    let unshown = unshown(&plan.overrides);
    if !unshown.is_empty() {
        title = format!("{title}; {}", unshown.join(" "));
    }
    let chart = Chart {
        title,
        x_label: "environment steps".into(),
        y_label: "test success (mean; band: lowest to highest seed)".into(),
        x_range: (0.0, cfg.run.total_env_steps as f64),
        y_range: (0.0, 1.0),
        lines,
        size: (760, 440),
        legend: None,
    };
    plot::draw_chart(&chart, out)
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
/// (mean over seeds, band from the lowest to the highest seed), into
/// `aggregate/bits.png` and `aggregate/bits.csv`.
pub fn draw_bits_figure(o: &SweepOptions, bits: &[usize], steps_per_bit: u64) -> Result<()> {
    let aggs = collect(o)?;
    let dir = o.dir.join("aggregate");
    std::fs::create_dir_all(&dir)?;
    let mut csv = String::from(
        "strategy,bits,budget_env_steps,seeds,final_test_success_mean,final_test_success_min,final_test_success_max\n",
    );
    let mut lines = Vec::new();
    for (k, strategy) in ["future", "none"].iter().enumerate() {
        let label = if *strategy == "none" {
            "DQN"
        } else {
            "DQN + HER (future)"
        };
        let mut line = Line::new(label, PALETTE[k], Vec::new());
        line.dots = true;
        for (&n, a) in bits.iter().zip(&aggs[k * bits.len()..(k + 1) * bits.len()]) {
            let finals = a.finals();
            if finals.is_empty() {
                continue;
            }
            let (lo, hi) = range(&finals);
            line.points.push((n as f64, mean(&finals)));
            line.band.push((n as f64, lo, hi));
            let _ = writeln!(
                csv,
                "{strategy},{n},{},{},{:.4},{lo:.4},{hi:.4}",
                steps_per_bit * n as u64,
                finals.len(),
                mean(&finals)
            );
        }
        lines.push(line);
    }
    std::fs::write(dir.join("bits.csv"), csv)?;
    let seeds: Vec<String> = o.seeds.iter().map(u64::to_string).collect();
    let chart = Chart {
        title: format!(
            "Bit flipping: final test success, {} env steps per bit, seeds {}",
            plot::short_number(steps_per_bit as f64),
            seeds.join(", ")
        ),
        x_label: "number of bits n".into(),
        y_label: "final test success (mean; band: lowest to highest seed)".into(),
        x_range: (0.0, *bits.iter().max().unwrap_or(&50) as f64 + 2.0),
        y_range: (0.0, 1.0),
        lines,
        size: (760, 440),
        // Success falls to the right: the middle is free.
        legend: Some(plot::plotters::prelude::SeriesLabelPosition::MiddleMiddle),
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
    }

    #[test]
    fn a_figure_names_only_the_seeds_that_finished() {
        let agg = |seeds: &[u64]| Aggregate {
            label: "base".into(),
            runs: seeds
                .iter()
                .map(|&seed| RunResult {
                    seed,
                    final_test_success: 0.5,
                    first_solved: None,
                    evaluations: Vec::new(),
                })
                .collect(),
        };
        let asked = ["2".to_string(), "1".to_string()];
        assert_eq!(seeds_drawn(&[agg(&[1, 2])], &asked), "2, 1");
        assert_eq!(seeds_drawn(&[agg(&[1])], &asked), "1 finished of 2, 1");
        assert_eq!(seeds_drawn(&[agg(&[1]), agg(&[2])], &asked), "2, 1");
    }

    #[test]
    fn interval_and_median_follow_the_textbook() {
        assert_eq!(ci95(&[0.5]), None);
        // n = 3, s = 0.1: t(0.975, 2) = 4.303, so 4.303 * 0.1 / sqrt(3).
        let c = ci95(&[0.8, 0.9, 1.0]).unwrap();
        assert!((c - 4.303 * 0.1 / 3f64.sqrt()).abs() < 1e-9, "{c}");
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&mut [4.0, 1.0, 2.0, 3.0]), Some(2.5));
        assert_eq!(
            median(&mut [1.0, f64::INFINITY, f64::INFINITY]),
            Some(f64::INFINITY)
        );
    }
}
