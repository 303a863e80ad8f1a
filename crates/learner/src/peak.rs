//! The CPU's measured ceiling for single-precision multiply-adds, which
//! the learner's share-of-peak figures are taken against: independent
//! chains of fused multiply-adds that never leave the registers, one copy
//! per thread, all threads at once.

use std::time::Instant;

/// Chains per copy: more than an FMA's latency times the FMA units, so
/// every unit issues every cycle.
const CHAINS: usize = 12;

/// What the loop measured.
pub struct Peak {
    /// The widest FMA this CPU has: "avx512f", "avx2+fma" or "none".
    pub kernel: &'static str,
    pub threads: usize,
    /// Billions of single-precision FLOP per second (a multiply-add is
    /// two), all threads together, and the slowest thread's.
    pub gflops: f64,
    pub slowest_thread_gflops: f64,
}

/// FLOP per second of one copy running `seconds`.
fn one_copy(seconds: f64) -> (&'static str, f64) {
    let t = Instant::now();
    let mut flop = 0.0;
    let mut kernel = "none";
    while t.elapsed().as_secs_f64() < seconds {
        let (k, f) = fma_block(1 << 20);
        kernel = k;
        flop += f;
    }
    (kernel, flop / t.elapsed().as_secs_f64())
}

/// `iters` rounds of every chain on the widest FMA there is; its FLOP.
fn fma_block(iters: u64) -> (&'static str, f64) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F, checked just above.
            let r = unsafe { x86::fma512(iters) };
            std::hint::black_box(r);
            return ("avx512f", (iters * CHAINS as u64 * 16 * 2) as f64);
        }
        if std::arch::is_x86_feature_detected!("fma") && std::arch::is_x86_feature_detected!("avx")
        {
            // SAFETY: the CPU has AVX and FMA, checked just above.
            let r = unsafe { x86::fma256(iters) };
            std::hint::black_box(r);
            return ("avx2+fma", (iters * CHAINS as u64 * 8 * 2) as f64);
        }
    }
    let mut acc = [0.0f32; CHAINS];
    for _ in 0..iters {
        for a in &mut acc {
            *a = a.mul_add(0.999, 1e-3);
        }
    }
    std::hint::black_box(acc);
    ("none", (iters * CHAINS as u64 * 2) as f64)
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::CHAINS;
    use std::arch::x86_64::*;

    #[target_feature(enable = "avx512f")]
    pub(super) fn fma512(iters: u64) -> f32 {
        let (a, b) = (_mm512_set1_ps(0.999), _mm512_set1_ps(1e-3));
        let mut acc = [_mm512_setzero_ps(); CHAINS];
        for _ in 0..iters {
            for x in &mut acc {
                *x = _mm512_fmadd_ps(*x, a, b);
            }
        }
        acc.iter().map(|x| _mm512_reduce_add_ps(*x)).sum()
    }

    #[target_feature(enable = "avx,fma")]
    pub(super) fn fma256(iters: u64) -> f32 {
        let (a, b) = (_mm256_set1_ps(0.999), _mm256_set1_ps(1e-3));
        let mut acc = [_mm256_setzero_ps(); CHAINS];
        for _ in 0..iters {
            for x in &mut acc {
                *x = _mm256_fmadd_ps(*x, a, b);
            }
        }
        let mut out = [0.0f32; 8];
        let mut sum = 0.0;
        for x in acc {
            // SAFETY: `out` holds the 8 floats a 256-bit store writes.
            unsafe { _mm256_storeu_ps(out.as_mut_ptr(), x) };
            sum += out.iter().sum::<f32>();
        }
        sum
    }
}

/// The loop on `threads` threads at once for `seconds`.
pub fn measure(threads: usize, seconds: f64) -> Peak {
    let results: Vec<(&'static str, f64)> = std::thread::scope(|s| {
        let copies: Vec<_> = (0..threads.max(1))
            .map(|_| s.spawn(move || one_copy(seconds)))
            .collect();
        copies
            .into_iter()
            .map(|c| c.join().unwrap_or(("none", 0.0)))
            .collect()
    });
    Peak {
        kernel: results.first().map_or("none", |r| r.0),
        threads: results.len(),
        gflops: results.iter().map(|r| r.1).sum::<f64>() / 1e9,
        slowest_thread_gflops: results.iter().map(|r| r.1).fold(f64::MAX, f64::min) / 1e9,
    }
}

/// Multiply-adds of one DDPG update per sample, for networks of layer
/// sizes `actor` (inputs first) and `critic`: target actor and target
/// critic forward; critic forward and backward; actor forward; the frozen
/// critic's forward and its gradient down to the action; actor backward.
/// A layer's backward is two products (its weights' gradient and its
/// input's), but a first layer's input needs no gradient unless it is the
/// action (the frozen critic's).
pub fn ddpg_multiply_adds(actor: &[usize], critic: &[usize]) -> f64 {
    let forward = |sizes: &[usize]| sizes.windows(2).map(|w| (w[0] * w[1]) as f64).sum::<f64>();
    let first = |sizes: &[usize]| {
        sizes
            .first()
            .zip(sizes.get(1))
            .map_or(0.0, |(i, o)| (i * o) as f64)
    };
    let (a, q) = (forward(actor), forward(critic));
    4.0 * a + 6.0 * q - first(actor) - first(critic)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_ddpg_count_is_the_one_benchmarks_gives_for_push() {
        // Push: 25 observation and 3 goal inputs, 4 actions, 3 x 256.
        let m = ddpg_multiply_adds(&[28, 256, 256, 256, 4], &[32, 256, 256, 256, 1]);
        assert_eq!(m, 1_378_816.0);
        // 256 samples, two FLOP a multiply-add: 0.706 GFLOP an update.
        assert!((m * 256.0 * 2.0 / 1e9 - 0.706).abs() < 0.001);
    }

    #[test]
    fn the_loop_counts_flop_on_every_thread() {
        let p = measure(2, 0.05);
        assert_eq!(p.threads, 2);
        assert!(p.gflops > 0.0 && p.slowest_thread_gflops > 0.0);
        assert!(p.slowest_thread_gflops * 2.0 <= p.gflops * 1.0001);
    }
}
