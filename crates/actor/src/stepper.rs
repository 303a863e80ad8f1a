//! Steps a set of environments with one policy, batching inference across
//! them, and collects finished episodes in the wire layout.

use learner::PolicyNet;
use protocol::{Dims, EPISODE_TEST, EpisodeHeader, PROTOCOL_VERSION};
use rand::{Rng, RngCore, SeedableRng, rngs::SmallRng};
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
    n_actions: usize,
    rng: SmallRng,
    run_id: u64,
    actor_id: u32,
    test: bool,
    next_episode: u64,
    obs_buf: Vec<f32>,
    goal_buf: Vec<f32>,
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
        let n_actions = envs[0]
            .spec()
            .discrete_actions
            .expect("DQN actors need discrete actions");
        let mut s = Stepper {
            tracks: Vec::new(),
            envs,
            dims,
            n_actions,
            rng: SmallRng::seed_from_u64(seed),
            run_id,
            actor_id,
            test,
            next_episode: 0,
            obs_buf: Vec::new(),
            goal_buf: Vec::new(),
            env_steps: 0,
        };
        for i in 0..s.envs.len() {
            let seed = s.rng.next_u64();
            s.envs[i].reset(seed);
            s.tracks.push(Track::start(s.envs[i].as_ref()));
        }
        s
    }

    /// Restarts every environment from the given seeds (the evaluator's fixed test set).
    pub fn reset_all(&mut self, seeds: &[u64]) {
        for (i, &seed) in seeds.iter().enumerate() {
            self.envs[i].reset(seed);
            self.tracks[i] = Track::start(self.envs[i].as_ref());
        }
    }

    /// One step of every environment; finished episodes go to `done`.
    /// `epsilon`: chance of a uniformly random action.
    pub fn step(
        &mut self,
        policy: &mut PolicyNet,
        policy_version: u64,
        epsilon: f64,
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
        let greedy = policy.greedy(&self.obs_buf, &self.goal_buf, n);
        for (i, &best) in greedy.iter().enumerate() {
            let a = if epsilon > 0.0 && self.rng.random_bool(epsilon) {
                self.rng.random_range(0..self.n_actions)
            } else {
                best
            };
            let info = self.envs[i].step(&[a as f32]);
            self.env_steps += 1;
            let o = self.envs[i].obs();
            let t = &mut self.tracks[i];
            t.obs.extend_from_slice(&o.observation);
            t.achieved.extend_from_slice(&o.achieved_goal);
            t.actions.push(a as f32);
            t.steps += 1;
            if info.terminated || info.truncated {
                done.push(self.finish(i, policy_version, info.is_success));
                if reset_finished {
                    let seed = self.rng.next_u64();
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
            protocol_version: PROTOCOL_VERSION,
            flags: if self.test { EPISODE_TEST } else { 0 },
            run_id: self.run_id,
            actor_id: self.actor_id,
            env_index: i as u32,
            episode_id: self.next_episode,
            policy_version,
            steps: t.steps as u32,
            obs_dim: self.dims.obs as u32,
            goal_dim: self.dims.goal as u32,
            act_dim: self.dims.act as u32,
            success: success as u32,
            payload_len: payload.len() as u32,
        };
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
