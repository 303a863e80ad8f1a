//! What the algorithms share, written once: parameter ids and restoring
//! them, a network's saved training state with its Adam state, Polyak
//! averaging, a continuous batch as input tensors, target clipping, one
//! optimiser step, and the settings section helper. The networks
//! themselves live in the policy crate.

use anyhow::{Result, bail};
use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
pub use policy::net::*;
use protocol::BatchView;
use serde::Serialize;
use serde::de::DeserializeOwned;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

struct Ids<'a>(&'a mut Vec<u64>);

impl ModuleVisitor for Ids<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.0.push(param.id.val());
    }
}

/// Parameter ids in visit order: the optimiser keys its state by them.
pub fn param_ids<M: Module>(m: &M) -> Vec<u64> {
    let mut ids = Vec::new();
    m.visit(&mut Ids(&mut ids));
    ids
}

struct Restore<'a> {
    load: FlatLoader<'a>,
    ids: &'a [u64],
    k: usize,
}

impl ModuleMapper for Restore<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let id = burn::module::ParamId::from(self.ids[self.k]);
        self.k += 1;
        let loaded = self.load.map_float(param);
        Param::initialized(id, loaded.val())
    }
}

/// Like [`from_flat`], and gives the parameters the saved `ids`, so that
/// an optimiser state saved beside them applies to them again.
pub fn restore_flat<M: Module>(m: M, flat: &[f32], ids: &[u64]) -> M {
    let mut r = Restore {
        load: FlatLoader { flat, at: 0 },
        ids,
        k: 0,
    };
    let m = m.map(&mut r);
    assert_eq!(r.load.at, flat.len(), "flat weights do not fit the network");
    assert_eq!(r.k, ids.len(), "parameter ids do not fit the network");
    m
}

/// One network's training state, as a learner checkpoint holds it.
#[derive(Debug, Clone, PartialEq)]
pub struct NetState {
    pub name: String,
    pub weights: Vec<f32>,
    /// Parameter ids, in the order of `weights`.
    pub ids: Vec<u64>,
    /// The optimiser's state (burn's record bytes), for trained networks.
    pub optim: Option<Vec<u8>>,
}

impl NetState {
    pub fn of<M: Module>(name: &str, m: &M, optim: Option<&burn::optim::ModuleOptimizer>) -> Self {
        let mut weights = Vec::new();
        to_flat(m, &mut weights);
        NetState {
            name: name.to_string(),
            weights,
            ids: param_ids(m),
            optim: optim.map(|o| {
                o.into_bytes()
                    .expect("optimiser state serialises in memory")
                    .to_vec()
            }),
        }
    }
}

/// Finds network `name` among `nets` and checks it fits `like` (same
/// number of weights and parameters).
pub fn take_state<'a, M: Module>(
    nets: &'a [NetState],
    name: &str,
    like: &M,
) -> anyhow::Result<&'a NetState> {
    let s = nets
        .iter()
        .find(|s| s.name == name)
        .ok_or_else(|| anyhow::anyhow!("learner state has no network {name:?}"))?;
    let mut w = Vec::new();
    to_flat(like, &mut w);
    if s.weights.len() != w.len() || s.ids.len() != param_ids(like).len() {
        anyhow::bail!(
            "learner state network {name:?} has {} weights in {} parameters; this run's has {} in {}",
            s.weights.len(),
            s.ids.len(),
            w.len(),
            param_ids(like).len()
        );
    }
    Ok(s)
}

/// An optimiser restored from saved state bytes.
pub fn optim_from(
    fresh: burn::optim::ModuleOptimizer,
    s: &NetState,
) -> anyhow::Result<burn::optim::ModuleOptimizer> {
    match &s.optim {
        Some(b) => fresh
            .from_bytes(burn::tensor::Bytes::from_bytes_vec(b.clone()))
            .map_err(|e| anyhow::anyhow!("optimiser state of {:?}: {e:?}", s.name)),
        None => anyhow::bail!("learner state network {:?} has no optimiser state", s.name),
    }
}

/// Soft target updates, `target ← p · target + (1 − p) · online`, on the
/// flat form (cheap next to an update; done once per cycle).
pub struct Polyak {
    target: Vec<f32>,
    online: Vec<f32>,
}

impl Polyak {
    pub fn new<M: Module>(target: &M) -> Self {
        let mut t = Vec::new();
        to_flat(target, &mut t);
        Polyak {
            target: t,
            online: Vec::new(),
        }
    }

    pub fn step<M: Module, T: Module>(&mut self, online: &M, target: T, p: f32) -> T {
        to_flat(online, &mut self.online);
        for (t, o) in self.target.iter_mut().zip(&self.online) {
            *t = p * *t + (1.0 - p) * o;
        }
        from_flat(target, &self.target)
    }
}

/// A continuous-action batch as the tensors of one update.
pub struct Inputs {
    /// Normalised (observation ‖ goal), autodiff device.
    pub x: Tensor<2>,
    /// The actions taken, autodiff device.
    pub act: Tensor<2>,
    /// Normalised (next observation ‖ goal), plain device.
    pub x2: Tensor<2>,
    pub reward: Tensor<2>,
    /// `1 - done`: zero where the episode ended there (never for the arm
    /// tasks, which end by truncation only).
    pub not_done: Tensor<2>,
}

/// Row buffers that [`Inputs::of`] reuses from update to update.
#[derive(Default)]
pub struct InputBuffers {
    x: Vec<f32>,
    x2: Vec<f32>,
}

/// `rows × cols` values as a tensor on `dev`.
pub fn rows(data: &[f32], cols: usize, dev: &Device) -> Tensor<2> {
    Tensor::<2>::from_data(
        TensorData::new(data.to_vec(), [data.len() / cols, cols]),
        dev,
    )
}

impl Inputs {
    /// `batch` normalised with its own statistics when `norm_clip` is set;
    /// `train` is the autodiff device, `plain` the one targets need no
    /// gradient on.
    pub fn of(
        batch: &BatchView,
        (obs, goal, act): (usize, usize, usize),
        norm_clip: Option<f32>,
        buf: &mut InputBuffers,
        (train, plain): (&Device, &Device),
    ) -> Inputs {
        let b = batch.batch;
        let norm = norm_clip.map(|clip| Norm {
            stats: batch.norm,
            clip,
        });
        fill_inputs(&mut buf.x, batch.obs, batch.goal, norm, (obs, goal), b);
        fill_inputs(
            &mut buf.x2,
            batch.next_obs,
            batch.goal,
            norm,
            (obs, goal),
            b,
        );
        Inputs {
            x: rows(&buf.x, obs + goal, train),
            act: rows(batch.act, act, train),
            x2: rows(&buf.x2, obs + goal, plain),
            reward: rows(batch.reward, 1, plain),
            not_done: rows(batch.done, 1, plain).neg().add_scalar(1.0),
        }
    }

    /// `r + γ (1 - done) · next`, clipped to the range of a return of
    /// rewards in [-1, 0] (`[-1/(1-γ), 0]`) when `clip` is set.
    pub fn target(&self, next: Tensor<2>, gamma: f32, clip: bool) -> Tensor<2> {
        let y = next
            .mul(self.not_done.clone())
            .mul_scalar(gamma)
            .add(self.reward.clone());
        if clip {
            y.clamp(-1.0 / (1.0 - gamma), 0.0)
        } else {
            y
        }
    }
}

/// `net` with the features of each row of `x` and `a` side by side.
pub fn q_of(net: &Mlp, x: &Tensor<2>, a: Tensor<2>) -> Tensor<2> {
    net.forward(Tensor::cat(vec![x.clone(), a], 1))
}

/// Nanoseconds threads spent in backward passes and in Adam steps, summed
/// over the threads, for the learner's profile: process-wide, since the
/// networks of one update are stepped side by side on the pool's threads.
static BACKWARD_NS: AtomicU64 = AtomicU64::new(0);
static ADAM_NS: AtomicU64 = AtomicU64::new(0);

/// (backward, Adam) thread-seconds of every [`step`] in this process so far.
pub fn step_thread_seconds() -> (f64, f64) {
    let s = |a: &AtomicU64| a.load(Ordering::Relaxed) as f64 / 1e9;
    (s(&BACKWARD_NS), s(&ADAM_NS))
}

/// One Adam step of `net` down the gradient of `loss`.
pub fn step(net: Mlp, optim: &mut ModuleOptimizer, loss: Tensor<1>, lr: f64) -> Mlp {
    let t = Instant::now();
    let grads = GradientsParams::from_grads(loss.backward(), &net);
    let backward = t.elapsed();
    let net = optim.step(lr, net, grads);
    let ns = |d: std::time::Duration| d.as_nanos() as u64;
    BACKWARD_NS.fetch_add(ns(backward), Ordering::Relaxed);
    ADAM_NS.fetch_add(ns(t.elapsed() - backward), Ordering::Relaxed);
    net
}

/// A network moved out of its place (an optimiser step takes it by value).
pub fn take(m: &mut Mlp) -> Mlp {
    std::mem::replace(m, Mlp::empty())
}

/// A trained network and its Adam state put back from `nets` (checked
/// first by [`take_state`]; nothing changes when it does not fit).
pub fn restore_trained(
    nets: &[NetState],
    name: &str,
    net: &mut Mlp,
    optim: &mut ModuleOptimizer,
) -> Result<()> {
    let s = take_state(nets, name, net)?;
    let placeholder = burn::optim::AdamConfig::new().init();
    *optim = optim_from(std::mem::replace(optim, placeholder), s)?;
    *net = restore_flat(take(net), &s.weights, &s.ids);
    Ok(())
}

/// Checks that `nets` hold every named network and that each fits, before
/// a restore changes anything.
pub fn check_states(nets: &[NetState], parts: &[(&str, &Mlp)]) -> Result<()> {
    for (name, like) in parts {
        take_state(nets, name, *like)?;
    }
    Ok(())
}

/// A target network put back from `nets`, with its Polyak average.
pub fn restore_target(nets: &[NetState], name: &str, net: &mut Mlp) -> Result<Polyak> {
    let s = take_state(nets, name, net)?;
    *net = restore_flat(take(net), &s.weights, &s.ids);
    Ok(Polyak::new(net))
}

/// Twin critics (TD3, SAC): two critics, each with its target, Adam state
/// and Polyak average, saved as `critic_1`, `critic_1_target`, `critic_2`,
/// `critic_2_target`.
pub struct Twin {
    pub nets: [Mlp; 2],
    pub targets: [Mlp; 2],
    pub optims: [ModuleOptimizer; 2],
    avgs: [Polyak; 2],
}

const TWIN: [&str; 2] = ["critic_1", "critic_2"];
const TWIN_TARGETS: [&str; 2] = ["critic_1_target", "critic_2_target"];

impl Twin {
    /// Two critics of `sizes` on `device`, their targets equal to them.
    pub fn new(sizes: &[usize], device: &Device, adam: &burn::optim::AdamConfig) -> Self {
        let nets = [Mlp::new(sizes, device), Mlp::new(sizes, device)];
        let targets = [nets[0].valid(), nets[1].valid()];
        Twin {
            avgs: [Polyak::new(&targets[0]), Polyak::new(&targets[1])],
            nets,
            targets,
            optims: [adam.init(), adam.init()],
        }
    }

    /// The smaller of the two target critics' values at (`x`, `a`).
    pub fn min_target(&self, x: &Tensor<2>, a: Tensor<2>) -> Tensor<2> {
        q_of(&self.targets[0], x, a.clone()).min_pair(q_of(&self.targets[1], x, a))
    }

    /// Both critics with no gradient of their own, for an actor's loss.
    pub fn frozen(&self) -> [Mlp; 2] {
        [
            self.nets[0].clone().no_grad(),
            self.nets[1].clone().no_grad(),
        ]
    }

    /// Each critic's mean squared error against `y` at the batch's (x, a),
    /// with the errors' values and critic 1's mean Q.
    pub fn losses(nets: &[Mlp; 2], inp: &Inputs, y: Tensor<2>) -> ([Tensor<1>; 2], [f32; 2], f32) {
        let loss = |c: &Mlp| {
            let q = q_of(c, &inp.x, inp.act.clone());
            (q.clone(), (q - y.clone()).square().mean())
        };
        let ((q1, l1), (_, l2)) = (loss(&nets[0]), loss(&nets[1]));
        let mean_q = q1.mean().into_scalar::<f32>();
        let values = [
            l1.clone().into_scalar::<f32>(),
            l2.clone().into_scalar::<f32>(),
        ];
        ([l1, l2], values, mean_q)
    }

    /// One Adam step of each critic down its loss.
    pub fn step(&mut self, [l1, l2]: [Tensor<1>; 2], lr: f64) {
        let [o1, o2] = &mut self.optims;
        let (c1, c2) = (take(&mut self.nets[0]), take(&mut self.nets[1]));
        self.nets = [step(c1, o1, l1, lr), step(c2, o2, l2, lr)];
    }

    /// Both targets a Polyak step towards their critics.
    pub fn update_targets(&mut self, polyak: f32) {
        for i in 0..2 {
            let t = take(&mut self.targets[i]);
            self.targets[i] = self.avgs[i].step(&self.nets[i], t, polyak);
        }
    }

    /// The four networks' states, appended to `nets`.
    pub fn save(&self, nets: &mut Vec<NetState>) {
        for i in 0..2 {
            nets.push(NetState::of(TWIN[i], &self.nets[i], Some(&self.optims[i])));
            nets.push(NetState::of(TWIN_TARGETS[i], &self.targets[i], None));
        }
    }

    /// The parts a restore checks before it changes anything.
    pub fn parts(&self) -> [(&'static str, &Mlp); 4] {
        [
            (TWIN[0], &self.nets[0]),
            (TWIN[1], &self.nets[1]),
            (TWIN_TARGETS[0], &self.targets[0]),
            (TWIN_TARGETS[1], &self.targets[1]),
        ]
    }

    /// Put back from `nets` (checked first with [`Twin::parts`]).
    pub fn restore(&mut self, nets: &[NetState]) -> Result<()> {
        for i in 0..2 {
            restore_trained(nets, TWIN[i], &mut self.nets[i], &mut self.optims[i])?;
            self.avgs[i] = restore_target(nets, TWIN_TARGETS[i], &mut self.targets[i])?;
        }
        Ok(())
    }
}

/// An algorithm's constructor: (obs, goal, action) sizes, the learner
/// section, its settings, the seed, the device.
pub type New<S, A> =
    fn((usize, usize, usize), &protocol::config::LearnerSection, S, u64, Device) -> A;

/// An algorithm of a run: its settings read from the run's section, then
/// `new` with the run's shapes, learner section and seed.
pub fn for_run<S: Settings, A>(
    cfg: &protocol::RunConfig,
    name: &str,
    device: Device,
    new: New<S, A>,
) -> Result<A> {
    let d = cfg.shape().dims;
    let s = settings_of(cfg, name)?;
    Ok(new(
        (d.obs, d.goal, d.act),
        &cfg.learner,
        s,
        cfg.run.seed,
        device,
    ))
}

/// What an algorithm's settings section must say of itself.
pub trait Settings: Serialize + DeserializeOwned + Default {
    /// Refuses a value out of its range, naming the key (`key must be ...`).
    fn check(&self) -> Result<()>;

    /// Defaults that follow from the run (an action's size), made concrete.
    fn for_run(self, _cfg: &protocol::RunConfig) -> Self {
        self
    }
}

/// A settings section as given, read as `S` (a key missing takes its
/// default), checked, and written back whole for `cfg`.
pub fn section<S: Settings>(given: &toml::Table, cfg: &protocol::RunConfig) -> Result<toml::Table> {
    let s = read_section::<S>(given)?.for_run(cfg);
    match toml::Value::try_from(&s)? {
        toml::Value::Table(t) => Ok(t),
        _ => bail!("settings do not serialise to a table"),
    }
}

/// The section read as `S` and checked.
pub fn read_section<S: Settings>(given: &toml::Table) -> Result<S> {
    let s: S = toml::Value::Table(given.clone())
        .try_into()
        .map_err(|e: toml::de::Error| anyhow::anyhow!("{}", e.message().trim()))?;
    s.check()?;
    Ok(s)
}

/// The run's settings of algorithm `name` (its defaults where it gives none).
pub fn settings_of<S: Settings>(cfg: &protocol::RunConfig, name: &str) -> Result<S> {
    let s = match cfg.learner.sections.get(name) {
        Some(t) => read_section(t).map_err(|e| anyhow::anyhow!("learner.{name}.{e:#}"))?,
        None => S::default(),
    };
    Ok(s.for_run(cfg))
}

/// Adam on one scalar (SAC's log temperature), with its state in the open
/// so that a checkpoint carries it as four numbers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScalarAdam {
    pub value: f32,
    m: f32,
    v: f32,
    t: f32,
}

impl ScalarAdam {
    const BETAS: (f32, f32) = (0.9, 0.999);

    pub fn new(value: f32) -> Self {
        ScalarAdam {
            value,
            m: 0.0,
            v: 0.0,
            t: 0.0,
        }
    }

    /// One step down `grad` (burn's and PyTorch's Adam, bias-corrected).
    pub fn step(&mut self, grad: f32, lr: f32, eps: f32) {
        let (b1, b2) = Self::BETAS;
        self.t += 1.0;
        self.m = b1 * self.m + (1.0 - b1) * grad;
        self.v = b2 * self.v + (1.0 - b2) * grad * grad;
        let m_hat = self.m / (1.0 - b1.powf(self.t));
        let v_hat = self.v / (1.0 - b2.powf(self.t));
        self.value -= lr * m_hat / (v_hat.sqrt() + eps);
    }

    /// As a checkpoint's network state: `[value, m, v, t]`.
    pub fn state(&self, name: &str) -> NetState {
        NetState {
            name: name.to_string(),
            weights: vec![self.value, self.m, self.v, self.t],
            ids: Vec::new(),
            optim: None,
        }
    }

    pub fn restore(nets: &[NetState], name: &str) -> Result<Self> {
        let s = nets
            .iter()
            .find(|s| s.name == name)
            .ok_or_else(|| anyhow::anyhow!("learner state has no {name:?}"))?;
        let &[value, m, v, t] = s.weights.as_slice() else {
            bail!(
                "learner state {name:?} holds {} numbers, not 4",
                s.weights.len()
            );
        };
        if !(v >= 0.0 && t >= 0.0 && t.fract() == 0.0) {
            bail!(
                "learner state {name:?} is not an Adam state: {:?}",
                s.weights
            );
        }
        Ok(ScalarAdam { value, m, v, t })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scalar_adam_steps_as_adam_does_and_round_trips() {
        let _rng = crate::shared::testing::rng_lock();
        let mut a = ScalarAdam::new(0.0);
        // The first bias-corrected step is lr · sign(grad), whatever its size.
        a.step(-3.0, 0.01, 1e-8);
        assert!((a.value - 0.01).abs() < 1e-6, "{a:?}");
        // The second: m̂ = (0.9·0.1·-3 + 0.1·1)/(1-0.81)·..., by hand:
        let (m, v) = (
            0.9 * 0.1 * -3.0 + 0.1 * 1.0,
            0.999 * 0.001 * 9.0 + 0.001 * 1.0,
        );
        let (m_hat, v_hat) = (m / (1.0 - 0.81), v / (1.0 - 0.998001));
        let expect = 0.01 - 0.01 * m_hat / (f32::sqrt(v_hat) + 1e-8);
        a.step(1.0, 0.01, 1e-8);
        assert!((a.value - expect).abs() < 1e-6, "{} vs {expect}", a.value);
        let back = ScalarAdam::restore(&[a.state("log_alpha")], "log_alpha").unwrap();
        assert_eq!(back, a);
        let mut bad = a.state("log_alpha");
        bad.weights.pop();
        assert!(ScalarAdam::restore(&[bad], "log_alpha").is_err());
    }
}

/// What the algorithms' unit tests share: one-float observations, goals
/// and actions, one-step episodes, batches written row by row.
#[cfg(test)]
pub mod testing {
    use protocol::Dims;

    /// Held by every test that makes networks: a backend's seed is the
    /// process's, so tests side by side would draw each other's weights.
    pub fn rng_lock() -> std::sync::MutexGuard<'static, ()> {
        static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
        LOCK.lock().unwrap_or_else(|e| e.into_inner())
    }

    pub const DIMS: Dims = Dims {
        obs: 1,
        goal: 1,
        act: 1,
        max_steps: 1,
    };

    /// Algorithm `name`'s learner section with linear networks (no hidden
    /// layer), γ 0.5, nothing normalised or clipped: values a test computes by hand.
    pub fn linear_cfg(name: &str) -> protocol::config::LearnerSection {
        let mut c = protocol::config::LearnerSection::defaults(name);
        c.hidden = vec![];
        c.gamma = 0.5;
        c.normalize = false;
        c.clip_target = false;
        c
    }

    /// A batch of `DIMS` from per-row (obs, goal, act, reward, next, done).
    pub fn batch(rows: &[(f32, f32, f32, f32, f32, f32)]) -> Vec<f32> {
        let b = rows.len();
        let mut p = vec![0.0; protocol::batch_len(&DIMS, b)];
        for (i, r) in rows.iter().enumerate() {
            let cols = [r.0, r.1, r.2, r.3, r.4, r.5];
            for (k, v) in cols.into_iter().enumerate() {
                p[k * b + i] = v;
            }
        }
        p
    }

    /// Sixteen varied rows, for tests that only need some batch.
    pub fn some_rows() -> Vec<(f32, f32, f32, f32, f32, f32)> {
        (0..16)
            .map(|i| {
                let f = i as f32 / 16.0 - 0.5;
                (f, -f, f * 0.5, -1.0, f + 0.1, 0.0)
            })
            .collect()
    }
}
