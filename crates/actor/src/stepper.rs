//! Steps a set of environments with one policy, batching inference across
//! them, explores, and collects finished episodes in the wire layout.

pub use policy::Explore;
use policy::PolicyNet;
use protocol::{Dims, EPISODE_TEST, EpisodeHeader};
use rand::{RngCore, SeedableRng, rngs::SmallRng};
use sim::GoalEnv;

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
        let mut s = Stepper {
            tracks: Vec::new(),
            envs,
            dims,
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
            let row = &out[i * width..(i + 1) * width];
            policy
                .head
                .act(row, explore, &mut self.rng, &mut self.action);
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
        let env = sim::make(&cfg.env.native(false).unwrap());
        let (head, n_out) = algos::acting(&cfg).unwrap();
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
                    sample: true,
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
                    sample: true,
                },
                &mut done,
                true,
            );
        }
        assert!(!done.is_empty());
        assert!(done[0].payload.iter().all(|v| v.is_finite()));
    }
}
