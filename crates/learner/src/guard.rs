//! Keeps non-finite numbers out of every weight the learner publishes or
//! saves. An update whose loss is not finite moves no weight and is counted
//! as skipped; several in a row, or weights found non-finite before a
//! snapshot or a checkpoint (a gradient can overflow under a finite loss),
//! put back the last state known good: every network, target network and
//! optimiser state as they were at the last checkpoint (or the start).

use crate::Algorithm;
use algos::NetState;
use anyhow::{Result, bail};

/// Skipped updates in a row that make the learner roll back.
pub const ROLLBACK_AFTER: u32 = 3;
/// Rollbacks in a row, with no good state reached in between, after which
/// the learner gives up: training diverges from wherever it goes back to.
pub const MAX_ROLLBACKS_IN_A_ROW: u32 = 10;

pub fn finite(nets: &[NetState]) -> bool {
    nets.iter().all(|n| n.weights.iter().all(|w| w.is_finite()))
}

pub struct Guard {
    good: Vec<NetState>,
    good_updates: u64,
    in_a_row: u32,
    rollbacks_in_a_row: u32,
    pub skipped: u64,
    pub rollbacks: u64,
}

impl Guard {
    /// Starts from the algorithm's state now, which must be finite.
    pub fn new(algo: &dyn Algorithm) -> Result<Self> {
        let good = algo.state();
        if !finite(&good) {
            bail!("the learner's starting weights are not finite");
        }
        Ok(Guard {
            good,
            good_updates: algo.updates(),
            in_a_row: 0,
            rollbacks_in_a_row: 0,
            skipped: 0,
            rollbacks: 0,
        })
    }

    /// Counts a skipped update; rolls back after [`ROLLBACK_AFTER`] in a row.
    pub fn skipped_update(&mut self, algo: &mut dyn Algorithm) -> Result<()> {
        self.skipped += 1;
        self.in_a_row += 1;
        if self.in_a_row >= ROLLBACK_AFTER {
            self.rollback(algo, "non-finite losses in a row")?;
        }
        Ok(())
    }

    pub fn good_update(&mut self) {
        self.in_a_row = 0;
    }

    /// Takes `nets` (the algorithm's state at `updates`) as the new good
    /// state if it is finite; otherwise rolls back. Returns whether it was.
    pub fn checkpoint(
        &mut self,
        algo: &mut dyn Algorithm,
        nets: &[NetState],
        updates: u64,
    ) -> Result<bool> {
        if finite(nets) {
            self.good = nets.to_vec();
            self.good_updates = updates;
            self.rollbacks_in_a_row = 0;
            Ok(true)
        } else {
            self.rollback(algo, "non-finite weights at a checkpoint")?;
            Ok(false)
        }
    }

    /// Whether the policy's weights may go out; rolls back first when not,
    /// so that what goes out is the last good policy.
    pub fn policy_ok(&mut self, algo: &mut dyn Algorithm) -> Result<bool> {
        if algo.policy_weights().iter().all(|w| w.is_finite()) {
            return Ok(true);
        }
        self.rollback(algo, "non-finite policy weights")?;
        Ok(false)
    }

    fn rollback(&mut self, algo: &mut dyn Algorithm, why: &str) -> Result<()> {
        self.rollbacks += 1;
        self.rollbacks_in_a_row += 1;
        self.in_a_row = 0;
        if self.rollbacks_in_a_row > MAX_ROLLBACKS_IN_A_ROW {
            bail!(
                "training diverges: {} rollbacks in a row to update {} ({why}); lower learner.lr or check the inputs",
                self.rollbacks_in_a_row - 1,
                self.good_updates
            );
        }
        tracing::warn!(
            to_update = self.good_updates,
            from_update = algo.updates(),
            rollbacks = self.rollbacks,
            "{why}: rolled back to the last good state"
        );
        algo.restore(&self.good, self.good_updates)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{BatchView, RunConfig};

    /// A small learner of `preset`'s algorithm and a good batch for it.
    fn learner(preset: &str) -> (Box<dyn Algorithm>, protocol::Dims, Vec<f32>) {
        let path = format!(
            "{}/../../deploy/presets/{preset}.toml",
            env!("CARGO_MANIFEST_DIR")
        );
        let mut cfg = RunConfig::load(&path, &["learner.hidden=[16, 16]".into()]).unwrap();
        cfg.learner.batch_size = 8;
        let protocol::RunShape { spec, dims } = cfg.shape();
        let algo = algos::build(&cfg, policy::device(&cfg).unwrap()).unwrap();
        let batch = crate::bench::synthetic_batch(&dims, &spec, 8);
        (algo, dims, batch)
    }

    /// The batch with one reward made NaN: a non-finite loss.
    fn poisoned(dims: &protocol::Dims, batch: &[f32]) -> Vec<f32> {
        let [o, g, a, ..] = protocol::batch_columns(dims, 8);
        let mut p = batch.to_vec();
        p[o + g + a] = f32::NAN;
        p
    }

    #[test]
    fn a_non_finite_loss_moves_no_weight_and_three_in_a_row_roll_back() {
        for preset in ["reach", "bitflip15"] {
            let (mut algo, dims, good) = learner(preset);
            let bad = poisoned(&dims, &good);
            let mut guard = Guard::new(algo.as_ref()).unwrap();
            assert!(!algo.update(&BatchView::split(&dims, 8, &good)).skipped);
            let before = algo.state();
            let s = algo.update(&BatchView::split(&dims, 8, &bad));
            assert!(s.skipped, "{preset}: a NaN reward gives a non-finite loss");
            assert_eq!(
                algo.updates(),
                1,
                "{preset}: a skipped update is not counted"
            );
            assert_eq!(
                algo.state(),
                before,
                "{preset}: and moves no weight, no optimiser state"
            );
            for _ in 0..ROLLBACK_AFTER {
                guard.skipped_update(algo.as_mut()).unwrap();
            }
            assert_eq!((guard.skipped, guard.rollbacks), (3, 1), "{preset}");
            assert_eq!(algo.updates(), 0, "{preset}: back to the starting state");
        }
    }

    #[test]
    fn non_finite_weights_never_go_out_and_a_diverging_learner_gives_up() {
        let (mut algo, dims, good) = learner("reach");
        let mut guard = Guard::new(algo.as_ref()).unwrap();
        algo.update(&BatchView::split(&dims, 8, &good));
        let ok = algo.state();
        assert!(guard.checkpoint(algo.as_mut(), &ok, 1).unwrap());
        // Weights gone NaN under a finite loss (an overflowing gradient).
        let mut broken = ok.clone();
        broken[0].weights[3] = f32::NAN;
        algo.restore(&broken, 2).unwrap();
        assert!(
            !guard.policy_ok(algo.as_mut()).unwrap(),
            "refused, rolled back"
        );
        assert!(algo.policy_weights().iter().all(|w| w.is_finite()));
        assert_eq!((algo.updates(), guard.rollbacks), (1, 1));
        assert!(guard.policy_ok(algo.as_mut()).unwrap());
        // A state that is not finite is not kept as good, nor saved.
        assert!(!guard.checkpoint(algo.as_mut(), &broken, 2).unwrap());
        // (Weights compared: an optimiser record's bytes need not repeat.)
        let weights = |n: &[NetState]| n.iter().map(|n| n.weights.clone()).collect::<Vec<_>>();
        assert_eq!(weights(&algo.state()), weights(&ok));
        // Rolling back over and over without reaching a good state: give up.
        let mut last = Ok(false);
        for _ in 0..MAX_ROLLBACKS_IN_A_ROW {
            last = guard.checkpoint(algo.as_mut(), &broken, 2);
        }
        let e = last.unwrap_err().to_string();
        assert!(
            e.contains("training diverges") && e.contains("learner.lr"),
            "{e}"
        );
    }
}
