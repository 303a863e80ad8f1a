//! Steps a set of environments with one policy, batching inference across
//! them, explores, and collects finished episodes in the wire layout.

use policy::{Head, PolicyNet};
use protocol::{Dims, EPISODE_TEST, EpisodeHeader};
use rand::{Rng, RngCore, SeedableRng, rngs::SmallRng};
use rand_distr::StandardNormal;
use sim::GoalEnv;

/// How an actor departs from its policy.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Explore {
    /// Probability of a uniformly random action (DQN: epsilon-greedy).
    pub random_eps: f64,
    /// Continuous actions: Gaussian noise of this standard deviation on
    /// each entry, then clipped to [-1, 1].
    pub noise_std: f64,
}

impl Explore {
    /// The evaluator's deterministic policy.
    pub const NONE: Explore = Explore {
        random_eps: 0.0,
        noise_std: 0.0,
    };
}

/// One episode in progress.
struct Track {
    obs: Vec<f32>,
    achieved: Vec<f32>,
    desired: Vec<f32>,
    actions: Vec<f32>,
    steps: usize,
}

impl Track {
    fn start(env: &dyn GoalEnv) -> Self {
        let o = env.obs();
        Track {
            obs: o.observation.clone(),
            achieved: o.achieved_goal.clone(),
            desired: o.desired_goal.clone(),
            actions: Vec::new(),
            steps: 0,
        }
    }
}

/// A finished episode, ready to send.
pub struct Finished {
    pub header: EpisodeHeader,
    pub payload: Vec<f32>,
    pub success: bool,
}

pub struct Stepper {
    envs: Vec<Box<dyn GoalEnv>>,
    tracks: Vec<Track>,
    dims: Dims,
    /// `Some(n)`: discrete actions `0..n`; `None`: `dims.act` floats in [-1, 1].
    discrete: Option<usize>,
    rng: SmallRng,
    run_id: u64,
    actor_id: u32,
    test: bool,
    next_episode: u64,
    obs_buf: Vec<f32>,
    goal_buf: Vec<f32>,
    action: Vec<f32>,
    pub env_steps: u64,
}

impl Stepper {
    pub fn new(
        envs: Vec<Box<dyn GoalEnv>>,
        dims: Dims,
        run_id: u64,
        actor_id: u32,
        seed: u64,
        test: bool,
    ) -> Self {
        let discrete = envs[0].spec().discrete_actions;
        let mut s = Stepper {
            tracks: Vec::new(),
            envs,
            dims,
            discrete,
            rng: SmallRng::seed_from_u64(seed),
            run_id,
            actor_id,
            test,
            // Ids go on rising across restarts (and hosts, with clocks in
            // step), so that a replay tells a resent episode from a new one.
            next_episode: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_nanos() as u64),
            obs_buf: Vec::new(),
            goal_buf: Vec::new(),
            action: Vec::new(),
            env_steps: 0,
        };
        for i in 0..s.envs.len() {
            let seed = crate::seeds::training_episode(s.rng.next_u64());
            s.envs[i].reset(seed);
            s.tracks.push(Track::start(s.envs[i].as_ref()));
        }
        s
    }

    /// Restarts every environment from the given seeds (the evaluator's test episodes).
    pub fn reset_all(&mut self, seeds: &[u64]) {
        for (i, &seed) in seeds.iter().enumerate() {
            self.envs[i].reset(seed);
            self.tracks[i] = Track::start(self.envs[i].as_ref());
        }
    }

    /// Environment `i`'s observation now.
    pub fn obs(&self, i: usize) -> &sim::Obs {
        self.envs[i].obs()
    }

    /// One step of every environment; finished episodes go to `done`.
    /// Inference runs once for all environments.
    pub fn step(
        &mut self,
        policy: &mut PolicyNet,
        policy_version: u64,
        explore: Explore,
        done: &mut Vec<Finished>,
        reset_finished: bool,
    ) {
        let n = self.envs.len();
        self.obs_buf.clear();
        self.goal_buf.clear();
        for e in &self.envs {
            self.obs_buf.extend_from_slice(&e.obs().observation);
            self.goal_buf.extend_from_slice(&e.obs().desired_goal);
        }
        let out = policy.forward(&self.obs_buf, &self.goal_buf, n);
        let width = policy.n_out();
        for i in 0..n {
            self.choose(policy.head, &out[i * width..(i + 1) * width], explore);
            let info = self.envs[i].step(&self.action);
            self.env_steps += 1;
            let o = self.envs[i].obs();
            let t = &mut self.tracks[i];
            t.obs.extend_from_slice(&o.observation);
            t.achieved.extend_from_slice(&o.achieved_goal);
            t.actions.extend_from_slice(&self.action);
            t.steps += 1;
            if info.terminated || info.truncated {
                done.push(self.finish(i, policy_version, info.is_success));
                if reset_finished {
                    let seed = crate::seeds::training_episode(self.rng.next_u64());
                    self.envs[i].reset(seed);
                    self.tracks[i] = Track::start(self.envs[i].as_ref());
                }
            }
        }
    }

    /// Sets `self.action` from one row of policy outputs: the greedy index
    /// (DQN) or the actor's action with noise (DDPG), or with probability
    /// `random_eps` a uniformly random action.
    fn choose(&mut self, head: Head, out: &[f32], explore: Explore) {
        let random = explore.random_eps > 0.0 && self.rng.random_bool(explore.random_eps);
        self.action.clear();
        match (head, self.discrete) {
            (Head::QValues, Some(n)) => {
                let a = if random {
                    self.rng.random_range(0..n)
                } else {
                    policy::net::argmax(out)
                };
                self.action.push(a as f32);
            }
            _ => {
                for &u in out {
                    let a = if random {
                        self.rng.random_range(-1.0..=1.0)
                    } else if explore.noise_std > 0.0 {
                        let z: f64 = self.rng.sample(StandardNormal);
                        u + (explore.noise_std * z) as f32
                    } else {
                        u
                    };
                    self.action.push(a.clamp(-1.0, 1.0));
                }
            }
        }
    }

    fn finish(&mut self, i: usize, policy_version: u64, success: bool) -> Finished {
        let t = &self.tracks[i];
        let mut payload = Vec::with_capacity(protocol::episode_len(&self.dims, t.steps));
        payload.extend_from_slice(&t.obs);
        payload.extend_from_slice(&t.achieved);
        payload.extend_from_slice(&t.desired);
        payload.extend_from_slice(&t.actions);
        let header = EpisodeHeader {
            flags: if self.test { EPISODE_TEST } else { 0 },
            actor_id: self.actor_id,
            env_index: i as u32,
            episode_id: self.next_episode,
            policy_version,
            success: success as u32,
            ..EpisodeHeader::new(&self.dims, self.run_id, t.steps)
        };
        debug_assert_eq!(payload.len(), header.payload_len as usize);
        self.next_episode += 1;
        Finished {
            header,
            payload,
            success,
        }
    }

    pub fn len(&self) -> usize {
        self.envs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Device;

    /// A stepper over one environment of `preset` (bit flipping with 4
    /// bits) and a small policy network for it.
    fn stepper(preset: &str) -> (Stepper, PolicyNet) {
        let path = format!(
            "{}/../../deploy/presets/{preset}.toml",
            env!("CARGO_MANIFEST_DIR")
        );
        let cfg = protocol::RunConfig::load(&path, &["env.bits=4".into()]).unwrap();
        let env = cfg.env.make_native().unwrap();
        let (head, n_out) = policy::policy_shape(&cfg).unwrap();
        let dims = cfg.shape().dims;
        let net = PolicyNet::new(
            (dims.obs, dims.goal),
            &[16],
            n_out,
            head,
            None,
            Device::flex(),
        );
        (Stepper::new(vec![env], dims, 1, 0, 7, false), net)
    }

    #[test]
    fn continuous_exploration_stays_in_bounds_and_randomises() {
        let (mut st, mut net) = stepper("reach");
        let out = net.forward(
            &st.envs[0].obs().observation.clone(),
            &st.envs[0].obs().desired_goal.clone(),
            1,
        );
        let greedy = out.clone();
        // Noise only: near the policy's action, inside [-1, 1].
        let mut dev = 0.0;
        for _ in 0..2000 {
            st.choose(
                Head::Tanh,
                &greedy,
                Explore {
                    random_eps: 0.0,
                    noise_std: 0.2,
                },
            );
            assert!(st.action.iter().all(|a| (-1.0..=1.0).contains(a)));
            dev += (st.action[0] - greedy[0].clamp(-1.0, 1.0)).abs() as f64;
        }
        let mean_dev = dev / 2000.0;
        assert!(
            mean_dev > 0.05 && mean_dev < 0.25,
            "mean |noise| {mean_dev}"
        );
        // Random actions only: spread over the whole box.
        let (mut lo, mut hi) = (1.0f32, -1.0f32);
        for _ in 0..2000 {
            st.choose(
                Head::Tanh,
                &greedy,
                Explore {
                    random_eps: 1.0,
                    noise_std: 0.0,
                },
            );
            lo = lo.min(st.action[1]);
            hi = hi.max(st.action[1]);
        }
        assert!(lo < -0.95 && hi > 0.95, "random actions span [{lo}, {hi}]");
        // Deterministic: the policy's action itself.
        st.choose(Head::Tanh, &greedy, Explore::NONE);
        assert_eq!(st.action, greedy);
    }

    #[test]
    fn a_batched_step_moves_every_env_and_finishes_episodes() {
        let (mut st, mut net) = stepper("reach");
        let mut done = Vec::new();
        for _ in 0..50 {
            st.step(
                &mut net,
                3,
                Explore {
                    random_eps: 0.3,
                    noise_std: 0.2,
                },
                &mut done,
                true,
            );
        }
        assert_eq!(done.len(), 1);
        let ep = &done[0];
        assert_eq!(ep.header.steps, 50);
        assert_eq!(ep.header.act_dim, 4);
        assert_eq!(ep.payload.len(), protocol::episode_len(&st.dims, 50));
        let (mut st, mut net) = stepper("bitflip15");
        done.clear();
        for _ in 0..4 {
            st.step(
                &mut net,
                0,
                Explore {
                    random_eps: 1.0,
                    noise_std: 0.0,
                },
                &mut done,
                true,
            );
        }
        assert!(!done.is_empty());
        assert!(done[0].payload.iter().all(|v| v.is_finite()));
    }
}
