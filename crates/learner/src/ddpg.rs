//! DDPG as the HER paper's reference implementation trains the arm tasks:
//! a deterministic `tanh` actor and a Q critic on (observation ‖ goal ‖
//! action), critic targets `r + γ Q'(s', π'(s'))` clipped to
//! `[-1/(1-γ), 0]` (the arm episodes end by truncation only, so the done
//! mask is zero for them), actor loss `-mean Q(s, π(s)) + l2 · mean π²`,
//! Adam for both, Polyak-averaged target networks once per cycle.

use crate::algo::{Algorithm, UpdateStats};
use crate::nets::{
    Head, Mlp, NetState, Norm, Polyak, fill_inputs, mlp_sizes, optim_from, restore_flat,
    take_state, to_flat,
};
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::activation::tanh;
use burn::tensor::{Device, Tensor, TensorData};
use protocol::BatchView;
use protocol::config::LearnerSection;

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
    obs_dim: usize,
    goal_dim: usize,
    act_dim: usize,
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
    x: Vec<f32>,
    x2: Vec<f32>,
    flat: Vec<f32>,
}

impl Ddpg {
    pub fn new(
        (obs_dim, goal_dim, act_dim): (usize, usize, usize),
        cfg: &LearnerSection,
        seed: u64,
        device: Device,
    ) -> Self {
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
            obs_dim,
            goal_dim,
            act_dim,
            gamma: cfg.gamma,
            lr: cfg.lr,
            polyak: cfg.polyak,
            action_l2: cfg.action_l2,
            clip_target: cfg.clip_target,
            norm_clip: cfg.normalize.then_some(cfg.norm_clip),
            device: ad,
            updates: 0,
            x: Vec::new(),
            x2: Vec::new(),
            flat: Vec::new(),
        }
    }

    fn rows(&self, data: &[f32], cols: usize, dev: &Device) -> Tensor<2> {
        Tensor::<2>::from_data(
            TensorData::new(data.to_vec(), [data.len() / cols, cols]),
            dev,
        )
    }
}

/// Inputs of one update, as tensors.
struct Inputs {
    /// Normalised (observation ‖ goal), autodiff device.
    x: Tensor<2>,
    act: Tensor<2>,
    /// Normalised (next observation ‖ goal), plain device.
    x2: Tensor<2>,
    reward: Tensor<2>,
    not_done: Tensor<2>,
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
    let q2 = critic_target.forward(Tensor::cat(vec![inp.x2.clone(), a2], 1));
    let mut y = q2
        .mul(inp.not_done.clone())
        .mul_scalar(gamma)
        .add(inp.reward.clone());
    if clip {
        y = y.clamp(-1.0 / (1.0 - gamma), 0.0);
    }
    let q = critic.forward(Tensor::cat(vec![inp.x.clone(), inp.act.clone()], 1));
    let mean_q = q.clone().mean().into_scalar::<f32>();
    let loss = (q - y).square().mean();
    let value = loss.clone().into_scalar::<f32>();
    (loss, value, mean_q)
}

/// The actor's loss: `-mean Q(s, π(s)) + l2 · mean π²` through a critic
/// whose parameters are constants, so the gradient reaches the actor only
/// and no work is spent on the critic's weights.
fn actor_loss(actor: &Mlp, frozen_critic: &Mlp, x: &Tensor<2>, action_l2: f32) -> (Tensor<1>, f32) {
    let pi = tanh(actor.forward(x.clone()));
    let q_pi = frozen_critic.forward(Tensor::cat(vec![x.clone(), pi.clone()], 1));
    let loss = q_pi.mean().neg() + pi.square().mean().mul_scalar(action_l2);
    let value = loss.clone().into_scalar::<f32>();
    (loss, value)
}

fn step(net: Mlp, optim: &mut ModuleOptimizer, loss: Tensor<1>, lr: f64) -> Mlp {
    let grads = GradientsParams::from_grads(loss.backward(), &net);
    optim.step(lr, net, grads)
}

impl Algorithm for Ddpg {
    /// Both gradients come from the same parameters, as in the reference
    /// implementation (one session run computes both, then both are
    /// applied), so the two halves are independent and run side by side.
    fn update(&mut self, batch: &BatchView) -> UpdateStats {
        let b = batch.batch;
        let dims = (self.obs_dim, self.goal_dim);
        let w = dims.0 + dims.1;
        let norm = self.norm_clip.map(|clip| Norm {
            stats: batch.norm,
            clip,
        });
        fill_inputs(&mut self.x, batch.obs, batch.goal, norm, dims, b);
        fill_inputs(&mut self.x2, batch.next_obs, batch.goal, norm, dims, b);
        let inp = Inputs {
            x: self.rows(&self.x, w, &self.device),
            act: self.rows(batch.act, self.act_dim, &self.device),
            x2: self.rows(&self.x2, w, &self.plain),
            reward: self.rows(batch.reward, 1, &self.plain),
            not_done: self.rows(batch.done, 1, &self.plain).neg().add_scalar(1.0),
        };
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
            let critic = std::mem::replace(&mut self.critic, Mlp::empty());
            let actor = std::mem::replace(&mut self.actor, Mlp::empty());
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
        let t = std::mem::replace(&mut self.actor_target, Mlp::empty());
        self.actor_target = self.actor_avg.step(&self.actor, t, self.polyak);
        let t = std::mem::replace(&mut self.critic_target, Mlp::empty());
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
        let a = take_state(nets, "actor", &self.actor)?;
        let c = take_state(nets, "critic", &self.critic)?;
        let at = take_state(nets, "actor_target", &self.actor_target)?;
        let ct = take_state(nets, "critic_target", &self.critic_target)?;
        let placeholder = || AdamConfig::new().init();
        let actor_optim = optim_from(std::mem::replace(&mut self.actor_optim, placeholder()), a)?;
        let critic_optim = optim_from(std::mem::replace(&mut self.critic_optim, placeholder()), c)?;
        (self.actor_optim, self.critic_optim) = (actor_optim, critic_optim);
        let take = |m: &mut Mlp| std::mem::replace(m, Mlp::empty());
        self.actor = restore_flat(take(&mut self.actor), &a.weights, &a.ids);
        self.critic = restore_flat(take(&mut self.critic), &c.weights, &c.ids);
        self.actor_target = restore_flat(take(&mut self.actor_target), &at.weights, &at.ids);
        self.critic_target = restore_flat(take(&mut self.critic_target), &ct.weights, &ct.ids);
        self.actor_avg = Polyak::new(&self.actor_target);
        self.critic_avg = Polyak::new(&self.critic_target);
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

    fn cfg() -> LearnerSection {
        let mut c = LearnerSection::defaults(protocol::Algo::Ddpg);
        c.hidden = vec![32, 32];
        c.gamma = 0.9;
        c.batch_size = 64;
        c.polyak = 0.5;
        c.action_l2 = 0.0;
        c.normalize = false;
        c
    }

    /// One-step task, all transitions terminal: reward `-(a - 0.5)²`, so
    /// the critic must learn the reward and the actor must move to 0.5.
    fn bandit(device: Device) -> (Vec<f32>, f32) {
        let mut ddpg = Ddpg::new((1, 1, 1), &cfg(), 3, device.clone());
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
        let (a, _) = bandit(Device::flex());
        assert!((a[0] - 0.5).abs() < 0.1, "action {a:?}, expected about 0.5");
    }

    #[cfg(feature = "ndarray")]
    #[test]
    fn learns_a_one_step_continuous_bandit_on_ndarray() {
        let dev = policy::device_of(protocol::Backend::Ndarray).unwrap();
        let (a, _) = bandit(dev);
        assert!((a[0] - 0.5).abs() < 0.1, "action {a:?}, expected about 0.5");
    }

    #[test]
    fn a_restored_learner_goes_on_exactly_where_the_saved_one_was() {
        let d = DIMS;
        let b = 32;
        let mut p = vec![0.0; protocol::batch_len(&d, b)];
        for (i, v) in p.iter_mut().enumerate() {
            *v = ((i * 7919) % 101) as f32 / 101.0 - 0.5;
        }
        let view = BatchView::split(&d, b, &p);
        let mut first = Ddpg::new((1, 1, 1), &cfg(), 3, Device::flex());
        for _ in 0..5 {
            first.update(&view);
        }
        first.update_target();
        let path = std::env::temp_dir()
            .join(format!("hs-state-{}", std::process::id()))
            .join(protocol::run_folder::LEARNER_STATE);
        crate::checkpoint::LearnerState {
            algo: "ddpg".into(),
            run_id: 1,
            layout_hash: 2,
            version: 3,
            env_steps: 4,
            updates: first.updates(),
            norm: vec![0.0, 1.0, 0.0, 1.0],
            nets: first.state(),
        }
        .save(&path)
        .unwrap();
        let back = crate::checkpoint::LearnerState::load(&path).unwrap();
        std::fs::remove_dir_all(path.parent().unwrap()).unwrap();
        assert!(back.nets == first.state(), "state reads back as written");
        assert_eq!((back.version, back.updates), (3, 5));

        // Another seed: only the restore can make it equal.
        let mut second = Ddpg::new((1, 1, 1), &cfg(), 99, Device::flex());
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
        let untrained = Ddpg::new((1, 1, 1), &cfg(), 7, Device::flex()).state();
        let mut nets_only = back.nets.clone();
        for (n, u) in nets_only.iter_mut().zip(&untrained) {
            n.optim = u.optim.clone();
        }
        let mut third = Ddpg::new((1, 1, 1), &cfg(), 99, Device::flex());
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
        let mut other = Ddpg::new((1, 1, 1), &wrong, 1, Device::flex());
        let e = other.restore(&back.nets, 5).unwrap_err().to_string();
        assert!(e.contains("weights"), "{e}");
    }

    #[test]
    fn targets_are_clipped_and_critic_is_alone_in_its_step() {
        // gamma 0.9: targets lie in [-10, 0]; a reward of +5 must not pull Q above 0.
        let mut c = cfg();
        c.lr = 1e-2;
        let mut ddpg = Ddpg::new((1, 1, 1), &c, 5, Device::flex());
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
