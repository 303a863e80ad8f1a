//! The statistics every table and figure reports, defined once:
//!
//! - a run's **final** figure: the mean test success of its last
//!   `FINAL_EPOCHS` epochs;
//! - **solved at**: the first epoch whose `SMOOTHING`-epoch moving mean of
//!   test success is at least `SOLVED` (a single lucky epoch does not count);
//! - across seeds: every seed's value; with at least `MIN_SEEDS_FOR_INTERVAL`
//!   seeds also the mean and the interquartile mean (IQM), each with a 95 %
//!   percentile bootstrap interval, stratified by configuration where several
//!   are pooled (rliable's recommendation). A percentile interval of a mean
//!   of rates lies within [0, 1] by construction. With fewer seeds, only the
//!   values and their range: an interval from two or three seeds says more
//!   about the method than about the data;
//! - a median over seeds of "steps to solve" only when every seed solved.

use crate::outputs::Evaluation;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// Epochs whose test success is averaged into a run's headline figure.
pub const FINAL_EPOCHS: usize = 5;
/// Epochs in the moving mean that decides when a run solved its task.
pub const SMOOTHING: usize = 5;
/// The moving mean of test success that counts as solving a task.
pub const SOLVED: f64 = 0.9;
/// Fewer seeds than this get no aggregate interval.
pub const MIN_SEEDS_FOR_INTERVAL: usize = 5;
/// Bootstrap resamples: the interval's ends move by well under 0.01 between
/// seeds of the resampler at this count.
const RESAMPLES: usize = 10_000;
/// The resampler's seed: a table rewritten from the same data is the same.
const BOOTSTRAP_SEED: u64 = 2017;

/// The evaluations of a run in epoch order, one per epoch: where an epoch
/// was written more than once (files from before the launcher refused
/// that), the last report stands, since it is the final policy's.
pub fn one_per_epoch(evals: &[Evaluation]) -> Vec<Evaluation> {
    let mut out: Vec<Evaluation> = Vec::with_capacity(evals.len());
    for e in evals {
        match out.iter_mut().rev().find(|o| o.epoch == e.epoch) {
            Some(o) => *o = *e,
            None => out.push(*e),
        }
    }
    out.sort_by_key(|e| e.epoch);
    out
}

/// Mean test success of the last `FINAL_EPOCHS` evaluations (fewer if the
/// run had fewer): the figure a run is reported by.
pub fn final_test_success(evals: &[Evaluation]) -> Option<f64> {
    let last = &evals[evals.len().saturating_sub(FINAL_EPOCHS)..];
    (!last.is_empty()).then(|| mean(&last.iter().map(|e| e.test_success).collect::<Vec<_>>()))
}

/// The trailing `SMOOTHING`-epoch mean of test success at each evaluation
/// (over the epochs there are, for the first few): what a smoothed curve draws.
pub fn moving_mean(evals: &[Evaluation]) -> Vec<f64> {
    (0..evals.len())
        .map(|i| {
            let w = &evals[(i + 1).saturating_sub(SMOOTHING)..=i];
            w.iter().map(|e| e.test_success).sum::<f64>() / w.len() as f64
        })
        .collect()
}

/// The first evaluation that closes `SMOOTHING` epochs whose mean test
/// success is at least `SOLVED`; a run with fewer epochs never solves.
pub fn solved_at(evals: &[Evaluation]) -> Option<Evaluation> {
    let m = moving_mean(evals);
    (SMOOTHING - 1..evals.len())
        .find(|&i| m[i] >= SOLVED)
        .map(|i| evals[i])
}

pub fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

pub fn median(v: &[f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    })
}

/// The interquartile mean: the mean of the middle half, a quarter of the
/// values cut from each end (as `scipy.stats.trim_mean(v, 0.25)`, which
/// rliable uses). Robust to one outlying seed, less noisy than the median.
pub fn iqm(v: &[f64]) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    let cut = v.len() / 4;
    mean(&v[cut..v.len() - cut])
}

/// Lowest and highest of `v` (None when empty).
pub fn range(v: &[f64]) -> Option<(f64, f64)> {
    (!v.is_empty()).then(|| {
        v.iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &x| {
                (l.min(x), h.max(x))
            })
    })
}

/// A 95 % percentile bootstrap interval of `stat` over the pooled values
/// of `strata`, each stratum (a task or configuration) resampled with
/// replacement within itself, so every resample keeps each stratum's size.
pub fn stratified_bootstrap(strata: &[&[f64]], stat: fn(&[f64]) -> f64) -> (f64, f64) {
    let mut rng = StdRng::seed_from_u64(BOOTSTRAP_SEED);
    let total: usize = strata.iter().map(|s| s.len()).sum();
    let mut pooled = Vec::with_capacity(total);
    let mut stats: Vec<f64> = (0..RESAMPLES)
        .map(|_| {
            pooled.clear();
            for s in strata.iter().filter(|s| !s.is_empty()) {
                pooled.extend((0..s.len()).map(|_| s[rng.random_range(0..s.len())]));
            }
            stat(&pooled)
        })
        .collect();
    stats.sort_by(f64::total_cmp);
    let at = |q: f64| stats[((q * (RESAMPLES - 1) as f64).round() as usize).min(RESAMPLES - 1)];
    (at(0.025), at(0.975))
}

/// What a table says of one figure over seeds.
#[derive(Debug, Clone, PartialEq)]
pub struct OverSeeds {
    pub values: Vec<f64>,
    /// Mean and IQM with their bootstrap intervals: only from
    /// `MIN_SEEDS_FOR_INTERVAL` seeds on.
    pub mean: Option<(f64, (f64, f64))>,
    pub iqm: Option<(f64, (f64, f64))>,
}

impl OverSeeds {
    pub fn of(values: &[f64]) -> OverSeeds {
        let enough = values.len() >= MIN_SEEDS_FOR_INTERVAL;
        let with_ci = |stat: fn(&[f64]) -> f64| {
            enough.then(|| (stat(values), stratified_bootstrap(&[values], stat)))
        };
        OverSeeds {
            values: values.to_vec(),
            mean: with_ci(mean),
            iqm: with_ci(iqm),
        }
    }

    /// "mean 0.95 [0.91, 0.98], IQM 0.96 [0.92, 0.99]" from enough seeds,
    /// else "range 0.44 – 0.54 (3 seeds: no interval)".
    pub fn aggregate(&self, digits: usize) -> String {
        let f = |x: f64| format!("{x:.digits$}");
        match (&self.mean, &self.iqm) {
            (Some((m, (ml, mh))), Some((q, (ql, qh)))) => format!(
                "mean {} [{}, {}], IQM {} [{}, {}]",
                f(*m),
                f(*ml),
                f(*mh),
                f(*q),
                f(*ql),
                f(*qh)
            ),
            _ => match range(&self.values) {
                None => "—".into(),
                Some((lo, hi)) => format!(
                    "range {} – {} ({} seed{}: no interval)",
                    f(lo),
                    f(hi),
                    self.values.len(),
                    if self.values.len() == 1 { "" } else { "s" }
                ),
            },
        }
    }
}

/// "seeds solving" and "env steps to solve" as a table shows them: the
/// median over seeds only when every seed solved, else none.
pub fn median_if_all(solved: &[Option<f64>]) -> Option<f64> {
    if solved.is_empty() || solved.iter().any(Option::is_none) {
        return None;
    }
    median(&solved.iter().flatten().copied().collect::<Vec<_>>())
}

/// A number with thousands separators: 467,550.
pub fn thousands(v: f64) -> String {
    let s = format!("{:.0}", v.abs());
    let mut out = String::new();
    for (i, c) in s.chars().enumerate() {
        if i > 0 && (s.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    if v < 0.0 { format!("-{out}") } else { out }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn evals(successes: &[f64]) -> Vec<Evaluation> {
        successes
            .iter()
            .enumerate()
            .map(|(i, &s)| Evaluation {
                epoch: i as u64 + 1,
                env_steps: 1000 * (i as u64 + 1),
                updates: 400 * (i as u64 + 1),
                wall_s: i as f64,
                test_success: s,
            })
            .collect()
    }

    #[test]
    fn the_headline_is_the_mean_of_the_last_five_epochs_not_the_best() {
        let e = evals(&[0.1, 0.95, 0.3, 0.5, 0.7, 0.9, 1.0, 0.6]);
        let f = final_test_success(&e).unwrap();
        assert!(
            (f - (0.5 + 0.7 + 0.9 + 1.0 + 0.6) / 5.0).abs() < 1e-12,
            "{f}"
        );
        assert!((final_test_success(&evals(&[0.2, 0.4])).unwrap() - 0.3).abs() < 1e-12);
        assert_eq!(final_test_success(&[]), None);
    }

    #[test]
    fn solved_needs_five_epochs_whose_mean_reaches_the_mark() {
        // One epoch at 0.95 among poor ones is not solving.
        assert!(solved_at(&evals(&[0.1, 0.95, 0.3, 0.5, 0.7])).is_none());
        // Epochs 3..7 average (0.8 + 0.9 + 0.9 + 1.0 + 0.9) / 5 = 0.9.
        let e = evals(&[0.0, 0.2, 0.8, 0.9, 0.9, 1.0, 0.9, 1.0]);
        assert_eq!(solved_at(&e).unwrap().epoch, 7);
        // Four perfect epochs are too few to judge.
        assert!(solved_at(&evals(&[1.0; 4])).is_none());
        assert_eq!(solved_at(&evals(&[1.0; 5])).unwrap().env_steps, 5000);
        let m = moving_mean(&evals(&[0.0, 1.0, 0.5]));
        assert_eq!(m, [0.0, 0.5, 0.5]);
    }

    #[test]
    fn an_epoch_written_twice_counts_once_as_its_last_report() {
        // As PickAndPlace 4M seed 1 was written: epoch 800 twice.
        let mut e = evals(&[0.90, 0.92, 0.94, 0.96, 0.98]);
        let mut again = e[4];
        again.test_success = 0.5;
        e.push(again);
        let d = one_per_epoch(&e);
        assert_eq!(d.len(), 5);
        assert_eq!(d[4].test_success, 0.5);
        assert!((final_test_success(&d).unwrap() - 0.844).abs() < 1e-12);
    }

    #[test]
    fn iqm_cuts_a_quarter_from_each_end() {
        assert_eq!(iqm(&[0.0, 0.5, 0.6, 0.7, 1.0]), 0.6);
        assert!((iqm(&[0.0, 0.4, 0.6, 1.0]) - 0.5).abs() < 1e-12);
        assert_eq!(iqm(&[0.3, 0.9]), 0.6);
    }

    #[test]
    fn intervals_come_only_from_five_seeds_and_stay_inside_0_1() {
        let few = OverSeeds::of(&[0.1, 0.91]);
        assert_eq!((few.mean, few.iqm), (None, None));
        assert_eq!(few.aggregate(2), "range 0.10 – 0.91 (2 seeds: no interval)");
        let tied = OverSeeds::of(&[1.0; 5]);
        assert_eq!(tied.mean, Some((1.0, (1.0, 1.0))));
        let spread = OverSeeds::of(&[0.0, 0.0, 1.0, 1.0, 1.0]);
        let (m, (lo, hi)) = spread.mean.unwrap();
        assert!((m - 0.6).abs() < 1e-12);
        assert!((0.0..m).contains(&lo) && hi > m && hi <= 1.0, "{lo} {hi}");
        // The bootstrap distribution of a mean of 5 zeros and ones is
        // Binomial(5, 0.6) / 5: its 2.5 % and 97.5 % points are 0.2 and 1.0.
        assert_eq!((lo, hi), (0.2, 1.0));
        // The same data, the same interval.
        assert_eq!(OverSeeds::of(&[0.0, 0.0, 1.0, 1.0, 1.0]), spread);
    }

    #[test]
    fn a_stratified_resample_keeps_each_stratum_apart() {
        // Two tasks: one always solved, one never. Resampling within each
        // keeps half the pooled values at 1, so the mean cannot move.
        let (lo, hi) = stratified_bootstrap(&[&[1.0, 1.0, 1.0], &[0.0, 0.0, 0.0]], mean);
        assert_eq!((lo, hi), (0.5, 0.5));
    }

    #[test]
    fn a_median_of_steps_to_solve_only_when_every_seed_solved() {
        assert_eq!(median_if_all(&[Some(3.0), Some(1.0), Some(2.0)]), Some(2.0));
        assert_eq!(median_if_all(&[Some(3.0), None, Some(2.0)]), None);
        assert_eq!(median_if_all(&[]), None);
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), Some(2.5));
    }

    #[test]
    fn numbers_read_with_thousands_separators() {
        assert_eq!(thousands(2_490_025.0), "2,490,025");
        assert_eq!(thousands(950.0), "950");
    }
}
