//! Durable replay: the store, the normaliser's running sums and the
//! counters, saved every `replay.snapshot_every_s` to one safetensors file
//! in the run's checkpoint folder and read back when a replay starts, so a
//! replay that dies loses at most the episodes of one interval.
//!
//! Layout (E episodes, T_i steps each; readable with
//! `safetensors.numpy.load_file`):
//!
//! | tensor | dtype | shape | holds |
//! | --- | --- | --- | --- |
//! | `steps` | u32 | [E] | T_i, oldest episode first |
//! | `obs` | f32 | [Σ(T_i+1), obs_dim] | each episode's T_i+1 observations, one after another |
//! | `achieved` | f32 | [Σ(T_i+1), goal_dim] | achieved goals, likewise |
//! | `desired` | f32 | [E, goal_dim] | each episode's desired goal |
//! | `actions` | f32 | [ΣT_i, act_dim] | actions, likewise |
//! | `norm_obs_sum`, `norm_obs_sumsq` | f64 | [obs_dim] | normaliser running sums |
//! | `norm_goal_sum`, `norm_goal_sumsq` | f64 | [goal_dim] | likewise |
//!
//! Metadata (strings): `format`, `run_id`, the dims, `capacity`, and the
//! counters named in [`Counters`].

use crate::{Normalizer, RateLimiter, Store, store::Episode};
use anyhow::{Context, Result, bail};
use protocol::Dims;
use protocol::tensorfile::{self, Part, TensorFile};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// The `format` metadata of a snapshot file.
const FORMAT: &str = "hindsight-replay-1";

/// The service's own counters, kept across a restart.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Counters {
    pub sampled: u64,
    pub served: u64,
    pub dropped_batches: u64,
}

/// Everything a snapshot restores.
pub struct Restored {
    pub store: Store,
    pub norm: Normalizer,
    pub counters: Counters,
    /// The rate limiter's (inserted, sampled).
    pub limiter: (f64, f64),
}

/// The bytes of a snapshot of the replay as it stands.
pub fn encode(
    run_id: u64,
    store: &Store,
    norm: &Normalizer,
    limiter: &RateLimiter,
    c: &Counters,
) -> Result<Vec<u8>> {
    let d = store.dims();
    let n = store.episodes();
    let total: usize = (0..n).map(|i| store.episode(i).steps).sum();
    let mut steps = Vec::with_capacity(n);
    let mut obs = Vec::with_capacity((total + n) * d.obs);
    let mut achieved = Vec::with_capacity((total + n) * d.goal);
    let mut desired = Vec::with_capacity(n * d.goal);
    let mut actions = Vec::with_capacity(total * d.act);
    for i in 0..n {
        let e = store.episode(i);
        steps.push(e.steps as u32);
        obs.extend_from_slice(&e.obs);
        achieved.extend_from_slice(&e.achieved);
        desired.extend_from_slice(&e.desired);
        actions.extend_from_slice(&e.actions);
    }
    let (li, ls) = limiter.counters();
    let meta: HashMap<String, String> = [
        ("format", FORMAT.to_string()),
        ("run_id", run_id.to_string()),
        ("obs_dim", d.obs.to_string()),
        ("goal_dim", d.goal.to_string()),
        ("act_dim", d.act.to_string()),
        ("max_steps", d.max_steps.to_string()),
        ("capacity", store.capacity().to_string()),
        (
            "inserted_transitions",
            store.inserted_transitions().to_string(),
        ),
        ("inserted_episodes", store.inserted_episodes.to_string()),
        ("evicted_episodes", store.evicted_episodes.to_string()),
        ("norm_obs_count", norm.obs.count().to_string()),
        ("norm_goal_count", norm.goal.count().to_string()),
        ("sampled", c.sampled.to_string()),
        ("served", c.served.to_string()),
        ("dropped_batches", c.dropped_batches.to_string()),
        ("limiter_inserted", li.to_string()),
        ("limiter_sampled", ls.to_string()),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    let parts = [
        Part::u32s("steps", &steps),
        Part::f32s("obs", &obs).rows(d.obs),
        Part::f32s("achieved", &achieved).rows(d.goal),
        Part::f32s("desired", &desired).rows(d.goal),
        Part::f32s("actions", &actions).rows(d.act),
        Part::f64s("norm_obs_sum", norm.obs.sum()),
        Part::f64s("norm_obs_sumsq", norm.obs.sumsq()),
        Part::f64s("norm_goal_sum", norm.goal.sum()),
        Part::f64s("norm_goal_sumsq", norm.goal.sumsq()),
    ];
    tensorfile::encode(&parts, meta)
}

/// What a snapshot's episodes are checked against: what a live episode is.
pub struct Expect<'a> {
    pub run_id: u64,
    pub dims: Dims,
    /// Bound on every observation and goal value (`EnvSpec::value_bound`).
    pub value_bound: f32,
    /// Action count of a discrete action space; continuous actions lie in [-1, 1].
    pub discrete_actions: Option<usize>,
    pub capacity: usize,
    /// The most transitions this run can have inserted
    /// ([`protocol::RunConfig::env_step_ceiling`]).
    pub env_step_ceiling: u64,
    /// The normaliser the sums are put back into (its clip and eps).
    pub norm: &'a Normalizer,
}

/// Reads a snapshot back, trusting nothing in it: it must be this run's,
/// of these dims, and every episode must pass the checks a live episode
/// passes (length, actions in the action space, finite values within the
/// environment's bound).
pub fn load(path: &Path, x: &Expect) -> Result<Restored> {
    decode(TensorFile::open(path)?, path, x)
}

/// [`load`] with what a run of `cfg` expects: the check a replay of that
/// run makes when it starts, and `hindsight launch --resume` before it
/// starts any process.
pub fn load_for(cfg: &protocol::RunConfig, path: &Path) -> Result<Restored> {
    let protocol::RunShape { spec, dims } = cfg.shape();
    let norm = Normalizer::of(cfg);
    load(
        path,
        &Expect {
            run_id: cfg.run.run_id,
            dims,
            value_bound: spec.value_bound,
            discrete_actions: spec.discrete_actions,
            capacity: cfg.replay.capacity,
            env_step_ceiling: cfg.env_step_ceiling(),
            norm: &norm,
        },
    )
}

/// [`load`] of bytes already read (`path` names them in errors).
pub fn load_bytes(path: &Path, bytes: Vec<u8>, x: &Expect) -> Result<Restored> {
    decode(TensorFile::from_bytes(path, bytes)?, path, x)
}

fn decode(f: TensorFile, path: &Path, x: &Expect) -> Result<Restored> {
    let (run_id, dims) = (x.run_id, &x.dims);
    let p = path.display();
    if f.meta("format")? != FORMAT {
        bail!("{p} is not a replay snapshot of this version ({FORMAT})");
    }
    if f.num("run_id")? != run_id {
        bail!(
            "{p} belongs to run {}, not to this run ({run_id})",
            f.num("run_id")?
        );
    }
    let (o, g, a) = (dims.obs, dims.goal, dims.act);
    if [f.num("obs_dim")?, f.num("goal_dim")?, f.num("act_dim")?] != [o as u64, g as u64, a as u64]
    {
        bail!("{p} holds episodes of other dimensions than this run's");
    }
    let steps = f.u32s("steps")?;
    let obs = f.f32s("obs")?;
    let achieved = f.f32s("achieved")?;
    let desired = f.f32s("desired")?;
    let actions = f.f32s("actions")?;
    let n = steps.len();
    if steps.iter().any(|&t| t == 0 || t as usize > dims.max_steps) {
        bail!("{p} holds an episode of an impossible length");
    }
    let total: usize = steps.iter().map(|&t| t as usize).sum();
    if obs.len() != (total + n) * o
        || achieved.len() != (total + n) * g
        || desired.len() != n * g
        || actions.len() != total * a
    {
        bail!("{p} is inconsistent: its tensors do not match its episode lengths");
    }
    let plausible = |v: &[f32]| v.iter().all(|v| v.is_finite() && v.abs() <= x.value_bound);
    if !(plausible(&obs) && plausible(&achieved) && plausible(&desired)) {
        bail!("{p} holds values that are not finite or beyond the environment's bound");
    }
    if protocol::validate_actions(&actions, x.discrete_actions).is_err() {
        bail!("{p} holds actions outside the action space");
    }
    let mut episodes = Vec::with_capacity(n);
    let (mut so, mut sg, mut sa) = (0, 0, 0);
    for (i, &t) in steps.iter().enumerate() {
        let t = t as usize;
        episodes.push(Episode {
            steps: t,
            obs: obs[so..so + (t + 1) * o].to_vec(),
            achieved: achieved[sg..sg + (t + 1) * g].to_vec(),
            desired: desired[i * g..(i + 1) * g].to_vec(),
            actions: actions[sa..sa + t * a].to_vec(),
        });
        so += (t + 1) * o;
        sg += (t + 1) * g;
        sa += t * a;
    }
    let inserted = f.num("inserted_transitions")?;
    let (inserted_episodes, evicted) = (f.num("inserted_episodes")?, f.num("evicted_episodes")?);
    check_counters(
        &p.to_string(),
        x,
        [n as u64, total as u64],
        [inserted_episodes, evicted, inserted],
    )?;
    let store = Store::restore(
        *dims,
        x.capacity,
        episodes,
        inserted,
        inserted_episodes,
        evicted,
    );
    let mut norm = x.norm.clone();
    let sums = [
        f.f64s("norm_obs_sum")?,
        f.f64s("norm_obs_sumsq")?,
        f.f64s("norm_goal_sum")?,
        f.f64s("norm_goal_sumsq")?,
    ];
    let counts = [f.real("norm_obs_count")?, f.real("norm_goal_count")?];
    let fits = sums.iter().flatten().all(|x| x.is_finite())
        && counts.iter().all(|c| c.is_finite() && *c >= 0.0)
        && norm.obs.set(&sums[0], &sums[1], counts[0])
        && norm.goal.set(&sums[2], &sums[3], counts[1]);
    if !fits {
        bail!("{p} holds normaliser sums that do not fit this run");
    }
    let counters = Counters {
        sampled: f.num("sampled")?,
        served: f.num("served")?,
        dropped_batches: f.num("dropped_batches")?,
    };
    let limiter = (f.real("limiter_inserted")?, f.real("limiter_sampled")?);
    // The limiter counts what the store and the sampler count.
    if !(limiter.0.is_finite()
        && limiter.1.is_finite()
        && (0.0..=inserted as f64).contains(&limiter.0)
        && (0.0..=counters.sampled as f64).contains(&limiter.1))
    {
        bail!("{p} holds rate-limiter counters beyond what its store and sampler count");
    }
    if counters.dropped_batches > counters.served {
        bail!("{p} counts more dropped batches than batches served");
    }
    Ok(Restored {
        store,
        norm,
        counters,
        limiter,
    })
}

/// The store's counters against what it holds and what the run allows: a
/// restored counter is believed only where it can be true. `held` is
/// (episodes, transitions); `counted` (inserted episodes, evicted episodes,
/// inserted transitions).
fn check_counters(p: &str, x: &Expect, held: [u64; 2], counted: [u64; 3]) -> Result<()> {
    let [episodes, transitions] = held;
    let [inserted_episodes, evicted, inserted] = counted;
    if inserted < transitions || episodes.saturating_add(evicted) > inserted_episodes {
        bail!("{p} is inconsistent: it holds more than it counts as inserted");
    }
    if inserted < inserted_episodes || inserted > inserted_episodes * x.dims.max_steps as u64 {
        bail!(
            "{p} is inconsistent: {inserted} transitions cannot make {inserted_episodes} episodes"
        );
    }
    if inserted > x.env_step_ceiling {
        bail!(
            "{p} claims {inserted} inserted transitions, more than this run can take ({}): a forged or damaged counter",
            x.env_step_ceiling
        );
    }
    Ok(())
}

/// Writes snapshots on a thread of their own, so the disk never holds up
/// the replay's loop: the loop encodes (a copy in memory), the thread
/// writes, fsyncs and renames. One write at a time; an interval that comes
/// while one is still going is skipped.
pub struct Snapshotter {
    path: PathBuf,
    every: Duration,
    last: Instant,
    jobs: Option<mpsc::SyncSender<Vec<u8>>>,
    results: mpsc::Receiver<Result<Duration>>,
    writer: Option<std::thread::JoinHandle<()>>,
    busy: bool,
    pub written: u64,
    pub failed: u64,
}

impl Snapshotter {
    pub fn new(path: PathBuf, every: Duration) -> Self {
        let (jobs, inbox) = mpsc::sync_channel::<Vec<u8>>(1);
        let (done, results) = mpsc::channel();
        let target = path.clone();
        let writer = std::thread::spawn(move || {
            for bytes in inbox {
                let t = Instant::now();
                let r = tensorfile::write_keeping_previous(&target, &bytes).map(|()| t.elapsed());
                if done.send(r).is_err() {
                    break;
                }
            }
        });
        Snapshotter {
            path,
            every,
            last: Instant::now(),
            jobs: Some(jobs),
            results,
            writer: Some(writer),
            busy: false,
            written: 0,
            failed: 0,
        }
    }

    fn collect(&mut self, block: bool) {
        while self.busy {
            let r = if block {
                match self.results.recv() {
                    Ok(r) => r,
                    Err(_) => break,
                }
            } else {
                match self.results.try_recv() {
                    Ok(r) => r,
                    Err(_) => break,
                }
            };
            self.busy = false;
            match r {
                Ok(took) => {
                    self.written += 1;
                    tracing::debug!(path = %self.path.display(), ms = took.as_millis() as u64, "replay snapshot written");
                }
                Err(e) => {
                    self.failed += 1;
                    // The previous snapshot is still whole; say why this one is not.
                    tracing::error!(
                        "replay snapshot not written ({} failures so far): {e:#}",
                        self.failed
                    );
                }
            }
        }
    }

    /// Starts a snapshot when the interval has passed and none is being
    /// written; `encode` is called only then.
    pub fn tick(&mut self, encode: impl FnOnce() -> Result<Vec<u8>>) {
        self.collect(false);
        if self.busy || self.last.elapsed() < self.every {
            return;
        }
        self.last = Instant::now();
        let t = Instant::now();
        match encode() {
            Ok(bytes) => {
                // The loop's share of a snapshot: the copy into bytes.
                tracing::debug!(
                    ms = t.elapsed().as_millis() as u64,
                    "replay snapshot encoded"
                );
                if let Some(jobs) = &self.jobs
                    && jobs.send(bytes).is_ok()
                {
                    self.busy = true;
                }
            }
            Err(e) => {
                self.failed += 1;
                tracing::error!("replay snapshot not encoded: {e:#}");
            }
        }
    }

    /// Writes one last snapshot and waits for it: the replay is stopping.
    pub fn finish(&mut self, encode: impl FnOnce() -> Result<Vec<u8>>) -> Result<()> {
        self.collect(true);
        let t = Instant::now();
        let bytes = encode()?;
        let encoded = t.elapsed();
        let r = tensorfile::write_keeping_previous(&self.path, &bytes);
        match &r {
            Ok(()) => {
                self.written += 1;
                tracing::info!(
                    path = %self.path.display(),
                    mib = bytes.len() as u64 >> 20,
                    encode_ms = encoded.as_millis() as u64,
                    write_ms = (t.elapsed() - encoded).as_millis() as u64,
                    "last replay snapshot written"
                );
            }
            Err(_) => self.failed += 1,
        }
        r.with_context(|| "the replay's last snapshot".to_string())
    }
}

impl Drop for Snapshotter {
    fn drop(&mut self) {
        self.jobs = None;
        if let Some(w) = self.writer.take() {
            let _ = w.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dims() -> Dims {
        Dims {
            obs: 2,
            goal: 1,
            act: 1,
            max_steps: 4,
        }
    }

    fn episode(steps: usize, v: f32) -> Episode {
        Episode {
            steps,
            obs: vec![v; (steps + 1) * 2],
            achieved: vec![v; steps + 1],
            desired: vec![v],
            actions: vec![0.5; steps],
        }
    }

    fn expect(norm: &Normalizer) -> Expect<'_> {
        Expect {
            run_id: 3,
            dims: dims(),
            value_bound: 100.0,
            discrete_actions: None,
            capacity: 10,
            env_step_ceiling: 1_000,
            norm,
        }
    }

    /// A replay's state: four episodes of 4 steps into room for 10
    /// transitions (the first two evicted), and its counters.
    fn snapshot_parts() -> (Store, Normalizer, RateLimiter, Counters) {
        let mut store = Store::new(dims(), 10);
        let mut norm = Normalizer::new(2, 1, 200.0, 0.01);
        for i in 0..4 {
            store.insert(episode(4, i as f32));
            norm.add(&[i as f32, 1.0], &[2.0]);
        }
        let mut limiter = RateLimiter::new(2.0, 1, 100.0);
        limiter.inserted(16);
        limiter.sampled(30);
        let c = Counters {
            sampled: 30,
            served: 3,
            dropped_batches: 1,
        };
        (store, norm, limiter, c)
    }

    fn snapshot_bytes() -> Vec<u8> {
        let (store, norm, limiter, c) = snapshot_parts();
        encode(3, &store, &norm, &limiter, &c).unwrap()
    }

    #[test]
    fn forged_counters_are_refused_though_the_checksum_fits() {
        let bytes = snapshot_bytes();
        let fresh = Normalizer::new(2, 1, 200.0, 0.01);
        let path = Path::new(protocol::run_folder::REPLAY_SNAPSHOT);
        let forged = |k: &str, v: &str| {
            let b = tensorfile::rewrite_meta(&bytes, |m| {
                m.insert(k.into(), v.into());
            })
            .unwrap();
            refused(load_bytes(path, b, &expect(&fresh)))
        };
        assert!(load_bytes(path, bytes.clone(), &expect(&fresh)).is_ok());
        // 10^14 transitions, episodes to match: beyond what the run can take.
        let e = forged("inserted_transitions", "100000000000000");
        assert!(e.contains("cannot make"), "{e}");
        let b = tensorfile::rewrite_meta(&bytes, |m| {
            m.insert("inserted_transitions".into(), "100000000000000".into());
            m.insert("inserted_episodes".into(), "25000000000000".into());
        })
        .unwrap();
        let e = refused(load_bytes(path, b, &expect(&fresh)));
        assert!(e.contains("more than this run can take (1000)"), "{e}");
        assert!(forged("inserted_transitions", "7").contains("more than it counts"));
        assert!(forged("evicted_episodes", "3").contains("more than it counts"));
        assert!(forged("limiter_inserted", "17").contains("rate-limiter"));
        assert!(forged("limiter_sampled", "31").contains("rate-limiter"));
        assert!(forged("dropped_batches", "4").contains("dropped"));
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(10_000))]

        /// Cut short or with a byte changed anywhere, a snapshot is refused
        /// or (a change the format does not see, such as in padding) read
        /// back whole; reading it never panics.
        #[test]
        fn a_damaged_snapshot_is_refused_never_a_panic(
            cut in proptest::prelude::any::<proptest::sample::Index>(),
            at in proptest::prelude::any::<proptest::sample::Index>(),
            xor in 1u8..,
            truncate in proptest::prelude::any::<bool>(),
        ) {
            let mut bytes = snapshot_bytes();
            if truncate {
                bytes.truncate(cut.index(bytes.len()));
            } else {
                let i = at.index(bytes.len());
                bytes[i] ^= xor;
            }
            let fresh = Normalizer::new(2, 1, 200.0, 0.01);
            let path = Path::new(protocol::run_folder::REPLAY_SNAPSHOT);
            if let Ok(r) = load_bytes(path, bytes, &expect(&fresh)) {
                proptest::prop_assert!(!truncate);
                proptest::prop_assert_eq!(r.store.inserted_transitions(), 16);
                proptest::prop_assert_eq!(r.store.episode(1).desired.clone(), vec![3.0]);
                proptest::prop_assert_eq!(r.counters.sampled, 30);
            }
        }
    }

    fn refused(r: Result<Restored>) -> String {
        match r {
            Ok(_) => panic!("a bad snapshot was restored"),
            Err(e) => format!("{e:#}"),
        }
    }

    #[test]
    fn a_snapshot_restores_store_normaliser_and_counters() {
        let (_, norm, _, c) = snapshot_parts();
        let bytes = snapshot_bytes();
        let dir = std::env::temp_dir().join(format!("hs-snap-{}", std::process::id()));
        let path = dir.join(protocol::run_folder::REPLAY_SNAPSHOT);
        tensorfile::write_atomic(&path, &bytes).unwrap();

        let fresh = Normalizer::new(2, 1, 200.0, 0.01);
        let r = load(&path, &expect(&fresh)).unwrap();
        assert_eq!(r.counters, c);
        assert_eq!(r.limiter, (16.0, 30.0));
        assert_eq!(
            (
                r.store.len(),
                r.store.episodes(),
                r.store.inserted_transitions()
            ),
            (8, 2, 16)
        );
        assert_eq!(
            (r.store.inserted_episodes, r.store.evicted_episodes),
            (4, 2)
        );
        assert_eq!(r.store.episode(0).obs, episode(4, 2.0).obs);
        assert_eq!(r.store.episode(1).desired, [3.0]);
        let (mut a, mut b) = ([0.0; 6], [0.0; 6]);
        norm.write(&mut a);
        r.norm.write(&mut b);
        assert_eq!(a, b);

        // Not this run's; of other dims; damaged values: each refused, by name.
        let other = Expect {
            run_id: 4,
            ..expect(&fresh)
        };
        assert!(refused(load(&path, &other)).contains("run 3"));
        let wider = Expect {
            dims: Dims { obs: 3, ..dims() },
            ..expect(&fresh)
        };
        assert!(refused(load(&path, &wider)).contains("dimensions"));
        let tight = Expect {
            value_bound: 2.5,
            ..expect(&fresh)
        };
        assert!(refused(load(&path, &tight)).contains("bound"));
        let discrete = Expect {
            discrete_actions: Some(2),
            ..expect(&fresh)
        };
        assert!(refused(load(&path, &discrete)).contains("action"));
        std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
        assert!(
            refused(load(&path, &expect(&fresh))).contains(protocol::run_folder::REPLAY_SNAPSHOT)
        );
        std::fs::remove_dir_all(dir).unwrap();
    }
}
