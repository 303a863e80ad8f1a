//! `hindsight compare`: learning curves of several sources on one figure,
//! each a set of seeds (our `metrics.jsonl` files, or the JSON lines a
//! reference implementation wrote with the same keys), with a table of
//! their headline figures beside it.

use crate::metrics::{Evaluation, FINAL_EPOCHS, SOLVED, final_test_success, first_solved};
use crate::sweep::{ci95, mean, median, read_evaluations, seed_curve};
use anyhow::{Context, Result, bail};
use plot::Chart;
use std::fmt::Write as _;
use std::path::PathBuf;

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
}

fn fmt(v: Option<f64>, f: impl Fn(f64) -> String) -> String {
    v.map(f).unwrap_or_else(|| "never".into())
}

/// How many parts of the budget the pace table splits it into.
const PARTS: u64 = 4;

/// Per part of the budget: each seed's mean test success over its epochs
/// in that part (an epoch past the budget counts in the last), then the
/// mean over the seeds that have one. Learning per env step, side by side.
fn pace(runs: &[Vec<Evaluation>], budget: u64) -> Vec<Option<f64>> {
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
pub fn compare(o: &CompareOptions) -> Result<String> {
    let mut lines = Vec::new();
    let mut pace_table = format!(
        "\n## Test success along the budget\n\nEach seed's mean test success over its epochs in each part of the budget (env steps), then the mean over seeds: how fast each series learns per env step.\n\n| series |{}\n| --- |{}\n",
        (0..PARTS)
            .map(|p| format!(
                " {} – {} |",
                plot::short_number((p * o.budget / PARTS) as f64),
                plot::short_number(((p + 1) * o.budget / PARTS) as f64)
            ))
            .collect::<String>(),
        " --- |".repeat(PARTS as usize)
    );
    let mut table = format!(
        "# {}\n\nFinal test success = mean of a seed's last {FINAL_EPOCHS} epochs; mean ± 95 % interval across seeds. \"To ≥ {SOLVED}\": the first epoch at or above it, median over seeds that got there.\n\n\
         | series | seeds | epochs | final test success | min – max | seeds ≥ {SOLVED} | env steps to ≥ {SOLVED} | wall clock to it | files |\n\
         | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n",
        o.title
    );
    for (k, s) in o.series.iter().enumerate() {
        let runs: Vec<Vec<Evaluation>> = s
            .files
            .iter()
            .map(|f| read_evaluations(f))
            .collect::<Result<_>>()?;
        if runs.iter().any(Vec::is_empty) {
            bail!("series {:?}: a file holds no evaluations", s.label);
        }
        let finals: Vec<f64> = runs.iter().filter_map(|r| final_test_success(r)).collect();
        let solved: Vec<Evaluation> = runs.iter().filter_map(|r| first_solved(r)).collect();
        let epochs: Vec<String> = runs.iter().map(|r| r.len().to_string()).collect();
        let (lo, hi) = finals
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
                (a.min(v), b.max(v))
            });
        let ci = ci95(&finals)
            .map(|c| format!(" ± {c:.2}"))
            .unwrap_or_default();
        let files: Vec<String> = s
            .files
            .iter()
            .map(|f| format!("`{}`", f.display()))
            .collect();
        let _ = writeln!(
            table,
            "| {} | {} | {} | {:.2}{ci} | {lo:.2} – {hi:.2} | {} of {} | {} | {} | {} |",
            s.label,
            runs.len(),
            epochs.join(", "),
            mean(&finals),
            solved.len(),
            runs.len(),
            fmt(
                median(
                    &mut solved
                        .iter()
                        .map(|e| e.env_steps as f64)
                        .collect::<Vec<_>>()
                ),
                |v| format!("{v:.0}")
            ),
            fmt(
                median(&mut solved.iter().map(|e| e.wall_s).collect::<Vec<_>>()),
                |v| format!("{v:.0} s")
            ),
            files.join(", ")
        );
        let _ = writeln!(
            pace_table,
            "| {} |{}",
            s.label,
            pace(&runs, o.budget)
                .iter()
                .map(|v| v.map(|v| format!(" {v:.2} |")).unwrap_or(" — |".into()))
                .collect::<String>()
        );
        let slices: Vec<&[Evaluation]> = runs.iter().map(Vec::as_slice).collect();
        lines.push(seed_curve(
            format!(
                "{} ({} seed{})",
                s.label,
                runs.len(),
                if runs.len() == 1 { "" } else { "s" }
            ),
            k,
            &slices,
        ));
    }
    let chart = Chart {
        title: o.title.clone(),
        x_label: "environment steps".into(),
        y_label: "test success (mean; band: lowest to highest seed)".into(),
        x_range: (0.0, o.budget as f64),
        y_range: (0.0, 1.0),
        lines,
        size: (760, 440),
        legend: None,
    };
    plot::draw_chart(&chart, &o.out)?;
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
        let p = pace(&[a, b], 400);
        let want = [Some((0.1 + 0.4) / 2.0), Some(0.5), None, Some(0.9)];
        for (got, want) in p.iter().zip(want) {
            match (got, want) {
                (Some(g), Some(w)) => assert!((g - w).abs() < 1e-12, "{p:?}"),
                (g, w) => assert_eq!(*g, w, "{p:?}"),
            }
        }
    }
}
