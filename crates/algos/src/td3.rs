//! TD3 (Fujimoto et al. 2018) with HER: DDPG's deterministic `tanh` actor
//! and three changes. Twin critics, each regressed on the smaller of the
//! two target critics' values; target policy smoothing (the target action
//! is `clip(π'(s') + clip(ε, ±noise_clip), ±1)` with `ε ~ N(0,
//! policy_noise²)`); and the actor (with the action penalty our DDPG has)
//! updated once every `policy_delay` critic updates. Targets clipped and
//! Polyak-averaged on the run's cycle, as for DDPG; actors explore as for
//! DDPG (`[actor]`).

use crate::ddpg::actor_loss;
use crate::shared::{
    Head, InputBuffers, Inputs, Mlp, NetState, Polyak, Twin, check_states, mlp_sizes,
    restore_target, restore_trained, rows, step, take, to_flat,
};
use crate::{Actions, Algorithm, Slice, UpdateStats};
use anyhow::{Result, bail};
use burn::module::Module;
use burn::optim::{AdamConfig, ModuleOptimizer};
use burn::tensor::activation::tanh;
use burn::tensor::{Device, Tensor};
use protocol::BatchView;
use protocol::config::{Closed, LearnerSection, real};
use rand::{Rng, SeedableRng, rngs::SmallRng};
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

pub static SLICE: Slice = Slice {
    name: "td3",
    actions: Actions::Continuous,
    head: Head::Tanh,
    keys: &["action_l2", "policy_noise", "noise_clip", "policy_delay"],
    settings: crate::shared::section::<Settings>,
    build: |cfg, device| {
        let td3 = crate::shared::for_run(cfg, SLICE.name, device, Td3::new)?;
        Ok(Box::new(td3))
    },
};

/// `[learner.td3]`: the paper's values, with our DDPG's action penalty.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Settings {
    /// Weight of the actor's action penalty `mean(π²)` (0 is the paper's).
    pub action_l2: f32,
    /// Standard deviation of the target policy's smoothing noise.
    pub policy_noise: f32,
    /// The smoothing noise is clipped to ±this.
    pub noise_clip: f32,
    /// Critic updates per actor update.
    pub policy_delay: u64,
}

impl Default for Settings {
    fn default() -> Self {
        Settings {
            action_l2: 1.0,
            policy_noise: 0.2,
            noise_clip: 0.5,
            policy_delay: 2,
        }
    }
}

impl crate::shared::Settings for Settings {
    fn check(&self) -> Result<()> {
        real("action_l2", self.action_l2 as f64, Closed(0.0), Closed(1e6))?;
        real(
            "policy_noise",
            self.policy_noise as f64,
            Closed(0.0),
            Closed(10.0),
        )?;
        real(
            "noise_clip",
            self.noise_clip as f64,
            Closed(0.0),
            Closed(10.0),
        )?;
        if !(1..=1000).contains(&self.policy_delay) {
            bail!(
                "policy_delay must be in 1..=1000, got {}",
                self.policy_delay
            );
        }
        Ok(())
    }
}

pub struct Td3 {
    actor: Mlp,
    actor_target: Mlp,
    actor_optim: ModuleOptimizer,
    actor_avg: Polyak,
    twin: Twin,
    pub actor_sizes: Vec<usize>,
    dims: (usize, usize, usize),
    s: Settings,
    gamma: f32,
    lr: f64,
    polyak: f32,
    clip_target: bool,
    norm_clip: Option<f32>,
    device: Device,
    plain: Device,
    /// Draws the smoothing noise.
    rng: SmallRng,
    /// Critic updates.
    pub updates: u64,
    last_actor_loss: f32,
    buf: InputBuffers,
    noise: Vec<f32>,
    flat: Vec<f32>,
}

impl Td3 {
    pub fn new(
        dims: (usize, usize, usize),
        cfg: &LearnerSection,
        s: Settings,
        seed: u64,
        device: Device,
    ) -> Self {
        let (obs, goal, act) = dims;
        device.seed(seed);
        let actor_sizes = mlp_sizes(obs + goal, &cfg.hidden, act);
        let critic_sizes = mlp_sizes(obs + goal + act, &cfg.hidden, 1);
        let ad = device.clone().autodiff();
        let actor = Mlp::new(&actor_sizes, &ad);
        let actor_target = actor.valid();
        let adam = AdamConfig::new().with_epsilon(cfg.adam_epsilon);
        Td3 {
            actor_avg: Polyak::new(&actor_target),
            plain: actor_target.devices()[0].clone(),
            twin: Twin::new(&critic_sizes, &ad, &adam),
            actor,
            actor_target,
            actor_optim: adam.init(),
            actor_sizes,
            dims,
            s,
            gamma: cfg.gamma,
            lr: cfg.lr,
            polyak: cfg.polyak,
            clip_target: cfg.clip_target,
            norm_clip: cfg.normalize.then_some(cfg.norm_clip),
            device: ad,
            rng: SmallRng::seed_from_u64(seed ^ 0x7d3),
            updates: 0,
            last_actor_loss: 0.0,
            buf: InputBuffers::default(),
            noise: Vec::new(),
            flat: Vec::new(),
        }
    }

    /// The smoothing noise of one batch, `clip(N(0, σ²), ±c)`, drawn here
    /// so that it is the run's seed's.
    fn smoothing_noise(&mut self, b: usize) -> Tensor<2> {
        let (sigma, c) = (self.s.policy_noise, self.s.noise_clip);
        self.noise.clear();
        for _ in 0..b * self.dims.2 {
            let z: f32 = self.rng.sample(StandardNormal);
            self.noise.push((sigma * z).clamp(-c, c));
        }
        rows(&self.noise, self.dims.2, &self.plain)
    }
}

/// The twin critics' losses against one smoothed, clipped target: each
/// critic's mean squared TD error, with their values and critic 1's mean Q.
fn critic_losses(
    twin: &Twin,
    actor_target: &Mlp,
    inp: &Inputs,
    noise: Tensor<2>,
    (gamma, clip): (f32, bool),
) -> ([Tensor<1>; 2], [f32; 2], f32) {
    let a2 = (tanh(actor_target.forward(inp.x2.clone())) + noise).clamp(-1.0, 1.0);
    let y = inp.target(twin.min_target(&inp.x2, a2), gamma, clip);
    Twin::losses(&twin.nets, inp, y)
}

impl Algorithm for Td3 {
    /// Critic and (on its turn) actor gradients come from the same
    /// parameters, as in our DDPG, so they run side by side.
    fn update(&mut self, batch: &BatchView) -> UpdateStats {
        let noise = self.smoothing_noise(batch.batch);
        let devices = (&self.device, &self.plain);
        let inp = Inputs::of(batch, self.dims, self.norm_clip, &mut self.buf, devices);
        let actor_turn = (self.updates + 1).is_multiple_of(self.s.policy_delay);
        let frozen = self.twin.nets[0].clone().no_grad();
        let settings = (self.gamma, self.clip_target);
        let (twin, actor_target) = (&self.twin, &self.actor_target);
        let (actor, l2) = (&self.actor, self.s.action_l2);
        let ((c_losses, values, mean_q), a) = rayon::join(
            || critic_losses(twin, actor_target, &inp, noise, settings),
            || actor_turn.then(|| actor_loss(actor, &frozen, &inp.x, l2)),
        );
        let loss = (values[0] + values[1]) / 2.0;
        let actor_loss = a.as_ref().map_or(self.last_actor_loss, |a| a.1);
        let skipped = !(loss.is_finite() && actor_loss.is_finite() && mean_q.is_finite());
        if !skipped {
            let lr = self.lr;
            let twin = &mut self.twin;
            let (actor, a_optim) = (take(&mut self.actor), &mut self.actor_optim);
            let ((), actor) = rayon::join(
                || twin.step(c_losses, lr),
                || match a {
                    Some((a_loss, _)) => step(actor, a_optim, a_loss, lr),
                    None => actor,
                },
            );
            self.actor = actor;
            self.last_actor_loss = actor_loss;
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
        let t = take(&mut self.actor_target);
        self.actor_target = self.actor_avg.step(&self.actor, t, self.polyak);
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
            NetState::of("actor_target", &self.actor_target, None),
        ];
        self.twin.save(&mut nets);
        nets
    }

    fn restore(&mut self, nets: &[NetState], updates: u64) -> Result<()> {
        let mut parts = vec![("actor", &self.actor), ("actor_target", &self.actor_target)];
        parts.extend(self.twin.parts());
        check_states(nets, &parts)?;
        restore_trained(nets, "actor", &mut self.actor, &mut self.actor_optim)?;
        self.actor_avg = restore_target(nets, "actor_target", &mut self.actor_target)?;
        self.twin.restore(nets)?;
        self.updates = updates;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::shared::from_flat;
    use crate::shared::testing::{DIMS, batch, some_rows};

    fn linear_cfg() -> LearnerSection {
        crate::shared::testing::linear_cfg("td3")
    }

    /// Sets every network to known linear weights: actor `u = 0.5 o + 0.2 g`,
    /// critics `Q_k = w_k · (o, g, a) + b_k`, targets equal to their nets.
    fn known(td3: &mut Td3) {
        let actor = [0.5, 0.2, 0.0];
        let c = [[1.0, -1.0, 2.0, 0.1], [0.5, 0.5, -1.0, -0.2]];
        td3.actor = from_flat(take(&mut td3.actor), &actor);
        td3.actor_target = from_flat(take(&mut td3.actor_target), &actor);
        for (i, w) in c.iter().enumerate() {
            td3.twin.nets[i] = from_flat(take(&mut td3.twin.nets[i]), w);
            td3.twin.targets[i] = from_flat(take(&mut td3.twin.targets[i]), w);
        }
    }

    #[test]
    fn the_critic_target_is_the_smaller_twin_at_the_smoothed_target_action() {
        let _rng = crate::shared::testing::rng_lock();
        let s = Settings {
            action_l2: 0.0,
            policy_noise: 0.0,
            noise_clip: 0.5,
            policy_delay: 2,
        };
        let mut td3 = Td3::new((1, 1, 1), &linear_cfg(), s, 1, Device::flex());
        known(&mut td3);
        // One row: o = 1, g = 0, a = 0.5, r = -1, o' = 2, not done.
        let p = batch(&[(1.0, 0.0, 0.5, -1.0, 2.0, 0.0)]);
        let st = td3.update(&BatchView::split(&DIMS, 1, &p));
        // By hand: a' = tanh(0.5·2 + 0) = tanh(1); Q1' = 2 + 2 a' + 0.1,
        // Q2' = 1 - a' - 0.2; y = -1 + 0.5 · min.
        let a2 = 1.0f32.tanh();
        let (q1t, q2t) = (2.0 + 2.0 * a2 + 0.1, 1.0 - a2 - 0.2);
        let y = -1.0 + 0.5 * q1t.min(q2t);
        // Q1(1, 0, 0.5) = 1 + 1 + 0.1 = 2.1; Q2 = 0.5 - 0.5 - 0.2 = -0.2.
        let (q1, q2) = (2.1f32, -0.2f32);
        let expect = ((q1 - y).powi(2) + (q2 - y).powi(2)) / 2.0;
        assert!((st.loss - expect).abs() < 1e-5, "{} vs {expect}", st.loss);
        assert!((st.mean_q - q1).abs() < 1e-6);
        // The first update is not the actor's turn (delay 2): its loss is
        // not yet computed and its weights have not moved.
        assert_eq!(st.actor_loss, 0.0);
        assert_eq!(td3.policy_weights(), &[0.5, 0.2, 0.0]);
        let st = td3.update(&BatchView::split(&DIMS, 1, &p));
        // The second is: -Q1(1, 0, tanh(0.5 · 1 + 0.2 · 0)) with the critic
        // as it was before this update's step.
        let c1 = td3
            .state()
            .into_iter()
            .find(|n| n.name == "critic_1")
            .unwrap();
        assert!(c1.weights != vec![1.0, -1.0, 2.0, 0.1], "the critics moved");
        assert!(st.actor_loss.is_finite() && st.actor_loss != 0.0);
        assert!(td3.policy_weights() != [0.5, 0.2, 0.0], "the actor moved");
    }

    #[test]
    fn the_actor_s_loss_on_its_turn_is_minus_the_first_critic_at_its_action() {
        let _rng = crate::shared::testing::rng_lock();
        let s = Settings {
            action_l2: 0.5,
            policy_noise: 0.0,
            noise_clip: 0.5,
            policy_delay: 1,
        };
        let mut td3 = Td3::new((1, 1, 1), &linear_cfg(), s, 1, Device::flex());
        known(&mut td3);
        let p = batch(&[
            (1.0, 0.0, 0.5, -1.0, 2.0, 0.0),
            (-1.0, 1.0, 0.0, 0.0, 0.0, 1.0),
        ]);
        let st = td3.update(&BatchView::split(&DIMS, 2, &p));
        // π(1, 0) = tanh(0.5), π(-1, 1) = tanh(-0.3); Q1 = o - g + 2 a + 0.1.
        let (p1, p2) = (0.5f32.tanh(), (-0.3f32).tanh());
        let (q1, q2) = (1.0 + 2.0 * p1 + 0.1, -1.0 - 1.0 + 2.0 * p2 + 0.1);
        let expect = -(q1 + q2) / 2.0 + 0.5 * (p1 * p1 + p2 * p2) / 2.0;
        assert!(
            (st.actor_loss - expect).abs() < 1e-5,
            "{} vs {expect}",
            st.actor_loss
        );
    }

    #[test]
    fn smoothing_noise_is_clipped() {
        let _rng = crate::shared::testing::rng_lock();
        let s = Settings {
            policy_noise: 5.0,
            noise_clip: 0.3,
            ..Settings::default()
        };
        let mut td3 = Td3::new((1, 1, 1), &linear_cfg(), s, 1, Device::flex());
        let n = td3
            .smoothing_noise(1000)
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        assert!(n.iter().all(|v| v.abs() <= 0.3));
        assert!(
            n.iter().filter(|v| v.abs() == 0.3).count() > 800,
            "σ 5 clips most"
        );
    }

    #[test]
    fn a_restored_td3_goes_on_exactly_where_the_saved_one_was() {
        let _rng = crate::shared::testing::rng_lock();
        let mut cfg = linear_cfg();
        cfg.hidden = vec![8];
        let p = batch(&some_rows());
        let view = BatchView::split(&DIMS, 16, &p);
        let s = Settings {
            policy_noise: 0.0,
            ..Settings::default()
        };
        let mut first = Td3::new((1, 1, 1), &cfg, s, 3, Device::flex());
        for _ in 0..5 {
            first.update(&view);
        }
        first.update_target();
        let (nets, updates) = (first.state(), first.updates());
        assert_eq!(nets.len(), 6);
        let mut second = Td3::new((1, 1, 1), &cfg, s, 99, Device::flex());
        second.restore(&nets, updates).unwrap();
        for _ in 0..3 {
            let (a, b) = (first.update(&view), second.update(&view));
            assert_eq!((a.loss, a.actor_loss), (b.loss, b.actor_loss));
        }
        assert_eq!(second.policy_weights(), first.policy_weights());
        assert_eq!(second.updates(), 8);
        let mut wrong = cfg.clone();
        wrong.hidden = vec![4];
        let mut other = Td3::new((1, 1, 1), &wrong, s, 1, Device::flex());
        assert!(other.restore(&nets, updates).is_err());
    }
}
