//! DDPG as the HER paper's reference implementation trains the arm tasks:
//! a deterministic `tanh` actor and a Q critic on (observation ‖ goal ‖
//! action), critic targets `r + γ Q'(s', π'(s'))` clipped to
//! `[-1/(1-γ), 0]` (the arm episodes end by truncation only, so the done
//! mask is zero for them), actor loss `-mean Q(s, π(s)) + l2 · mean π²`,
//! Adam for both, Polyak-averaged target networks once per cycle. Actors
//! explore with Gaussian noise and random actions (`[actor]`).

use crate::shared::{
    Head, InputBuffers, Inputs, Mlp, NetState, Polyak, mlp_sizes, q_of, restore_target,
    restore_trained, step, take, to_flat,
};
use crate::{Actions, Algorithm, Slice, UpdateStats};
use anyhow::Result;
use burn::module::Module;
use burn::optim::{AdamConfig, ModuleOptimizer};
use burn::tensor::activation::tanh;
use burn::tensor::{Device, Tensor};
use protocol::BatchView;
use protocol::config::{Closed, LearnerSection, real};
use serde::{Deserialize, Serialize};

pub static SLICE: Slice = Slice {
    name: "ddpg",
    actions: Actions::Continuous,
    head: Head::Tanh,
    keys: &["action_l2"],
    settings: crate::shared::section::<Settings>,
    build: |cfg, device| {
        let ddpg = crate::shared::for_run(cfg, SLICE.name, device, Ddpg::new)?;
        Ok(Box::new(ddpg))
    },
};

/// `[learner.ddpg]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Settings {
    /// Weight of the actor's action penalty `mean(π²)` (the reference's 1).
    pub action_l2: f32,
}

impl Default for Settings {
    fn default() -> Self {
        Settings { action_l2: 1.0 }
    }
}

impl crate::shared::Settings for Settings {
    fn check(&self) -> Result<()> {
        real("action_l2", self.action_l2 as f64, Closed(0.0), Closed(1e6))
    }
}

pub struct Ddpg {
    actor: Mlp,
    critic: Mlp,
    actor_target: Mlp,
    critic_target: Mlp,
    actor_optim: ModuleOptimizer,
    critic_optim: ModuleOptimizer,
    actor_avg: Polyak,
    critic_avg: Polyak,
    pub actor_sizes: Vec<usize>,
    pub critic_sizes: Vec<usize>,
    dims: (usize, usize, usize),
    gamma: f32,
    lr: f64,
    polyak: f32,
    action_l2: f32,
    clip_target: bool,
    /// `Some(clip)`: inputs normalised, then clipped to ±clip.
    norm_clip: Option<f32>,
    device: Device,
    plain: Device,
    pub updates: u64,
    buf: InputBuffers,
    flat: Vec<f32>,
}

impl Ddpg {
    pub fn new(
        dims: (usize, usize, usize),
        cfg: &LearnerSection,
        s: Settings,
        seed: u64,
        device: Device,
    ) -> Self {
        let (obs_dim, goal_dim, act_dim) = dims;
        device.seed(seed);
        let w = obs_dim + goal_dim;
        let actor_sizes = mlp_sizes(w, &cfg.hidden, act_dim);
        let critic_sizes = mlp_sizes(w + act_dim, &cfg.hidden, 1);
        let ad = device.clone().autodiff();
        let actor = Mlp::new(&actor_sizes, &ad);
        let critic = Mlp::new(&critic_sizes, &ad);
        let (actor_target, critic_target) = (actor.valid(), critic.valid());
        let adam = AdamConfig::new().with_epsilon(cfg.adam_epsilon);
        Ddpg {
            actor_avg: Polyak::new(&actor_target),
            critic_avg: Polyak::new(&critic_target),
            plain: actor_target.devices()[0].clone(),
            actor,
            critic,
            actor_target,
            critic_target,
            actor_optim: adam.init(),
            critic_optim: adam.init(),
            actor_sizes,
            critic_sizes,
            dims,
            gamma: cfg.gamma,
            lr: cfg.lr,
            polyak: cfg.polyak,
            action_l2: s.action_l2,
            clip_target: cfg.clip_target,
            norm_clip: cfg.normalize.then_some(cfg.norm_clip),
            device: ad,
            updates: 0,
            buf: InputBuffers::default(),
            flat: Vec::new(),
        }
    }
}

/// The critic's loss: TD error against the target networks' bootstrapped
/// value (clipped to the return's range), with its value and mean Q.
fn critic_loss(
    critic: &Mlp,
    actor_target: &Mlp,
    critic_target: &Mlp,
    inp: &Inputs,
    gamma: f32,
    clip: bool,
) -> (Tensor<1>, f32, f32) {
    let a2 = tanh(actor_target.forward(inp.x2.clone()));
    let y = inp.target(q_of(critic_target, &inp.x2, a2), gamma, clip);
    let q = q_of(critic, &inp.x, inp.act.clone());
    let mean_q = q.clone().mean().into_scalar::<f32>();
    let loss = (q - y).square().mean();
    let value = loss.clone().into_scalar::<f32>();
    (loss, value, mean_q)
}

/// The actor's loss: `-mean Q(s, π(s)) + l2 · mean π²` through a critic
/// whose parameters are constants, so the gradient reaches the actor only
/// and no work is spent on the critic's weights. TD3's too.
pub(crate) fn actor_loss(
    actor: &Mlp,
    frozen_critic: &Mlp,
    x: &Tensor<2>,
    action_l2: f32,
) -> (Tensor<1>, f32) {
    let pi = tanh(actor.forward(x.clone()));
    let q_pi = q_of(frozen_critic, x, pi.clone());
    let loss = q_pi.mean().neg() + pi.square().mean().mul_scalar(action_l2);
    let value = loss.clone().into_scalar::<f32>();
    (loss, value)
}

impl Algorithm for Ddpg {
    /// Both gradients come from the same parameters, as in the reference
    /// implementation (one session run computes both, then both are
    /// applied), so the two halves are independent and run side by side.
    fn update(&mut self, batch: &BatchView) -> UpdateStats {
        let devices = (&self.device, &self.plain);
        let inp = Inputs::of(batch, self.dims, self.norm_clip, &mut self.buf, devices);
        let frozen = self.critic.clone().no_grad();
        let (at, ct) = (&self.actor_target, &self.critic_target);
        let (gamma, clip, lr, l2) = (self.gamma, self.clip_target, self.lr, self.action_l2);
        // Both losses first: if either is not finite, neither network moves.
        let ((c_loss, loss, mean_q), (a_loss, actor_loss)) = rayon::join(
            || critic_loss(&self.critic, at, ct, &inp, gamma, clip),
            || actor_loss(&self.actor, &frozen, &inp.x, l2),
        );
        let skipped = !(loss.is_finite() && actor_loss.is_finite() && mean_q.is_finite());
        if !skipped {
            let (critic, actor) = (take(&mut self.critic), take(&mut self.actor));
            let (c_optim, a_optim) = (&mut self.critic_optim, &mut self.actor_optim);
            (self.critic, self.actor) = rayon::join(
                || step(critic, c_optim, c_loss, lr),
                || step(actor, a_optim, a_loss, lr),
            );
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
        let t = take(&mut self.critic_target);
        self.critic_target = self.critic_avg.step(&self.critic, t, self.polyak);
    }

    fn policy_weights(&mut self) -> &[f32] {
        to_flat(&self.actor, &mut self.flat);
        &self.flat
    }

    fn policy_sizes(&self) -> &[usize] {
        &self.actor_sizes
    }

    fn head(&self) -> Head {
        Head::Tanh
    }

    fn updates(&self) -> u64 {
        self.updates
    }

    fn state(&self) -> Vec<NetState> {
        vec![
            NetState::of("actor", &self.actor, Some(&self.actor_optim)),
            NetState::of("critic", &self.critic, Some(&self.critic_optim)),
            NetState::of("actor_target", &self.actor_target, None),
            NetState::of("critic_target", &self.critic_target, None),
        ]
    }

    fn restore(&mut self, nets: &[NetState], updates: u64) -> anyhow::Result<()> {
        // Every part is checked before anything changes.
        crate::shared::check_states(
            nets,
            &[
                ("actor", &self.actor),
                ("critic", &self.critic),
                ("actor_target", &self.actor_target),
                ("critic_target", &self.critic_target),
            ],
        )?;
        restore_trained(nets, "actor", &mut self.actor, &mut self.actor_optim)?;
        restore_trained(nets, "critic", &mut self.critic, &mut self.critic_optim)?;
        self.actor_avg = restore_target(nets, "actor_target", &mut self.actor_target)?;
        self.critic_avg = restore_target(nets, "critic_target", &mut self.critic_target)?;
        self.updates = updates;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::PolicyNet;
    use protocol::Dims;

    /// One-float observations, goals and actions; one-step episodes.
    const DIMS: Dims = Dims {
        obs: 1,
        goal: 1,
        act: 1,
        max_steps: 1,
    };

    const PLAIN: Settings = Settings { action_l2: 0.0 };

    fn cfg() -> LearnerSection {
        let mut c = LearnerSection::defaults("ddpg");
        c.hidden = vec![32, 32];
        c.gamma = 0.9;
        c.batch_size = 64;
        c.polyak = 0.5;
        c.normalize = false;
        c
    }

    /// One-step task, all transitions terminal: reward `-(a - 0.5)²`, so
    /// the critic must learn the reward and the actor must move to 0.5.
    fn bandit(device: Device) -> (Vec<f32>, f32) {
        let mut ddpg = Ddpg::new((1, 1, 1), &cfg(), PLAIN, 3, device.clone());
        let d = DIMS;
        let b = 64;
        let mut p = vec![0.0; protocol::batch_len(&d, b)];
        let mut critic_first = 0.0;
        for it in 0..400 {
            {
                let (obs, rest) = p.split_at_mut(b);
                obs.fill(0.3);
                let (_goal, rest) = rest.split_at_mut(b);
                let (act, rest) = rest.split_at_mut(b);
                let (rew, rest) = rest.split_at_mut(b);
                for i in 0..b {
                    // Actions spread over [-1, 1], shifted a little every update.
                    act[i] = -1.0 + 2.0 * ((i * 37 + it * 11) % b) as f32 / (b - 1) as f32;
                    rew[i] = -(act[i] - 0.5).powi(2);
                }
                let (_next, rest) = rest.split_at_mut(b);
                rest[..b].fill(1.0);
            }
            let s = ddpg.update(&BatchView::split(&d, b, &p));
            if it == 0 {
                critic_first = s.loss;
            }
            if it % 4 == 3 {
                ddpg.update_target();
            }
        }
        let w = ddpg.policy_weights().to_vec();
        let mut pol = PolicyNet::new((1, 1), &[32, 32], 1, Head::Tanh, None, device);
        let norm = pol.norm.clone();
        pol.load(&norm, &w);
        (pol.forward(&[0.3], &[0.0], 1), critic_first)
    }

    #[test]
    fn learns_a_one_step_continuous_bandit_on_flex() {
        let _rng = crate::shared::testing::rng_lock();
        let (a, _) = bandit(Device::flex());
        assert!((a[0] - 0.5).abs() < 0.1, "action {a:?}, expected about 0.5");
    }

    #[cfg(feature = "ndarray")]
    #[test]
    fn learns_a_one_step_continuous_bandit_on_ndarray() {
        let _rng = crate::shared::testing::rng_lock();
        let dev = policy::device_of(protocol::Backend::Ndarray).unwrap();
        let (a, _) = bandit(dev);
        assert!((a[0] - 0.5).abs() < 0.1, "action {a:?}, expected about 0.5");
    }

    #[test]
    fn a_restored_learner_goes_on_exactly_where_the_saved_one_was() {
        let _rng = crate::shared::testing::rng_lock();
        let d = DIMS;
        let b = 32;
        let mut p = vec![0.0; protocol::batch_len(&d, b)];
        for (i, v) in p.iter_mut().enumerate() {
            *v = ((i * 7919) % 101) as f32 / 101.0 - 0.5;
        }
        let view = BatchView::split(&d, b, &p);
        let mut first = Ddpg::new((1, 1, 1), &cfg(), PLAIN, 3, Device::flex());
        for _ in 0..5 {
            first.update(&view);
        }
        first.update_target();
        // (The learner's checkpoint file round trip is the learner crate's test.)
        struct Back {
            nets: Vec<NetState>,
            updates: u64,
        }
        let back = Back {
            nets: first.state(),
            updates: first.updates(),
        };
        assert_eq!(back.updates, 5);

        // Another seed: only the restore can make it equal.
        let mut second = Ddpg::new((1, 1, 1), &cfg(), PLAIN, 99, Device::flex());
        second.restore(&back.nets, back.updates).unwrap();
        assert_eq!(second.policy_weights(), first.policy_weights());
        for _ in 0..3 {
            let (s1, s2) = (first.update(&view), second.update(&view));
            assert_eq!((s1.loss, s1.actor_loss), (s2.loss, s2.actor_loss));
        }
        first.update_target();
        second.update_target();
        // Equal after further steps only if Adam's moments came back too.
        assert_eq!(second.policy_weights(), first.policy_weights());
        // Every network (targets included) alike; the optimiser bytes may
        // list parameters in another order, their effect is checked above.
        for (a, b) in second.state().iter().zip(first.state()) {
            assert!(
                a.weights == b.weights && a.ids == b.ids,
                "{} differs",
                a.name
            );
        }
        assert_eq!(second.updates(), 8);

        // With the networks alone (a fresh optimiser) the steps differ:
        // the check above is one on the optimiser state.
        let untrained = Ddpg::new((1, 1, 1), &cfg(), PLAIN, 7, Device::flex()).state();
        let mut nets_only = back.nets.clone();
        for (n, u) in nets_only.iter_mut().zip(&untrained) {
            n.optim = u.optim.clone();
        }
        let mut third = Ddpg::new((1, 1, 1), &cfg(), PLAIN, 99, Device::flex());
        third.restore(&nets_only, 5).unwrap();
        for _ in 0..3 {
            third.update(&view);
        }
        third.update_target();
        assert!(third.policy_weights() != first.policy_weights());
        for n in &mut nets_only {
            n.optim = None;
        }
        let e = third.restore(&nets_only, 5).unwrap_err().to_string();
        assert!(e.contains("no optimiser state"), "{e}");
        let mut wrong = cfg();
        wrong.hidden = vec![16, 16];
        let mut other = Ddpg::new((1, 1, 1), &wrong, PLAIN, 1, Device::flex());
        let e = other.restore(&back.nets, 5).unwrap_err().to_string();
        assert!(e.contains("weights"), "{e}");
    }

    #[test]
    fn targets_are_clipped_and_critic_is_alone_in_its_step() {
        let _rng = crate::shared::testing::rng_lock();
        // gamma 0.9: targets lie in [-10, 0]; a reward of +5 must not pull Q above 0.
        let mut c = cfg();
        c.lr = 1e-2;
        let mut ddpg = Ddpg::new((1, 1, 1), &c, PLAIN, 5, Device::flex());
        let d = DIMS;
        let b = 16;
        let mut p = vec![0.0; protocol::batch_len(&d, b)];
        p[3 * b..4 * b].fill(5.0);
        let view = BatchView::split(&d, b, &p);
        let mut s = ddpg.update(&view);
        for _ in 0..300 {
            s = ddpg.update(&view);
        }
        assert!(
            s.mean_q.abs() < 0.2,
            "mean Q {} should sit at the clip, 0",
            s.mean_q
        );
    }
}
