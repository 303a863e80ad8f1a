//! Learner speed alone: updates per second of the run's algorithm on
//! synthetic minibatches of the run's shapes (no IPC), Polyak steps
//! included at the run's rate.

use anyhow::Result;
use protocol::{BatchView, RunConfig};
use rand::{Rng, SeedableRng, rngs::SmallRng};
use std::time::Instant;

pub struct LearnerBench {
    pub updates: u64,
    pub seconds: f64,
    pub updates_per_s: f64,
}

/// The matrix-product kernels the flex backend runs on this CPU: gemm picks
/// them at run time among those this build holds.
pub fn gemm_kernels() -> &'static str {
    #[cfg(target_arch = "x86_64")]
    {
        if cfg!(feature = "avx512") && std::arch::is_x86_feature_detected!("avx512f") {
            return "avx512f";
        }
        if std::arch::is_x86_feature_detected!("fma") {
            return "avx2+fma";
        }
    }
    "portable"
}

/// The CPU's model name, as `/proc/cpuinfo` gives it.
pub fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|m| m.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into())
}

/// A minibatch payload of the run's shapes: random observations and goals
/// in [-1, 1], valid actions, rewards of 0 or -1, no dones, and normaliser
/// means and stds of 1.
pub fn synthetic_batch(
    dims: &protocol::Dims,
    spec: &protocol::config::EnvSpec,
    b: usize,
) -> Vec<f32> {
    let mut rng = SmallRng::seed_from_u64(7);
    let mut p: Vec<f32> = (0..protocol::batch_len(dims, b))
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let [o, g, a, r, o2, dn] = protocol::batch_columns(dims, b);
    let discrete = spec.discrete_actions;
    for (i, v) in p.iter_mut().enumerate() {
        if (o + g..o + g + a).contains(&i) {
            if let Some(n) = discrete {
                *v = ((*v + 1.0) * 0.5 * (n - 1) as f32).round();
            }
        } else if (o + g + a..o + g + a + r).contains(&i) {
            *v = -((*v > 0.0) as u8 as f32);
        } else if (o + g + a + r + o2..o + g + a + r + o2 + dn).contains(&i) {
            *v = 0.0;
        } else if i >= o + g + a + r + o2 + dn {
            *v = 1.0; // normaliser: means and stds of 1, harmless
        }
    }
    p
}

pub fn run(cfg: &RunConfig, seconds: f64) -> Result<LearnerBench> {
    let protocol::RunShape { spec, dims } = cfg.shape();
    let mut algo = algos::build(cfg, policy::device(cfg)?)?;
    let b = cfg.learner.batch_size;
    let p = synthetic_batch(&dims, &spec, b);
    let view = BatchView::split(&dims, b, &p);
    let every = cfg.learner.target_update_every;
    let step = |algo: &mut Box<dyn crate::Algorithm>| {
        algo.update(&view);
        if algo.updates().is_multiple_of(every) {
            algo.update_target();
        }
    };
    for _ in 0..20 {
        step(&mut algo);
    }
    let t = Instant::now();
    let mut n = 0u64;
    while t.elapsed().as_secs_f64() < seconds {
        step(&mut algo);
        n += 1;
    }
    let s = t.elapsed().as_secs_f64();
    Ok(LearnerBench {
        updates: n,
        seconds: s,
        updates_per_s: n as f64 / s,
    })
}

/// The bench's line(s): updates/s with the run's shapes and this machine,
/// the peak's GFLOP/s, and with both for DDPG, the update's share of it.
pub fn report(
    cfg: &RunConfig,
    bench: Option<&LearnerBench>,
    peak: Option<&crate::peak::Peak>,
) -> String {
    let l = &cfg.learner;
    let mut lines = Vec::new();
    let mut gflops = None;
    if let Some(r) = bench {
        let mut line = format!(
            "{} {} backend={} batch={} hidden={:?} threads={} kernels={} cpu={:?}: {} updates in {:.1} s = {:.1} updates/s",
            cfg.env.kind,
            l.algo,
            l.backend,
            l.batch_size,
            l.hidden,
            std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "all".into()),
            gemm_kernels(),
            cpu_model(),
            r.updates,
            r.seconds,
            r.updates_per_s
        );
        if l.algo == "ddpg" {
            let d = cfg.shape().dims;
            let hidden = l.hidden.iter().copied();
            let actor: Vec<usize> = std::iter::once(d.obs + d.goal)
                .chain(hidden.clone())
                .chain([d.act])
                .collect();
            let critic: Vec<usize> = std::iter::once(d.obs + d.goal + d.act)
                .chain(hidden)
                .chain([1])
                .collect();
            let flop = 2.0 * crate::peak::ddpg_multiply_adds(&actor, &critic) * l.batch_size as f64;
            let g = r.updates_per_s * flop / 1e9;
            line += &format!(
                " ({:.3} GFLOP of multiply-adds an update: {g:.1} GFLOP/s)",
                flop / 1e9
            );
            gflops = Some(g);
        }
        lines.push(line);
    }
    if let Some(p) = peak {
        let mut line = format!(
            "peak: {} FMA loop on {} threads at once: {:.1} GFLOP/s ({:.1} the slowest thread) on {:?}",
            p.kernel,
            p.threads,
            p.gflops,
            p.slowest_thread_gflops,
            cpu_model()
        );
        if let Some(g) = gflops {
            line += &format!(
                "; the update's products are {:.0} % of it",
                100.0 * g / p.gflops
            );
        }
        lines.push(line);
    }
    lines.join("\n")
}
