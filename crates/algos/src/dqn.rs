//! DQN with a Polyak-averaged target network, as the HER paper trains bit
//! flipping: Q(s‖g) for every action, targets `r + γ (1 - done) max Q'`
//! clipped to `[-1/(1-γ), 0]`, Adam. Actors act epsilon-greedily
//! (`actor.random_eps`).

use crate::shared::{
    Head, Mlp, NetState, Norm, Polyak, check_states, fill_inputs, mlp_sizes, restore_target,
    restore_trained, step, take, to_flat,
};
use crate::{Actions, Algorithm, Slice, UpdateStats};
use burn::module::Module;
use burn::optim::{AdamConfig, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
use protocol::BatchView;
use protocol::config::LearnerSection;
use serde::{Deserialize, Serialize};

pub static SLICE: Slice = Slice {
    name: "dqn",
    actions: Actions::Discrete,
    head: Head::QValues,
    keys: &[],
    settings: crate::shared::section::<Settings>,
    build: |cfg, device| {
        let d = cfg.shape().dims;
        let n = cfg.shape().spec.discrete_actions.unwrap_or(1);
        Ok(Box::new(Dqn::new(
            d.obs,
            d.goal,
            n,
            &cfg.learner,
            cfg.run.seed,
            device,
        )))
    },
};

/// `[learner.dqn]`: DQN has no settings beyond the shared ones.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Settings {}

impl crate::shared::Settings for Settings {
    fn check(&self) -> anyhow::Result<()> {
        Ok(())
    }
}

pub struct Dqn {
    online: Mlp,
    target: Mlp,
    optim: ModuleOptimizer,
    pub sizes: Vec<usize>,
    obs_dim: usize,
    goal_dim: usize,
    n_actions: usize,
    gamma: f32,
    lr: f64,
    polyak: f32,
    clip_target: bool,
    /// `Some(clip)`: inputs normalised, then clipped to ±clip.
    norm_clip: Option<f32>,
    device: Device,
    pub updates: u64,
    polyak_avg: Polyak,
    online_flat: Vec<f32>,
    x: Vec<f32>,
    x2: Vec<f32>,
}

impl Dqn {
    pub fn new(
        obs_dim: usize,
        goal_dim: usize,
        n_actions: usize,
        cfg: &LearnerSection,
        seed: u64,
        device: Device,
    ) -> Self {
        device.seed(seed);
        let sizes = mlp_sizes(obs_dim + goal_dim, &cfg.hidden, n_actions);
        let ad = device.clone().autodiff();
        let online = Mlp::new(&sizes, &ad);
        let target = online.valid();
        let polyak_avg = Polyak::new(&target);
        Dqn {
            online,
            target,
            optim: AdamConfig::new().with_epsilon(cfg.adam_epsilon).init(),
            sizes,
            obs_dim,
            goal_dim,
            n_actions,
            gamma: cfg.gamma,
            lr: cfg.lr,
            polyak: cfg.polyak,
            clip_target: cfg.clip_target,
            norm_clip: cfg.normalize.then_some(cfg.norm_clip),
            device: ad,
            updates: 0,
            polyak_avg,
            online_flat: Vec::new(),
            x: Vec::new(),
            x2: Vec::new(),
        }
    }
}

impl Algorithm for Dqn {
    /// One gradient step on a batch.
    fn update(&mut self, batch: &BatchView) -> UpdateStats {
        let b = batch.batch;
        let n = self.n_actions;
        let dims = (self.obs_dim, self.goal_dim);
        let w = dims.0 + dims.1;
        let norm = self.norm_clip.map(|clip| Norm {
            stats: batch.norm,
            clip,
        });
        fill_inputs(&mut self.x, batch.obs, batch.goal, norm, dims, b);
        fill_inputs(&mut self.x2, batch.next_obs, batch.goal, norm, dims, b);
        let (x, x2) = (self.x.clone(), self.x2.clone());

        // Targets on the plain target network: constants for the gradient.
        let plain = self.target.devices()[0].clone();
        let q_next = self
            .target
            .forward(Tensor::<2>::from_data(TensorData::new(x2, [b, w]), &plain))
            .into_data()
            .try_to_vec::<f32>()
            .expect("f32 output");
        let lo = -1.0 / (1.0 - self.gamma);
        let y: Vec<f32> = (0..b)
            .map(|i| {
                let best = q_next[i * n..(i + 1) * n]
                    .iter()
                    .copied()
                    .fold(f32::NEG_INFINITY, f32::max);
                let t = batch.reward[i] + self.gamma * (1.0 - batch.done[i]) * best;
                if self.clip_target {
                    t.clamp(lo, 0.0)
                } else {
                    t
                }
            })
            .collect();
        let mut onehot = vec![0.0f32; b * n];
        for i in 0..b {
            let a = (batch.act[i].max(0.0) as usize).min(n - 1);
            onehot[i * n + a] = 1.0;
        }

        let dev = &self.device;
        let q = self
            .online
            .forward(Tensor::<2>::from_data(TensorData::new(x, [b, w]), dev));
        let q_a = (q * Tensor::<2>::from_data(TensorData::new(onehot, [b, n]), dev)).sum_dim(1);
        let y = Tensor::<2>::from_data(TensorData::new(y, [b, 1]), dev);
        let mean_q = q_a.clone().mean().into_scalar::<f32>();
        let loss = (q_a - y).square().mean();
        let loss_value = loss.clone().into_scalar::<f32>();
        let skipped = !(loss_value.is_finite() && mean_q.is_finite());
        if !skipped {
            self.online = step(take(&mut self.online), &mut self.optim, loss, self.lr);
            self.updates += 1;
        }
        UpdateStats {
            loss: loss_value,
            actor_loss: 0.0,
            mean_q,
            skipped,
        }
    }

    fn update_target(&mut self) {
        let target = take(&mut self.target);
        self.target = self.polyak_avg.step(&self.online, target, self.polyak);
    }

    fn policy_weights(&mut self) -> &[f32] {
        to_flat(&self.online, &mut self.online_flat);
        &self.online_flat
    }

    fn policy_sizes(&self) -> &[usize] {
        &self.sizes
    }

    fn head(&self) -> Head {
        Head::QValues
    }

    fn updates(&self) -> u64 {
        self.updates
    }

    fn state(&self) -> Vec<NetState> {
        vec![
            NetState::of("q", &self.online, Some(&self.optim)),
            NetState::of("q_target", &self.target, None),
        ]
    }

    fn restore(&mut self, nets: &[NetState], updates: u64) -> anyhow::Result<()> {
        check_states(nets, &[("q", &self.online), ("q_target", &self.target)])?;
        restore_trained(nets, "q", &mut self.online, &mut self.optim)?;
        self.polyak_avg = restore_target(nets, "q_target", &mut self.target)?;
        self.updates = updates;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::Dims;

    fn cfg() -> LearnerSection {
        let mut c = LearnerSection::defaults("dqn");
        c.hidden = vec![32];
        c.lr = 1e-2;
        c.gamma = 0.9;
        c.batch_size = 8;
        c.polyak = 0.5;
        c.target_update_every = 1;
        c.normalize = false;
        c.prefetch = 1;
        c
    }

    #[test]
    fn learns_a_one_step_bandit() {
        let _rng = crate::shared::testing::rng_lock();
        // Two actions, terminal transitions: action 1 pays 0, action 0 pays -1.
        let mut dqn = Dqn::new(1, 1, 2, &cfg(), 1, Device::flex());
        let d = Dims {
            obs: 1,
            goal: 1,
            act: 1,
            max_steps: 1,
        };
        let b = 8;
        let mut p = vec![0.0; protocol::batch_len(&d, b)];
        {
            let (obs, rest) = p.split_at_mut(b);
            obs.fill(0.5);
            let (_goal, rest) = rest.split_at_mut(b);
            let (act, rest) = rest.split_at_mut(b);
            let (rew, rest) = rest.split_at_mut(b);
            for i in 0..b {
                act[i] = (i % 2) as f32;
                rew[i] = if i % 2 == 1 { 0.0 } else { -1.0 };
            }
            let (_next, rest) = rest.split_at_mut(b);
            rest[..b].fill(1.0);
        }
        let view = BatchView::split(&d, b, &p);
        for _ in 0..300 {
            dqn.update(&view);
            dqn.update_target();
        }
        let w = dqn.policy_weights().to_vec();
        let mut pol = crate::PolicyNet::new((1, 1), &[32], 2, Head::QValues, None, Device::flex());
        pol.load(&pol.norm.clone(), &w);
        let q = pol.forward(&[0.5], &[0.0], 1);
        assert!((q[0] + 1.0).abs() < 0.1 && q[1].abs() < 0.1, "{q:?}");
        assert_eq!(pol.greedy(&[0.5], &[0.0], 1), vec![1]);
    }
}
