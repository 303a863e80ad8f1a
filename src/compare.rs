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

/// Draws the figure and writes the table; returns the table.
pub fn compare(o: &CompareOptions) -> Result<String> {
    let mut lines = Vec::new();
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
}
