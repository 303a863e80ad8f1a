//! SAC (Haarnoja et al. 2018, with the learned temperature of the second
//! paper) with HER: a squashed Gaussian policy `a = tanh(μ + σ ε)`, twin
//! critics regressed on `r + γ (min Q'(s', a') - α log π(a'|s'))` with
//! `a' ~ π(·|s')` (clipped as DDPG's when `learner.clip_target` is set),
//! the policy's loss `mean(α log π(a|s) - min Q(s, a))` through the
//! reparameterised sample, and the temperature `α = exp(log α)` learned
//! towards the target entropy `-|A|`. Actors sample the policy; the
//! evaluator acts with its mean, `tanh(μ)`. As for DDPG, both gradients
//! come from the same parameters, and the target critics are
//! Polyak-averaged on the run's cycle.

use crate::shared::{
    Head, InputBuffers, Inputs, LOG_STD_RANGE, Mlp, NetState, ScalarAdam, Twin, check_states,
    mlp_sizes, q_of, restore_trained, rows, step, take, to_flat,
};
use crate::{Actions, Algorithm, Slice, UpdateStats};
use anyhow::{Result, bail};
use burn::module::Module;
use burn::optim::{AdamConfig, ModuleOptimizer};
use burn::tensor::activation::softplus;
use burn::tensor::{Device, Tensor};
use protocol::config::{Closed, LearnerSection, Open, real};
use protocol::{BatchView, RunConfig};
use rand::{Rng, SeedableRng, rngs::SmallRng};
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

pub static SLICE: Slice = Slice {
    name: "sac",
    actions: Actions::Continuous,
    head: Head::SquashedGaussian,
    keys: &["init_alpha", "learn_alpha", "target_entropy", "alpha_lr"],
    settings: crate::shared::section::<Settings>,
    build: |cfg, device| {
        let sac = crate::shared::for_run(cfg, SLICE.name, device, Sac::new)?;
        Ok(Box::new(sac))
    },
};

/// `[learner.sac]`: Stable-Baselines3's defaults (`ent_coef = "auto"`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Settings {
    /// The temperature α at the start.
    pub init_alpha: f64,
    /// Learn α towards `target_entropy` (otherwise it stays `init_alpha`).
    pub learn_alpha: bool,
    /// The policy's entropy α is tuned to; by default `-|A|`, filled in
    /// once the action's size is known.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub target_entropy: Option<f64>,
    /// Adam's step size for log α; by default `learner.lr`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub alpha_lr: Option<f64>,
}

impl Default for Settings {
    fn default() -> Self {
        Settings {
            init_alpha: 1.0,
            learn_alpha: true,
            target_entropy: None,
            alpha_lr: None,
        }
    }
}

impl crate::shared::Settings for Settings {
    fn check(&self) -> Result<()> {
        real("init_alpha", self.init_alpha, Open(0.0), Closed(1e3))?;
        if let Some(h) = self.target_entropy {
            real("target_entropy", h, Closed(-1e4), Closed(1e4))?;
        }
        if let Some(lr) = self.alpha_lr {
            real("alpha_lr", lr, Open(0.0), Open(1.0))?;
        }
        Ok(())
    }

    fn for_run(self, cfg: &RunConfig) -> Self {
        match cfg.env.spec() {
            Some(spec) => self.concrete(spec.act_dim, cfg.learner.lr),
            None => self,
        }
    }
}

impl Settings {
    /// Every default made concrete for an action of `act_dim` entries.
    pub fn concrete(self, act_dim: usize, lr: f64) -> Self {
        Settings {
            target_entropy: Some(self.target_entropy.unwrap_or(-(act_dim as f64))),
            alpha_lr: Some(self.alpha_lr.unwrap_or(lr)),
            ..self
        }
    }

    fn target_entropy(&self) -> f32 {
        self.target_entropy.unwrap_or(0.0) as f32
    }

    fn alpha_lr(&self) -> f32 {
        self.alpha_lr.unwrap_or(1e-3) as f32
    }
}

pub struct Sac {
    actor: Mlp,
    actor_optim: ModuleOptimizer,
    twin: Twin,
    log_alpha: ScalarAdam,
    pub actor_sizes: Vec<usize>,
    dims: (usize, usize, usize),
    s: Settings,
    gamma: f32,
    lr: f64,
    adam_epsilon: f32,
    polyak: f32,
    clip_target: bool,
    norm_clip: Option<f32>,
    device: Device,
    plain: Device,
    /// Draws the reparameterisation noise.
    rng: SmallRng,
    pub updates: u64,
    buf: InputBuffers,
    eps: Vec<f32>,
    flat: Vec<f32>,
}

/// `ln √(2π)`.
const HALF_LN_2PI: f32 = 0.918_938_5;

/// A squashed Gaussian sample from policy outputs `out` (μ ‖ log σ, one
/// row per state) with standard normal noise `eps`: the action `tanh(u)`,
/// `u = μ + σ ε`, and its log density, summed over the action's entries.
/// `log(1 - tanh²u)` is written as `2 (ln 2 - u - softplus(-2u))`, which
/// stays finite where the squash saturates.
pub(crate) fn squashed_sample(out: Tensor<2>, eps: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
    let a = out.dims()[1] / 2;
    let mean = out.clone().narrow(1, 0, a);
    let log_std = out.narrow(1, a, a).clamp(LOG_STD_RANGE.0, LOG_STD_RANGE.1);
    let u = mean + log_std.clone().exp() * eps.clone();
    let gauss = (eps.square().mul_scalar(-0.5) - log_std).sub_scalar(HALF_LN_2PI);
    let squash = (u.clone().neg() - softplus(u.clone().mul_scalar(-2.0), 1.0))
        .add_scalar(std::f32::consts::LN_2)
        .mul_scalar(2.0);
    let logp = (gauss - squash).sum_dim(1);
    (u.tanh(), logp)
}

impl Sac {
    pub fn new(
        dims: (usize, usize, usize),
        cfg: &LearnerSection,
        s: Settings,
        seed: u64,
        device: Device,
    ) -> Self {
        let (obs, goal, act) = dims;
        device.seed(seed);
        let actor_sizes = mlp_sizes(obs + goal, &cfg.hidden, Head::SquashedGaussian.width(act));
        let critic_sizes = mlp_sizes(obs + goal + act, &cfg.hidden, 1);
        let ad = device.clone().autodiff();
        let actor = Mlp::new(&actor_sizes, &ad);
        let adam = AdamConfig::new().with_epsilon(cfg.adam_epsilon);
        let twin = Twin::new(&critic_sizes, &ad, &adam);
        Sac {
            plain: twin.targets[0].devices()[0].clone(),
            twin,
            actor,
            actor_optim: adam.init(),
            log_alpha: ScalarAdam::new(s.init_alpha.ln() as f32),
            actor_sizes,
            dims,
            s: s.concrete(act, cfg.lr),
            gamma: cfg.gamma,
            lr: cfg.lr,
            adam_epsilon: cfg.adam_epsilon,
            polyak: cfg.polyak,
            clip_target: cfg.clip_target,
            norm_clip: cfg.normalize.then_some(cfg.norm_clip),
            device: ad,
            rng: SmallRng::seed_from_u64(seed ^ 0x5ac),
            updates: 0,
            buf: InputBuffers::default(),
            eps: Vec::new(),
            flat: Vec::new(),
        }
    }

    pub fn alpha(&self) -> f32 {
        self.log_alpha.value.exp()
    }

    /// Standard normal noise for `b` rows of actions, on `dev`.
    fn noise(&mut self, b: usize, dev: &Device) -> Tensor<2> {
        self.eps.clear();
        for _ in 0..b * self.dims.2 {
            self.eps.push(self.rng.sample(StandardNormal));
        }
        rows(&self.eps, self.dims.2, dev)
    }
}

/// The twin critics' losses against the soft target, with their values
/// and critic 1's mean Q. `next` is the policy's sample at s' (constants).
fn critic_losses(
    twin: &Twin,
    inp: &Inputs,
    (a2, logp2): (Tensor<2>, Tensor<2>),
    (gamma, clip, alpha): (f32, bool, f32),
) -> ([Tensor<1>; 2], [f32; 2], f32) {
    let q2 = twin.min_target(&inp.x2, a2);
    let y = inp.target(q2 - logp2.mul_scalar(alpha), gamma, clip);
    Twin::losses(&twin.nets, inp, y)
}

/// The policy's loss `mean(α log π - min Q)` through frozen critics, with
/// its value and the mean log density (for the temperature's step).
fn actor_loss(
    actor: &Mlp,
    frozen: &[Mlp; 2],
    x: &Tensor<2>,
    eps: Tensor<2>,
    alpha: f32,
) -> (Tensor<1>, f32, f32) {
    let (a, logp) = squashed_sample(actor.forward(x.clone()), eps);
    let q = q_of(&frozen[0], x, a.clone()).min_pair(q_of(&frozen[1], x, a));
    let mean_logp = logp.clone().mean().into_scalar::<f32>();
    let loss = (logp.mul_scalar(alpha) - q).mean();
    let value = loss.clone().into_scalar::<f32>();
    (loss, value, mean_logp)
}

impl Algorithm for Sac {
    fn update(&mut self, batch: &BatchView) -> UpdateStats {
        let b = batch.batch;
        let (plain, train) = (self.plain.clone(), self.device.clone());
        let (eps2, eps) = (self.noise(b, &plain), self.noise(b, &train));
        let inp = Inputs::of(
            batch,
            self.dims,
            self.norm_clip,
            &mut self.buf,
            (&train, &plain),
        );
        let alpha = self.alpha();
        // The policy's sample at s', a constant of the critics' targets.
        let next = squashed_sample(self.actor.valid().forward(inp.x2.clone()), eps2);
        let frozen = self.twin.frozen();
        let settings = (self.gamma, self.clip_target, alpha);
        let (twin, actor) = (&self.twin, &self.actor);
        let ((c_losses, values, mean_q), (a_loss, actor_loss, mean_logp)) = rayon::join(
            || critic_losses(twin, &inp, next, settings),
            || actor_loss(actor, &frozen, &inp.x, eps, alpha),
        );
        let loss = (values[0] + values[1]) / 2.0;
        let skipped = !(loss.is_finite()
            && actor_loss.is_finite()
            && mean_q.is_finite()
            && mean_logp.is_finite());
        if !skipped {
            let lr = self.lr;
            let twin = &mut self.twin;
            let (actor, a_optim) = (take(&mut self.actor), &mut self.actor_optim);
            let ((), actor) = rayon::join(
                || twin.step(c_losses, lr),
                || step(actor, a_optim, a_loss, lr),
            );
            self.actor = actor;
            if self.s.learn_alpha {
                // d/d(log α) of -log α · (log π + target entropy).
                let grad = -(mean_logp + self.s.target_entropy());
                self.log_alpha
                    .step(grad, self.s.alpha_lr(), self.adam_epsilon);
            }
            self.updates += 1;
        }
        UpdateStats {
            loss,
            actor_loss,
            mean_q,
            skipped,
        }
    }

    fn update_target(&mut self) {
        self.twin.update_targets(self.polyak);
    }

    fn policy_weights(&mut self) -> &[f32] {
        to_flat(&self.actor, &mut self.flat);
        &self.flat
    }

    fn policy_sizes(&self) -> &[usize] {
        &self.actor_sizes
    }

    fn head(&self) -> Head {
        SLICE.head
    }

    fn updates(&self) -> u64 {
        self.updates
    }

    fn state(&self) -> Vec<NetState> {
        let mut nets = vec![
            NetState::of("actor", &self.actor, Some(&self.actor_optim)),
            self.log_alpha.state("log_alpha"),
        ];
        self.twin.save(&mut nets);
        nets
    }

    fn restore(&mut self, nets: &[NetState], updates: u64) -> Result<()> {
        let mut parts = vec![("actor", &self.actor)];
        parts.extend(self.twin.parts());
        check_states(nets, &parts)?;
        let log_alpha = ScalarAdam::restore(nets, "log_alpha")?;
        if !log_alpha.value.is_finite() {
            bail!("learner state log_alpha is not finite");
        }
        restore_trained(nets, "actor", &mut self.actor, &mut self.actor_optim)?;
        self.twin.restore(nets)?;
        self.log_alpha = log_alpha;
        self.updates = updates;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::shared::from_flat;
    use crate::shared::testing::{DIMS, batch, some_rows};
    use burn::tensor::TensorData;

    fn linear_cfg() -> LearnerSection {
        crate::shared::testing::linear_cfg("sac")
    }

    /// The log density of a squashed Gaussian sample, by hand.
    fn logp_by_hand(mean: f32, log_std: f32, eps: f32) -> (f32, f32) {
        let u = mean + log_std.exp() * eps;
        let gauss = -0.5 * eps * eps - log_std - 0.5 * (2.0 * std::f32::consts::PI).ln();
        (u.tanh(), gauss - (1.0 - u.tanh().powi(2)).ln())
    }

    #[test]
    fn the_squashed_sample_and_its_log_density_match_the_formula() {
        let _rng = crate::shared::testing::rng_lock();
        let dev = Device::flex();
        // Two rows of a 2-entry action: (μ1, μ2, log σ1, log σ2).
        let out = [0.3f32, -1.0, -0.5, 0.2, 1.5, 0.0, -25.0, 1.0];
        let eps = [0.7f32, -1.2, 0.1, 2.0];
        let (a, logp) = squashed_sample(
            Tensor::<2>::from_data(TensorData::new(out.to_vec(), [2, 4]), &dev),
            Tensor::<2>::from_data(TensorData::new(eps.to_vec(), [2, 2]), &dev),
        );
        let a = a.into_data().try_to_vec::<f32>().unwrap();
        let logp = logp.into_data().try_to_vec::<f32>().unwrap();
        for row in 0..2 {
            let mut sum = 0.0;
            for k in 0..2 {
                let (m, s) = (out[row * 4 + k], out[row * 4 + 2 + k]);
                let s = s.clamp(LOG_STD_RANGE.0, LOG_STD_RANGE.1);
                let (want_a, lp) = logp_by_hand(m, s, eps[row * 2 + k]);
                assert!((a[row * 2 + k] - want_a).abs() < 1e-6);
                sum += lp;
            }
            assert!(
                (logp[row] - sum).abs() < 1e-3,
                "row {row}: {} vs {sum}",
                logp[row]
            );
        }
    }

    /// Linear networks of known weights: policy `μ = 0.5 o + 0.1`, `log σ =
    /// -1`; critics `Q_k = w_k · (o, g, a) + b_k`, targets equal to them.
    fn known(sac: &mut Sac) {
        // Actor [2 → 2]: weight rows per input (o, g), then the bias.
        let actor = [0.5, 0.0, 0.0, 0.0, 0.1, -1.0];
        let c = [[1.0, -1.0, 2.0, 0.1], [0.5, 0.5, -1.0, -0.2]];
        sac.actor = from_flat(take(&mut sac.actor), &actor);
        for (i, w) in c.iter().enumerate() {
            sac.twin.nets[i] = from_flat(take(&mut sac.twin.nets[i]), w);
            sac.twin.targets[i] = from_flat(take(&mut sac.twin.targets[i]), w);
        }
    }

    #[test]
    fn one_update_s_losses_and_temperature_step_match_hand_computed_values() {
        let _rng = crate::shared::testing::rng_lock();
        let s = Settings {
            init_alpha: 0.5,
            ..Settings::default()
        };
        let mut sac = Sac::new((1, 1, 1), &linear_cfg(), s, 1, Device::flex());
        known(&mut sac);
        // The noise this update will draw (ε' for s', then ε for s), taken
        // from a copy of its generator.
        let mut rng = sac.rng.clone();
        let (e2, e): (f32, f32) = (rng.sample(StandardNormal), rng.sample(StandardNormal));
        // One row: o = 1, g = 0, a = 0.5, r = -1, o' = 2, not done.
        let p = batch(&[(1.0, 0.0, 0.5, -1.0, 2.0, 0.0)]);
        let st = sac.update(&BatchView::split(&DIMS, 1, &p));
        let q = |k: usize, o: f32, g: f32, a: f32| match k {
            0 => o - g + 2.0 * a + 0.1,
            _ => 0.5 * o + 0.5 * g - a - 0.2,
        };
        // Target: a' from μ(2) = 1.1, log σ = -1.
        let (a2, lp2) = logp_by_hand(1.1, -1.0, e2);
        let y = -1.0 + 0.5 * (q(0, 2.0, 0.0, a2).min(q(1, 2.0, 0.0, a2)) - 0.5 * lp2);
        let (q1, q2) = (q(0, 1.0, 0.0, 0.5), q(1, 1.0, 0.0, 0.5));
        let want = ((q1 - y).powi(2) + (q2 - y).powi(2)) / 2.0;
        assert!(
            (st.loss - want).abs() < 1e-4,
            "critic {} vs {want}",
            st.loss
        );
        assert!((st.mean_q - q1).abs() < 1e-6);
        // Policy: a from μ(1) = 0.6.
        let (a, lp) = logp_by_hand(0.6, -1.0, e);
        let want = 0.5 * lp - q(0, 1.0, 0.0, a).min(q(1, 1.0, 0.0, a));
        assert!(
            (st.actor_loss - want).abs() < 1e-4,
            "actor {} vs {want}",
            st.actor_loss
        );
        // Temperature: Adam's first step moves log α by lr against the sign
        // of its gradient -(log π + target entropy), target entropy -1.
        let grad = -(lp - 1.0);
        let want = 0.5f32.ln() - 1e-3 * grad.signum();
        assert!(
            (sac.log_alpha.value - want).abs() < 1e-6,
            "{} vs {want}",
            sac.log_alpha.value
        );
    }

    #[test]
    fn a_fixed_temperature_stays_and_the_default_target_entropy_is_minus_the_action_size() {
        let _rng = crate::shared::testing::rng_lock();
        let s = Settings {
            learn_alpha: false,
            ..Settings::default()
        };
        let mut sac = Sac::new((1, 1, 3), &linear_cfg(), s, 1, Device::flex());
        assert_eq!(sac.s.target_entropy, Some(-3.0));
        assert_eq!(sac.s.alpha_lr, Some(1e-3));
        let d = protocol::Dims { act: 3, ..DIMS };
        let p = vec![0.1; protocol::batch_len(&d, 4)];
        sac.update(&BatchView::split(&d, 4, &p));
        assert_eq!(sac.alpha(), 1.0);
    }

    #[test]
    fn a_restored_sac_goes_on_exactly_where_the_saved_one_was() {
        let _rng = crate::shared::testing::rng_lock();
        let mut cfg = linear_cfg();
        cfg.hidden = vec![8];
        let p = batch(&some_rows());
        let view = BatchView::split(&DIMS, 16, &p);
        let s = Settings::default();
        let mut first = Sac::new((1, 1, 1), &cfg, s, 3, Device::flex());
        for _ in 0..5 {
            first.update(&view);
        }
        first.update_target();
        let (nets, updates) = (first.state(), first.updates());
        let mut second = Sac::new((1, 1, 1), &cfg, s, 99, Device::flex());
        second.restore(&nets, updates).unwrap();
        assert_eq!(second.alpha(), first.alpha());
        // The noise generator is not training state: line them up.
        second.rng = first.rng.clone();
        for _ in 0..3 {
            let (a, b) = (first.update(&view), second.update(&view));
            assert_eq!((a.loss, a.actor_loss), (b.loss, b.actor_loss));
        }
        assert_eq!(second.policy_weights(), first.policy_weights());
        assert_eq!(second.alpha(), first.alpha());
        let mut bad = nets.clone();
        bad.retain(|n| n.name != "log_alpha");
        assert!(second.restore(&bad, updates).is_err());
    }
}
