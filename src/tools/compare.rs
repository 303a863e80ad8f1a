//! `hindsight compare`: learning curves of several sources on one figure,
//! each a set of seeds (our `metrics.jsonl` files, or the JSON lines a
//! reference implementation wrote with the same keys), with a table of
//! their headline figures beside it.

use crate::outputs::Evaluation;
use crate::stats::mean;
use crate::tools::sweep::{
    Aggregate, EVALUATE, RunResult, read_evaluations, read_final_policy, seed_lines,
    seed_lines_caption, table_header, table_legend,
};
use actor::evaluate::Share;
use anyhow::{Context, Result, bail};
use plot::Chart;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

pub struct Series {
    pub label: String,
    pub files: Vec<PathBuf>,
}

/// `LABEL=FILE[,FILE…]`, one file per seed.
pub fn parse_series(text: &str) -> Result<Series> {
    let (label, files) = text
        .split_once('=')
        .with_context(|| format!("--series {text:?}: expected LABEL=FILE[,FILE...]"))?;
    let files: Vec<PathBuf> = files
        .split(',')
        .filter(|f| !f.is_empty())
        .map(PathBuf::from)
        .collect();
    if label.trim().is_empty() || files.is_empty() {
        bail!("--series {text:?}: expected LABEL=FILE[,FILE...]");
    }
    Ok(Series {
        label: label.trim().to_string(),
        files,
    })
}

pub struct CompareOptions {
    pub series: Vec<Series>,
    pub title: String,
    /// The x axis ends here (env steps).
    pub budget: u64,
    /// The figure; the table goes beside it with the extension `.md`.
    pub out: PathBuf,
    /// Draw each seed's 5-epoch moving mean.
    pub smooth: bool,
}

/// The seed a file holds, from a `seed-N` in its path (a run folder's, or a
/// reference script's `push-seed-2.jsonl`), else its place in the series.
fn seed_of(path: &Path, index: usize) -> u64 {
    let text = path.to_string_lossy();
    text.rmatch_indices("seed-")
        .find_map(|(i, _)| {
            let digits: String = text[i + 5..]
                .chars()
                .take_while(char::is_ascii_digit)
                .collect();
            digits.parse().ok()
        })
        .unwrap_or(index as u64 + 1)
}

/// The final policy's 1,000-episode score beside a series file: a run
/// folder's `evaluate.json`, or `NAME.evaluate.json` beside `NAME.jsonl`.
fn final_policy_of(path: &Path) -> Result<Option<Share>> {
    let beside = if path.file_name().is_some_and(|n| n == "metrics.jsonl") {
        path.with_file_name(EVALUATE)
    } else {
        path.with_extension("evaluate.json")
    };
    read_final_policy(&beside)
}

/// How many parts of the budget the pace table splits it into.
const PARTS: u64 = 4;

/// Per part of the budget: each seed's mean test success over its epochs
/// in that part (an epoch past the budget counts in the last), then the
/// mean over the seeds that have one. Learning per env step, side by side.
fn pace(runs: &[&[Evaluation]], budget: u64) -> Vec<Option<f64>> {
    let part_of = |steps: u64| {
        let p = (steps.saturating_sub(1) * PARTS / budget.max(1)) as usize;
        p.min(PARTS as usize - 1)
    };
    (0..PARTS as usize)
        .map(|p| {
            let seeds: Vec<f64> = runs
                .iter()
                .filter_map(|r| {
                    let xs: Vec<f64> = r
                        .iter()
                        .filter(|e| part_of(e.env_steps) == p)
                        .map(|e| e.test_success)
                        .collect();
                    (!xs.is_empty()).then(|| mean(&xs))
                })
                .collect();
            (!seeds.is_empty()).then(|| mean(&seeds))
        })
        .collect()
}

/// Draws the figure and writes the table; returns the table.
/// The pace table's heading: one column per part of the budget.
fn pace_header(budget: u64) -> String {
    format!(
        "\n## Test success along the budget\n\nEach seed's mean test success over its epochs in each part of the budget (env steps), then the mean over seeds: how fast each series learns per env step.\n\n| series |{}\n| --- |{}\n",
        (0..PARTS)
            .map(|p| format!(
                " {} – {} |",
                plot::short_number((p * budget / PARTS) as f64),
                plot::short_number(((p + 1) * budget / PARTS) as f64)
            ))
            .collect::<String>(),
        " --- |".repeat(PARTS as usize)
    )
}

/// A series' runs, one per file, each with its final policy's score where
/// one lies beside it.
fn read_series(s: &Series) -> Result<Aggregate> {
    let mut runs = Vec::new();
    for (i, f) in s.files.iter().enumerate() {
        let evals = read_evaluations(f)?;
        if evals.is_empty() {
            bail!("series {:?}: {} holds no evaluations", s.label, f.display());
        }
        runs.push(RunResult::new(seed_of(f, i), &evals, final_policy_of(f)?));
    }
    Ok(Aggregate {
        label: s.label.clone(),
        runs,
    })
}

pub fn compare(o: &CompareOptions) -> Result<String> {
    let mut lines = Vec::new();
    let mut pace_table = pace_header(o.budget);
    let mut table = format!(
        "# {}\n\n{}\n\n{}",
        o.title,
        table_legend(),
        table_header("series")
    );
    let mut files_list = String::from("\nFiles, per series, seed by seed:\n\n");
    let labels: Vec<&str> = o.series.iter().map(|s| s.label.as_str()).collect();
    let colours = plot::method_colour_of(&labels);
    let mut most_seeds = 0;
    for (s, colour) in o.series.iter().zip(colours) {
        let agg = read_series(s)?;
        most_seeds = most_seeds.max(agg.runs.len());
        let _ = writeln!(table, "{}", agg.md_row());
        let slices: Vec<&[Evaluation]> =
            agg.runs.iter().map(|r| r.evaluations.as_slice()).collect();
        let files: Vec<String> = s
            .files
            .iter()
            .map(|f| format!("`{}`", f.display()))
            .collect();
        let _ = writeln!(files_list, "- {}: {}", s.label, files.join(", "));
        let _ = writeln!(
            pace_table,
            "| {} |{}",
            s.label,
            pace(&slices, o.budget)
                .iter()
                .map(|v| v.map(|v| format!(" {v:.2} |")).unwrap_or(" — |".into()))
                .collect::<String>()
        );
        lines.extend(seed_lines(
            format!(
                "{} ({} seed{})",
                s.label,
                slices.len(),
                if slices.len() == 1 { "" } else { "s" }
            ),
            colour,
            &slices,
            o.smooth,
        ));
    }
    let chart = Chart {
        title: o.title.clone(),
        x_label: "environment steps".into(),
        y_label: seed_lines_caption(o.smooth, most_seeds),
        x_range: (0.0, o.budget as f64),
        y_range: (0.0, 1.0),
        lines,
        size: (760, 440),
    };
    plot::draw_chart(&chart, &o.out)?;
    table.push_str(&files_list);
    table.push_str(&pace_table);
    let md = o.out.with_extension("md");
    std::fs::write(&md, &table).with_context(|| format!("cannot write {}", md.display()))?;
    Ok(table)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_series_is_a_label_and_one_file_per_seed() {
        let s = parse_series("ours, future=a.jsonl,b.jsonl").unwrap();
        assert_eq!(s.label, "ours, future");
        assert_eq!(
            s.files,
            [PathBuf::from("a.jsonl"), PathBuf::from("b.jsonl")]
        );
        for bad in ["no-files=", "=a.jsonl", "just a label"] {
            assert!(parse_series(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn a_file_names_its_seed_or_takes_its_place() {
        let p = |s: &str| PathBuf::from(s);
        assert_eq!(
            seed_of(&p("docs/results/push/base/seed-12/metrics.jsonl"), 0),
            12
        );
        assert_eq!(seed_of(&p("fetch-her-baselines/push-seed-2.jsonl"), 0), 2);
        assert_eq!(seed_of(&p("slide-seed-1-at-390000-steps.jsonl"), 4), 1);
        assert_eq!(seed_of(&p("curve.jsonl"), 2), 3);
        assert_eq!(
            final_policy_of(&p("a/push-seed-2.jsonl")).unwrap(),
            None,
            "no file, no figure"
        );
    }

    #[test]
    fn pace_averages_each_part_of_the_budget_per_seed_then_over_seeds() {
        let run = |points: &[(u64, f64)]| -> Vec<Evaluation> {
            points
                .iter()
                .enumerate()
                .map(|(i, &(env_steps, test_success))| Evaluation {
                    epoch: i as u64 + 1,
                    env_steps,
                    updates: 0,
                    wall_s: 0.0,
                    test_success,
                })
                .collect()
        };
        // Budget 400: parts (0, 100], (100, 200], (200, 300], (300, 400];
        // 401 (an epoch's overshoot) falls in the last.
        let a = run(&[(50, 0.0), (100, 0.2), (150, 0.4), (350, 0.8), (401, 1.0)]);
        let b = run(&[(100, 0.4), (200, 0.6)]);
        let p = pace(&[&a, &b], 400);
        let want = [Some((0.1 + 0.4) / 2.0), Some(0.5), None, Some(0.9)];
        for (got, want) in p.iter().zip(want) {
            match (got, want) {
                (Some(g), Some(w)) => assert!((g - w).abs() < 1e-12, "{p:?}"),
                (g, w) => assert_eq!(*g, w, "{p:?}"),
            }
        }
    }
}
