//! DQN with a Polyak-averaged target network, as the HER paper trains bit
//! flipping: Q(s‖g) for every action, targets `r + γ (1 - done) max Q'`
//! clipped to `[-1/(1-γ), 0]`, Adam.

use crate::nets::{Mlp, dqn_sizes, from_flat, normalize_rows, to_flat};
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
use protocol::BatchView;
use protocol::config::LearnerSection;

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
    normalize: bool,
    device: Device,
    pub updates: u64,
    online_flat: Vec<f32>,
    target_flat: Vec<f32>,
}

pub struct UpdateStats {
    pub loss: f32,
    pub mean_q: f32,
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
        let sizes = dqn_sizes(obs_dim, goal_dim, &cfg.hidden, n_actions);
        let ad = device.clone().autodiff();
        let online = Mlp::new(&sizes, &ad);
        let target = online.valid();
        let mut target_flat = Vec::new();
        to_flat(&target, &mut target_flat);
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
            normalize: cfg.normalize,
            device: ad,
            updates: 0,
            online_flat: Vec::new(),
            target_flat,
        }
    }

    fn inputs(&self, obs: &[f32], goal: &[f32], norm: &[f32], b: usize) -> Vec<f32> {
        let (o, g) = (self.obs_dim, self.goal_dim);
        let mut x = Vec::with_capacity(b * (o + g));
        for r in 0..b {
            x.extend_from_slice(&obs[r * o..(r + 1) * o]);
            x.extend_from_slice(&goal[r * g..(r + 1) * g]);
        }
        if self.normalize {
            let (om, rest) = norm.split_at(o);
            let (os, rest) = rest.split_at(o);
            let (gm, gs) = rest.split_at(g);
            for row in x.chunks_mut(o + g) {
                let (ro, rg) = row.split_at_mut(o);
                normalize_rows(ro, om, os);
                normalize_rows(rg, gm, gs);
            }
        }
        x
    }

    /// One gradient step on a batch.
    pub fn update(&mut self, batch: &BatchView) -> UpdateStats {
        let b = batch.batch;
        let n = self.n_actions;
        let w = self.obs_dim + self.goal_dim;
        let x = self.inputs(batch.obs, batch.goal, batch.norm, b);
        let x2 = self.inputs(batch.next_obs, batch.goal, batch.norm, b);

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
        let grads = GradientsParams::from_grads(loss.backward(), &self.online);
        let online = std::mem::replace(&mut self.online, Mlp::new(&[1, 1], &self.device));
        self.online = self.optim.step(self.lr, online, grads);
        self.updates += 1;
        UpdateStats {
            loss: loss_value,
            mean_q,
        }
    }

    /// target ← polyak · target + (1 − polyak) · online.
    pub fn update_target(&mut self) {
        to_flat(&self.online, &mut self.online_flat);
        let p = self.polyak;
        for (t, o) in self.target_flat.iter_mut().zip(&self.online_flat) {
            *t = p * *t + (1.0 - p) * o;
        }
        let target = std::mem::replace(&mut self.target, self.online.valid());
        self.target = from_flat(target, &self.target_flat);
    }

    /// The online network's weights, flat, for a policy snapshot.
    pub fn policy_weights(&mut self) -> &[f32] {
        to_flat(&self.online, &mut self.online_flat);
        &self.online_flat
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::Dims;

    fn cfg() -> LearnerSection {
        LearnerSection {
            algo: "dqn".into(),
            hidden: vec![32],
            lr: 1e-2,
            adam_epsilon: 1e-8,
            gamma: 0.9,
            batch_size: 8,
            polyak: 0.5,
            target_update_every: 1,
            publish_every: 1,
            clip_target: true,
            normalize: false,
            prefetch: 1,
        }
    }

    #[test]
    fn learns_a_one_step_bandit() {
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
        let mut pol = crate::PolicyNet::new(1, 1, &[32], 2, false, Device::flex());
        pol.load(&pol.norm.clone(), &w);
        let q = pol.forward(&[0.5], &[0.0], 1);
        assert!((q[0] + 1.0).abs() < 0.1 && q[1].abs() < 0.1, "{q:?}");
        assert_eq!(pol.greedy(&[0.5], &[0.0], 1), vec![1]);
    }
}
