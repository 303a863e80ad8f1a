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
    Head, InputBuffers, Inputs, Mlp, NetState, Polyak, check_states, mlp_sizes, q_of,
    restore_target, restore_trained, rows, step, take, to_flat,
};
use crate::{Actions, Algorithm, Slice, UpdateStats};
use anyhow::{Result, bail};
use burn::module::Module;
use burn::optim::{AdamConfig, ModuleOptimizer};
use burn::tensor::activation::tanh;
use burn::tensor::{Device, Tensor};
use protocol::config::{Closed, LearnerSection, real};
use protocol::{BatchView, RunConfig};
use rand::{Rng, SeedableRng, rngs::SmallRng};
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

pub static SLICE: Slice = Slice {
    name: "td3",
    actions: Actions::Continuous,
    head: Head::Tanh,
    keys: &["action_l2", "policy_noise", "noise_clip", "policy_delay"],
    settings: crate::shared::section::<Settings>,
    build: |cfg, device| Ok(Box::new(Td3::for_run(cfg, device)?)),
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
    critics: [Mlp; 2],
    actor_target: Mlp,
    critic_targets: [Mlp; 2],
    actor_optim: ModuleOptimizer,
    critic_optims: [ModuleOptimizer; 2],
    actor_avg: Polyak,
    critic_avgs: [Polyak; 2],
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

const CRITICS: [&str; 2] = ["critic_1", "critic_2"];
const CRITIC_TARGETS: [&str; 2] = ["critic_1_target", "critic_2_target"];

impl Td3 {
    fn for_run(cfg: &RunConfig, device: Device) -> Result<Self> {
        let d = cfg.shape().dims;
        let s = crate::shared::settings_of(cfg, SLICE.name)?;
        Ok(Td3::new(
            (d.obs, d.goal, d.act),
            &cfg.learner,
            s,
            cfg.run.seed,
            device,
        ))
    }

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
        let critics = [Mlp::new(&critic_sizes, &ad), Mlp::new(&critic_sizes, &ad)];
        let actor_target = actor.valid();
        let critic_targets = [critics[0].valid(), critics[1].valid()];
        let adam = AdamConfig::new().with_epsilon(cfg.adam_epsilon);
        Td3 {
            actor_avg: Polyak::new(&actor_target),
            critic_avgs: [
                Polyak::new(&critic_targets[0]),
                Polyak::new(&critic_targets[1]),
            ],
            plain: actor_target.devices()[0].clone(),
            actor,
            critics,
            actor_target,
            critic_targets,
            actor_optim: adam.init(),
            critic_optims: [adam.init(), adam.init()],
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
    critics: &[Mlp; 2],
    targets: (&Mlp, &[Mlp; 2]),
    inp: &Inputs,
    noise: Tensor<2>,
    (gamma, clip): (f32, bool),
) -> ([Tensor<1>; 2], [f32; 2], f32) {
    let (actor_target, critic_targets) = targets;
    let a2 = (tanh(actor_target.forward(inp.x2.clone())) + noise).clamp(-1.0, 1.0);
    let q2 = q_of(&critic_targets[0], &inp.x2, a2.clone()).min_pair(q_of(
        &critic_targets[1],
        &inp.x2,
        a2,
    ));
    let y = inp.target(q2, gamma, clip);
    let loss = |c: &Mlp| {
        let q = q_of(c, &inp.x, inp.act.clone());
        (q.clone(), (q - y.clone()).square().mean())
    };
    let ((q1, l1), (_, l2)) = (loss(&critics[0]), loss(&critics[1]));
    let mean_q = q1.mean().into_scalar::<f32>();
    let values = [
        l1.clone().into_scalar::<f32>(),
        l2.clone().into_scalar::<f32>(),
    ];
    ([l1, l2], values, mean_q)
}

impl Algorithm for Td3 {
    /// Critic and (on its turn) actor gradients come from the same
    /// parameters, as in our DDPG, so they run side by side.
    fn update(&mut self, batch: &BatchView) -> UpdateStats {
        let noise = self.smoothing_noise(batch.batch);
        let devices = (&self.device, &self.plain);
        let inp = Inputs::of(batch, self.dims, self.norm_clip, &mut self.buf, devices);
        let actor_turn = (self.updates + 1).is_multiple_of(self.s.policy_delay);
        let frozen = self.critics[0].clone().no_grad();
        let targets = (&self.actor_target, &self.critic_targets);
        let settings = (self.gamma, self.clip_target);
        let (critics, actor, l2) = (&self.critics, &self.actor, self.s.action_l2);
        let ((c_losses, values, mean_q), a) = rayon::join(
            || critic_losses(critics, targets, &inp, noise, settings),
            || actor_turn.then(|| actor_loss(actor, &frozen, &inp.x, l2)),
        );
        let loss = (values[0] + values[1]) / 2.0;
        let actor_loss = a.as_ref().map_or(self.last_actor_loss, |a| a.1);
        let skipped = !(loss.is_finite() && actor_loss.is_finite() && mean_q.is_finite());
        if !skipped {
            let lr = self.lr;
            let [l1, l2] = c_losses;
            let [o1, o2] = &mut self.critic_optims;
            let (c1, c2) = (take(&mut self.critics[0]), take(&mut self.critics[1]));
            let actor = take(&mut self.actor);
            let a_optim = &mut self.actor_optim;
            let ((c1, c2), actor) = rayon::join(
                || (step(c1, o1, l1, lr), step(c2, o2, l2, lr)),
                || match a {
                    Some((a_loss, _)) => step(actor, a_optim, a_loss, lr),
                    None => actor,
                },
            );
            (self.critics, self.actor) = ([c1, c2], actor);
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
        for i in 0..2 {
            let t = take(&mut self.critic_targets[i]);
            self.critic_targets[i] = self.critic_avgs[i].step(&self.critics[i], t, self.polyak);
        }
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
        for i in 0..2 {
            nets.push(NetState::of(
                CRITICS[i],
                &self.critics[i],
                Some(&self.critic_optims[i]),
            ));
            nets.push(NetState::of(
                CRITIC_TARGETS[i],
                &self.critic_targets[i],
                None,
            ));
        }
        nets
    }

    fn restore(&mut self, nets: &[NetState], updates: u64) -> Result<()> {
        check_states(
            nets,
            &[
                ("actor", &self.actor),
                ("actor_target", &self.actor_target),
                (CRITICS[0], &self.critics[0]),
                (CRITICS[1], &self.critics[1]),
                (CRITIC_TARGETS[0], &self.critic_targets[0]),
                (CRITIC_TARGETS[1], &self.critic_targets[1]),
            ],
        )?;
        restore_trained(nets, "actor", &mut self.actor, &mut self.actor_optim)?;
        self.actor_avg = restore_target(nets, "actor_target", &mut self.actor_target)?;
        for i in 0..2 {
            restore_trained(
                nets,
                CRITICS[i],
                &mut self.critics[i],
                &mut self.critic_optims[i],
            )?;
            self.critic_avgs[i] =
                restore_target(nets, CRITIC_TARGETS[i], &mut self.critic_targets[i])?;
        }
        self.updates = updates;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::shared::from_flat;
    use protocol::Dims;

    /// One-float observations, goals and actions; one-step episodes.
    const DIMS: Dims = Dims {
        obs: 1,
        goal: 1,
        act: 1,
        max_steps: 1,
    };

    fn linear_cfg() -> LearnerSection {
        let mut c = LearnerSection::defaults("td3");
        c.hidden = vec![];
        c.gamma = 0.5;
        c.normalize = false;
        c.clip_target = false;
        c
    }

    /// A batch of `b` rows from per-row (obs, goal, act, reward, next, done).
    fn batch(rows: &[(f32, f32, f32, f32, f32, f32)]) -> Vec<f32> {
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

    /// Sets every network to known linear weights: actor `u = 0.5 o + 0.2 g`,
    /// critics `Q_k = w_k · (o, g, a) + b_k`, targets equal to their nets.
    fn known(td3: &mut Td3) {
        let actor = [0.5, 0.2, 0.0];
        let c = [[1.0, -1.0, 2.0, 0.1], [0.5, 0.5, -1.0, -0.2]];
        td3.actor = from_flat(take(&mut td3.actor), &actor);
        td3.actor_target = from_flat(take(&mut td3.actor_target), &actor);
        for (i, w) in c.iter().enumerate() {
            td3.critics[i] = from_flat(take(&mut td3.critics[i]), w);
            td3.critic_targets[i] = from_flat(take(&mut td3.critic_targets[i]), w);
        }
    }

    #[test]
    fn the_critic_target_is_the_smaller_twin_at_the_smoothed_target_action() {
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
        let mut cfg = linear_cfg();
        cfg.hidden = vec![8];
        let rows: Vec<_> = (0..16)
            .map(|i| {
                let f = i as f32 / 16.0 - 0.5;
                (f, -f, f * 0.5, -1.0, f + 0.1, 0.0)
            })
            .collect();
        let p = batch(&rows);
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
