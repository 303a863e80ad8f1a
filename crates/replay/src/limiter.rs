//! Reverb's SampleToInsertRatio: keeps sampled transitions per inserted
//! transition near `samples_per_insert`, within `error_band` samples, once
//! `min_size` transitions are stored.

#[derive(Debug, Clone)]
pub struct RateLimiter {
    spi: f64,
    min_size: f64,
    min_diff: f64,
    max_diff: f64,
    inserted: f64,
    sampled: f64,
}

impl RateLimiter {
    pub fn new(samples_per_insert: f64, min_size: usize, error_band: f64) -> Self {
        let offset = samples_per_insert * min_size as f64;
        RateLimiter {
            spi: samples_per_insert,
            min_size: min_size as f64,
            min_diff: offset - error_band,
            max_diff: offset + error_band,
            inserted: 0.0,
            sampled: 0.0,
        }
    }

    fn diff(&self) -> f64 {
        self.inserted * self.spi - self.sampled
    }

    /// May `n` more transitions be inserted now?
    pub fn can_insert(&self, n: usize) -> bool {
        let after = self.inserted + n as f64;
        after < self.min_size || after * self.spi - self.sampled <= self.max_diff
    }

    /// May `n` more transitions be sampled now?
    pub fn can_sample(&self, n: usize) -> bool {
        self.inserted >= self.min_size && self.diff() - n as f64 >= self.min_diff
    }

    /// (inserted, sampled), for a snapshot.
    pub fn counters(&self) -> (f64, f64) {
        (self.inserted, self.sampled)
    }

    /// Goes on from counters a snapshot kept.
    pub fn restore(&mut self, inserted: f64, sampled: f64) {
        self.inserted = inserted;
        self.sampled = sampled;
    }

    pub fn inserted(&mut self, n: usize) {
        self.inserted += n as f64;
    }

    pub fn sampled(&mut self, n: usize) {
        self.sampled += n as f64;
    }

    /// Sampled transitions per inserted transition so far.
    pub fn ratio(&self) -> f64 {
        if self.inserted == 0.0 {
            0.0
        } else {
            self.sampled / self.inserted
        }
    }

    /// How far (in samples) the counters are from the ideal ratio.
    pub fn drift(&self) -> f64 {
        self.diff() - self.spi * self.min_size
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng, rngs::SmallRng};

    #[test]
    fn nothing_is_sampled_before_min_size() {
        let mut l = RateLimiter::new(4.0, 100, 1000.0);
        assert!(!l.can_sample(1));
        l.inserted(99);
        assert!(!l.can_sample(1));
        l.inserted(1);
        assert!(l.can_sample(1));
    }

    #[test]
    fn holds_its_ratio_within_the_band_whoever_is_faster() {
        // Fast actors against a slow learner and the other way round: the
        // drift never leaves the band and the long-run ratio is the target.
        for (insert_weight, seed) in [(0.9, 1u64), (0.1, 2), (0.5, 3)] {
            let (spi, band, min_size, batch, episode) = (16.0, 2000.0, 500usize, 64usize, 15usize);
            let mut l = RateLimiter::new(spi, min_size, band);
            let mut rng = SmallRng::seed_from_u64(seed);
            let mut stalls = 0;
            for _ in 0..200_000 {
                let want_insert = rng.random_bool(insert_weight);
                if want_insert && l.can_insert(episode) {
                    l.inserted(episode);
                } else if !want_insert && l.can_sample(batch) {
                    l.sampled(batch);
                } else {
                    stalls += 1;
                }
                if l.inserted >= min_size as f64 {
                    assert!(
                        l.drift().abs() <= band + spi * episode as f64,
                        "drift {}",
                        l.drift()
                    );
                }
                // Never both blocked: that would be a deadlock.
                assert!(l.can_insert(episode) || l.can_sample(batch));
            }
            let ratio = l.ratio();
            assert!(
                (ratio - spi).abs() / spi < 0.05,
                "ratio {ratio} vs {spi} (stalls {stalls})"
            );
        }
    }
}
