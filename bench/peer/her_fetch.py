"""Side-by-side reference: OpenAI baselines' HER (DDPG + hindsight replay), ported to PyTorch.

A single-file port of openai/baselines `baselines/her` (commit ea25b9e), made
to run the reference algorithm on Gymnasium-Robotics' MuJoCo Fetch tasks
(`FetchPush-v4` by default; `--env` takes FetchReach-v4, FetchPickAndPlace-v4,
FetchSlide-v4) so that its test success can be plotted beside ours. It is
never a dependency of the project.

What follows which baselines file (names kept so the two can be read side by side):

  experiment/config.py  DEFAULT_PARAMS (3x256 ReLU, Adam 1e-3 both, batch 256,
                        buffer 1e6 transitions, polyak 0.95, action_l2 1.0,
                        clip_obs 200, norm_eps 0.01, norm_clip 5, n_cycles 50,
                        rollout_batch_size 2, n_batches 40, noise_eps 0.2,
                        random_eps 0.3, replay 'future' with k 4);
                        prepare_params (T = the env's max_episode_steps = 50,
                        gamma = 1 - 1/T = 0.98); configure_ddpg (clip_return
                        = 1/(1-gamma), clip_pos_returns); configure_her
                        (reward_fun = env.compute_reward)
  her_sampler.py        make_sample_her_transitions, line for line
  normalizer.py         Normalizer (float32 running sum/sumsq, count starts at 1,
                        std = sqrt(max(eps^2, E[x^2] - E[x]^2)), clip to +-5)
  replay_buffer.py      ReplayBuffer (episodes in float64 arrays, fill in order
                        then overwrite random episodes)
  util.py               nn (Xavier-uniform kernels, zero biases)
  actor_critic.py       ActorCritic (pi = max_u tanh(...), Q(o, g, u/max_u),
                        shared o/g normalisers)
  ddpg.py               DDPG: get_actions (gaussian noise, clip, eps-random),
                        store_episode (normaliser stats from the stored
                        episodes' relabelled transitions), sample_batch,
                        train (critic and actor gradients from one batch,
                        then both Adam steps), update_target_net
  common/mpi_adam.py    MpiAdam's update rule (one process)
  common/vec_env/dummy_vec_env.py + common/cmd_util.py
                        the envs stepped in lockstep, auto-reset on done,
                        env i seeded with seed + i, actions clipped
  rollout.py            RolloutWorker.generate_rollouts (stops when the time
                        limit reports done, so an episode stores T-1 = 49
                        transitions, as in baselines; success = is_success of
                        the last stored step)
  her.py                train (per cycle: rollouts, store, n_batches updates,
                        one target update; per epoch: deterministic test
                        rollouts with the main network)

Deviations, all for the side-by-side run: one process (no MPI, so no gradient
or normaliser averaging across workers); the test count is --test-episodes
(default 50, our evaluation count) rather than n_test_rollouts x
rollout_batch_size = 20; the run stops at --total-env-steps (counted as
baselines counts total_timesteps: T = 50 per episode per env, training
rollouts only) or --epochs; the info_is_success column is not stored (Fetch's
compute_reward ignores info); no policy pickles, but --checkpoint FILE keeps the
whole run state after every epoch so that a run longer than a sitting can be
stopped and resumed (rerun the same command; a resumed run takes the same
steps, bit for bit, as one that was never stopped; wall_s leaves out the
time spent writing checkpoints). `epoch` in the output
counts completed epochs from 1 (baselines logs from 0).

--evaluate N trains nothing: it loads --checkpoint (with the run's arguments)
and scores its policy, deterministic, on N fresh episodes, success at the last
step, also split by the goal's distance from the object at reset (10 cm bins
in the table plane), the split `hindsight evaluate` makes of ours.

Output: --out FILE gets one JSON line per epoch with the keys of our
metrics.jsonl that the plots read: epoch, env_steps, updates, wall_s,
test_success, train_success.

Setup (a scratch venv beside the checkout, ignored by git; see bench/peer/README.md):

    python3 -m venv .venv-peer
    .venv-peer/bin/pip install torch "mujoco==3.3.7" "gymnasium-robotics==1.4.2" numpy

--threads (default 2) is torch's thread count; give it no more than the idle
cores: on cores that are busy elsewhere, torch's threads wait on each other
and updates slow down many times over (use --threads 1 there).

Side-by-side run (our Push preset's budget, 400000 env steps):

    .venv-peer/bin/python bench/peer/her_fetch.py --env FetchPush-v4 --seed 1 \
        --total-env-steps 400000 --out docs/results/fetch-her-baselines/push-seed-1.jsonl

Runs of hours go through bench/peer/references.sh, which checkpoints each
(the checkpoint holds the replay buffer: about 300 MB on Slide) and resumes
it when rerun:

    bench/peer/references.sh slide
"""
import argparse
import json
import math
import os
import pickle
import sys
import time
from collections import deque

import numpy as np
import torch
import torch.nn as nn

import gymnasium as gym
import gymnasium_robotics

gym.register_envs(gymnasium_robotics)

# experiment/config.py DEFAULT_PARAMS (the entries this port uses).
DEFAULT_PARAMS = {
    'max_u': 1.,
    'layers': 3,
    'hidden': 256,
    'Q_lr': 0.001,
    'pi_lr': 0.001,
    'buffer_size': int(1E6),
    'polyak': 0.95,
    'action_l2': 1.0,
    'clip_obs': 200.,
    'relative_goals': False,
    'n_cycles': 50,
    'rollout_batch_size': 2,
    'n_batches': 40,
    'batch_size': 256,
    'n_test_rollouts': 10,
    'test_with_polyak': False,
    'random_eps': 0.3,
    'noise_eps': 0.2,
    'replay_strategy': 'future',
    'replay_k': 4,
    'norm_eps': 0.01,
    'norm_clip': 5,
}


# ---------------------------------------------------------------- her_sampler.py
def make_sample_her_transitions(replay_strategy, replay_k, reward_fun):
    if replay_strategy == 'future':
        future_p = 1 - (1. / (1 + replay_k))
    else:  # 'replay_strategy' == 'none'
        future_p = 0

    def _sample_her_transitions(episode_batch, batch_size_in_transitions):
        """episode_batch is {key: array(buffer_size x T x dim_key)}"""
        T = episode_batch['u'].shape[1]
        rollout_batch_size = episode_batch['u'].shape[0]
        batch_size = batch_size_in_transitions

        # Select which episodes and time steps to use.
        episode_idxs = np.random.randint(0, rollout_batch_size, batch_size)
        t_samples = np.random.randint(T, size=batch_size)
        transitions = {key: episode_batch[key][episode_idxs, t_samples].copy()
                       for key in episode_batch.keys()}

        # Select future time indexes proportional with probability future_p.
        her_indexes = np.where(np.random.uniform(size=batch_size) < future_p)
        future_offset = np.random.uniform(size=batch_size) * (T - t_samples)
        future_offset = future_offset.astype(int)
        future_t = (t_samples + 1 + future_offset)[her_indexes]

        # Replace goal with achieved goal for the HER transitions.
        future_ag = episode_batch['ag'][episode_idxs[her_indexes], future_t]
        transitions['g'][her_indexes] = future_ag

        info = {}
        for key, value in transitions.items():
            if key.startswith('info_'):
                info[key.replace('info_', '')] = value

        # Re-compute reward since we may have substituted the goal.
        reward_params = {k: transitions[k] for k in ['ag_2', 'g']}
        reward_params['info'] = info
        transitions['r'] = reward_fun(**reward_params)

        transitions = {k: transitions[k].reshape(batch_size, *transitions[k].shape[1:])
                       for k in transitions.keys()}
        assert transitions['u'].shape[0] == batch_size_in_transitions
        return transitions

    return _sample_her_transitions


# ---------------------------------------------------------------- normalizer.py
class Normalizer:
    def __init__(self, size, eps=1e-2, default_clip_range=np.inf):
        self.size = size
        self.eps = eps
        self.default_clip_range = default_clip_range
        self.local_sum = np.zeros(self.size, np.float32)
        self.local_sumsq = np.zeros(self.size, np.float32)
        self.local_count = np.zeros(1, np.float32)
        # The TF variables: sum and sumsq start at 0, count at 1, mean 0, std 1.
        self.sum = np.zeros(self.size, np.float32)
        self.sumsq = np.zeros(self.size, np.float32)
        self.count = np.ones(1, np.float32)
        self.mean = torch.zeros(self.size)
        self.std = torch.ones(self.size)

    def update(self, v):
        v = v.reshape(-1, self.size)
        self.local_sum += v.sum(axis=0)
        self.local_sumsq += (np.square(v)).sum(axis=0)
        self.local_count[0] += v.shape[0]

    def normalize(self, v, clip_range=None):
        if clip_range is None:
            clip_range = self.default_clip_range
        return torch.clamp((v - self.mean) / self.std, -clip_range, clip_range)

    def recompute_stats(self):
        local_count = self.local_count.copy()
        local_sum = self.local_sum.copy()
        local_sumsq = self.local_sumsq.copy()
        self.local_count[...] = 0
        self.local_sum[...] = 0
        self.local_sumsq[...] = 0
        # synchronize(): the MPI average over one process is the identity.
        self.count += local_count
        self.sum += local_sum
        self.sumsq += local_sumsq
        mean = self.sum / self.count
        std = np.sqrt(np.maximum(np.square(np.float32(self.eps)),
                                 self.sumsq / self.count - np.square(self.sum / self.count)))
        self.mean = torch.from_numpy(mean.astype(np.float32))
        self.std = torch.from_numpy(std.astype(np.float32))


# ---------------------------------------------------------------- replay_buffer.py
class ReplayBuffer:
    def __init__(self, buffer_shapes, size_in_transitions, T, sample_transitions):
        self.buffer_shapes = buffer_shapes
        self.size = size_in_transitions // T
        self.T = T
        self.sample_transitions = sample_transitions
        # {key: array(size_in_episodes x T or T+1 x dim_key)}, float64 as np.empty gives
        self.buffers = {key: np.empty([self.size, *shape]) for key, shape in buffer_shapes.items()}
        self.current_size = 0
        self.n_transitions_stored = 0

    def sample(self, batch_size):
        buffers = {}
        assert self.current_size > 0
        for key in self.buffers.keys():
            buffers[key] = self.buffers[key][:self.current_size]
        buffers['o_2'] = buffers['o'][:, 1:, :]
        buffers['ag_2'] = buffers['ag'][:, 1:, :]
        transitions = self.sample_transitions(buffers, batch_size)
        for key in (['r', 'o_2', 'ag_2'] + list(self.buffers.keys())):
            assert key in transitions, "key %s missing from transitions" % key
        return transitions

    def store_episode(self, episode_batch):
        batch_sizes = [len(episode_batch[key]) for key in episode_batch.keys()]
        assert np.all(np.array(batch_sizes) == batch_sizes[0])
        batch_size = batch_sizes[0]
        idxs = self._get_storage_idx(batch_size)
        for key in self.buffers.keys():
            self.buffers[key][idxs] = episode_batch[key]
        self.n_transitions_stored += batch_size * self.T

    def get_current_size(self):
        return self.current_size * self.T

    def _get_storage_idx(self, inc=None):
        inc = inc or 1
        assert inc <= self.size, "Batch committed to replay is too large!"
        # go consecutively until you hit the end, and then go randomly.
        if self.current_size + inc <= self.size:
            idx = np.arange(self.current_size, self.current_size + inc)
        elif self.current_size < self.size:
            overflow = inc - (self.size - self.current_size)
            idx_a = np.arange(self.current_size, self.size)
            idx_b = np.random.randint(0, self.current_size, overflow)
            idx = np.concatenate([idx_a, idx_b])
        else:
            idx = np.random.randint(0, self.size, inc)
        self.current_size = min(self.size, self.current_size + inc)
        if inc == 1:
            idx = idx[0]
        return idx


# ---------------------------------------------------------------- util.py nn, actor_critic.py
def mlp(input_size, layers_sizes):
    """util.nn: dense layers, ReLU between them, none after the last;
    tf.contrib.layers.xavier_initializer (uniform) kernels, zero biases."""
    mods = []
    for i, size in enumerate(layers_sizes):
        lin = nn.Linear(input_size, size)
        nn.init.xavier_uniform_(lin.weight)
        nn.init.zeros_(lin.bias)
        mods.append(lin)
        if i < len(layers_sizes) - 1:
            mods.append(nn.ReLU())
        input_size = size
    return nn.Sequential(*mods)


class ActorCritic(nn.Module):
    """actor_critic.ActorCritic: pi and Q on normalised (o, g); the o/g
    normalisers are shared by the main and target networks (ddpg.py makes them
    once, outside both scopes)."""

    def __init__(self, dimo, dimg, dimu, max_u, o_stats, g_stats, hidden, layers):
        super().__init__()
        self.max_u = max_u
        self.o_stats = o_stats
        self.g_stats = g_stats
        self.pi = mlp(dimo + dimg, [hidden] * layers + [dimu])
        self.Q = mlp(dimo + dimg + dimu, [hidden] * layers + [1])

    def inputs(self, o, g):
        return torch.cat([self.o_stats.normalize(o), self.g_stats.normalize(g)], dim=1)

    def pi_of(self, input_pi):
        return self.max_u * torch.tanh(self.pi(input_pi))

    def Q_of(self, input_pi, u):
        return self.Q(torch.cat([input_pi, u / self.max_u], dim=1))


# ---------------------------------------------------------------- common/mpi_adam.py
class MpiAdam:
    """MpiAdam.update for one process: a = lr sqrt(1-b2^t)/(1-b1^t),
    step = -a m / (sqrt(v) + eps)."""

    def __init__(self, params, beta1=0.9, beta2=0.999, epsilon=1e-08):
        self.params = list(params)
        self.beta1, self.beta2, self.epsilon = beta1, beta2, epsilon
        self.m = [torch.zeros_like(p) for p in self.params]
        self.v = [torch.zeros_like(p) for p in self.params]
        self.t = 0

    @torch.no_grad()
    def update(self, grads, stepsize):
        self.t += 1
        a = stepsize * math.sqrt(1 - self.beta2 ** self.t) / (1 - self.beta1 ** self.t)
        for p, g, m, v in zip(self.params, grads, self.m, self.v):
            m.mul_(self.beta1).add_(g, alpha=1 - self.beta1)
            v.mul_(self.beta2).addcmul_(g, g, value=1 - self.beta2)
            p.addcdiv_(m, v.sqrt().add_(self.epsilon), value=-a)


# ---------------------------------------------------------------- ddpg.py
def transitions_in_episode_batch(episode_batch):
    shape = episode_batch['u'].shape
    return shape[0] * shape[1]


class DDPG:
    def __init__(self, input_dims, buffer_size, hidden, layers, polyak, batch_size,
                 Q_lr, pi_lr, norm_eps, norm_clip, max_u, action_l2, clip_obs, T,
                 rollout_batch_size, relative_goals, clip_pos_returns, clip_return,
                 sample_transitions, gamma):
        assert not relative_goals
        self.polyak, self.batch_size = polyak, batch_size
        self.Q_lr, self.pi_lr = Q_lr, pi_lr
        self.max_u, self.action_l2, self.clip_obs = max_u, action_l2, clip_obs
        self.T, self.gamma = T, gamma
        self.clip_return = np.inf if clip_return is None else clip_return
        self.clip_pos_returns = clip_pos_returns
        self.sample_transitions = sample_transitions
        self.dimo, self.dimg, self.dimu = input_dims['o'], input_dims['g'], input_dims['u']

        # _create_network
        self.o_stats = Normalizer(self.dimo, norm_eps, norm_clip)
        self.g_stats = Normalizer(self.dimg, norm_eps, norm_clip)
        args = (self.dimo, self.dimg, self.dimu, max_u, self.o_stats, self.g_stats, hidden, layers)
        self.main = ActorCritic(*args)
        self.target = ActorCritic(*args)
        self.target.requires_grad_(False)
        self.Q_params = list(self.main.Q.parameters())
        self.pi_params = list(self.main.pi.parameters())
        self.Q_adam = MpiAdam(self.Q_params)
        self.pi_adam = MpiAdam(self.pi_params)
        self.main_vars = self.Q_params + self.pi_params
        self.target_vars = list(self.target.Q.parameters()) + list(self.target.pi.parameters())
        self._init_target_net()

        # Configure the replay buffer: o and ag hold T steps, the rest T-1.
        buffer_shapes = {'o': (self.T, self.dimo), 'u': (self.T - 1, self.dimu),
                         'g': (self.T - 1, self.dimg), 'ag': (self.T, self.dimg)}
        buffer_size = (buffer_size // rollout_batch_size) * rollout_batch_size
        self.buffer = ReplayBuffer(buffer_shapes, buffer_size, self.T, self.sample_transitions)

    def _random_action(self, n):
        return np.random.uniform(low=-self.max_u, high=self.max_u, size=(n, self.dimu))

    def _preprocess_og(self, o, ag, g):
        o = np.clip(o, -self.clip_obs, self.clip_obs)
        g = np.clip(g, -self.clip_obs, self.clip_obs)
        return o, g

    @torch.no_grad()
    def get_actions(self, o, ag, g, noise_eps=0., random_eps=0., use_target_net=False):
        o, g = self._preprocess_og(o, ag, g)
        policy = self.target if use_target_net else self.main
        o_t = torch.as_tensor(o.reshape(-1, self.dimo), dtype=torch.float32)
        g_t = torch.as_tensor(g.reshape(-1, self.dimg), dtype=torch.float32)
        u = policy.pi_of(policy.inputs(o_t, g_t)).numpy().astype(np.float32)
        noise = noise_eps * self.max_u * np.random.randn(*u.shape)  # gaussian noise
        u += noise  # in place: u stays float32, as the TF output does
        u = np.clip(u, -self.max_u, self.max_u)
        u += np.random.binomial(1, random_eps, u.shape[0]).reshape(-1, 1) * (
            self._random_action(u.shape[0]) - u)  # eps-greedy
        if u.shape[0] == 1:
            u = u[0]
        return u.copy()

    def store_episode(self, episode_batch, update_stats=True):
        """episode_batch: array of batch_size x (T or T-1) x dim_key"""
        self.buffer.store_episode(episode_batch)
        if update_stats:
            # add transitions to normalizer
            episode_batch['o_2'] = episode_batch['o'][:, 1:, :]
            episode_batch['ag_2'] = episode_batch['ag'][:, 1:, :]
            num_normalizing_transitions = transitions_in_episode_batch(episode_batch)
            transitions = self.sample_transitions(episode_batch, num_normalizing_transitions)
            o, g, ag = transitions['o'], transitions['g'], transitions['ag']
            transitions['o'], transitions['g'] = self._preprocess_og(o, ag, g)
            self.o_stats.update(transitions['o'])
            self.g_stats.update(transitions['g'])
            self.o_stats.recompute_stats()
            self.g_stats.recompute_stats()

    def sample_batch(self):
        transitions = self.buffer.sample(self.batch_size)
        o, o_2, g = transitions['o'], transitions['o_2'], transitions['g']
        ag, ag_2 = transitions['ag'], transitions['ag_2']
        transitions['o'], transitions['g'] = self._preprocess_og(o, ag, g)
        transitions['o_2'], transitions['g_2'] = self._preprocess_og(o_2, ag_2, g)
        return {k: torch.as_tensor(transitions[k], dtype=torch.float32)
                for k in ('o', 'g', 'u', 'o_2', 'g_2', 'r')}

    def train(self):
        b = self.sample_batch()
        r = b['r'].reshape(-1, 1)
        with torch.no_grad():
            tin = self.target.inputs(b['o_2'], b['g_2'])
            target_Q_pi = self.target.Q_of(tin, self.target.pi_of(tin))
            clip_hi = 0. if self.clip_pos_returns else np.inf
            target = torch.clamp(r + self.gamma * target_Q_pi, -self.clip_return, clip_hi)
        inp = self.main.inputs(b['o'], b['g'])
        Q = self.main.Q_of(inp, b['u'])
        Q_loss = torch.mean(torch.square(target - Q))
        pi = self.main.pi_of(inp)
        Q_pi = self.main.Q_of(inp, pi)
        pi_loss = -torch.mean(Q_pi) + self.action_l2 * torch.mean(torch.square(pi / self.max_u))
        # _grads: both gradients at the same parameters, then _update: both steps.
        Q_grad = torch.autograd.grad(Q_loss, self.Q_params)
        pi_grad = torch.autograd.grad(pi_loss, self.pi_params)
        self.Q_adam.update(Q_grad, self.Q_lr)
        self.pi_adam.update(pi_grad, self.pi_lr)
        return Q_loss.item(), Q_pi.mean().item()

    @torch.no_grad()
    def _init_target_net(self):
        for t, m in zip(self.target_vars, self.main_vars):
            t.copy_(m)

    @torch.no_grad()
    def update_target_net(self):
        for t, m in zip(self.target_vars, self.main_vars):
            t.mul_(self.polyak).add_(m, alpha=1. - self.polyak)


# ---------------------------------------------------------------- common/vec_env/dummy_vec_env.py
class DummyVecEnv:
    """The envs stepped one after another in lockstep; an env that reports
    done is reset at once (its returned obs is then the reset's). Env i is
    seeded with seed + i (cmd_util.make_env); actions are clipped to the
    action space (ClipActionsWrapper)."""

    def __init__(self, env_id, n, seed):
        self.envs = [gym.make(env_id) for _ in range(n)]
        self.num_envs = n
        self._seeds = [seed + i for i in range(n)]
        space = self.envs[0].action_space
        self.low, self.high = space.low, space.high

    def _stack(self, obs_list):
        return {k: np.stack([o[k] for o in obs_list]) for k in obs_list[0]}

    def reset(self):
        obs = []
        for i, env in enumerate(self.envs):
            if self._seeds is not None:
                o, _ = env.reset(seed=self._seeds[i])
            else:
                o, _ = env.reset()
            obs.append(o)
        self._seeds = None
        return self._stack(obs)

    def step(self, actions):
        obs, rews, dones, infos = [], [], [], []
        for env, a in zip(self.envs, actions):
            o, r, term, trunc, info = env.step(np.clip(a, self.low, self.high))
            done = term or trunc
            if done:
                o, _ = env.reset()
            obs.append(o)
            rews.append(r)
            dones.append(done)
            infos.append(info)
        return self._stack(obs), np.array(rews), np.array(dones), infos


# ---------------------------------------------------------------- rollout.py
class RolloutWorker:
    def __init__(self, venv, policy, dims, T, rollout_batch_size=1, exploit=False,
                 use_target_net=False, noise_eps=0, random_eps=0, history_len=100):
        self.venv, self.policy, self.dims, self.T = venv, policy, dims, T
        self.rollout_batch_size = rollout_batch_size
        self.exploit, self.use_target_net = exploit, use_target_net
        self.noise_eps, self.random_eps = noise_eps, random_eps
        self.success_history = deque(maxlen=history_len)
        self.episode_successes = []  # per episode, for --test-episodes
        self.n_episodes = 0
        self.env_steps = 0
        self.reset_all_rollouts()
        self.clear_history()

    def reset_all_rollouts(self):
        self.obs_dict = self.venv.reset()
        self.initial_o = self.obs_dict['observation']
        self.initial_ag = self.obs_dict['achieved_goal']
        self.g = self.obs_dict['desired_goal']

    def generate_rollouts(self):
        self.reset_all_rollouts()
        o = np.empty((self.rollout_batch_size, self.dims['o']), np.float32)
        ag = np.empty((self.rollout_batch_size, self.dims['g']), np.float32)
        o[:] = self.initial_o
        ag[:] = self.initial_ag

        obs, achieved_goals, acts, goals, successes = [], [], [], [], []
        for t in range(self.T):
            u = self.policy.get_actions(
                o, ag, self.g,
                noise_eps=self.noise_eps if not self.exploit else 0.,
                random_eps=self.random_eps if not self.exploit else 0.,
                use_target_net=self.use_target_net)
            if u.ndim == 1:
                u = u.reshape(1, -1)

            obs_dict_new, _, done, info = self.venv.step(u)
            self.env_steps += self.rollout_batch_size
            o_new = obs_dict_new['observation']
            ag_new = obs_dict_new['achieved_goal']
            success = np.array([i.get('is_success', 0.0) for i in info])

            if any(done):
                # the obs of a done env is already a reset's: the step is not stored
                break

            if np.isnan(o_new).any():
                print('NaN caught during rollout generation. Trying again...', file=sys.stderr)
                self.reset_all_rollouts()
                return self.generate_rollouts()

            obs.append(o.copy())
            achieved_goals.append(ag.copy())
            successes.append(success.copy())
            acts.append(u.copy())
            goals.append(self.g.copy())
            o[...] = o_new
            ag[...] = ag_new
        obs.append(o.copy())
        achieved_goals.append(ag.copy())

        episode = dict(o=obs, u=acts, g=goals, ag=achieved_goals)

        successful = np.array(successes)[-1, :]
        assert successful.shape == (self.rollout_batch_size,)
        self.success_history.append(np.mean(successful))
        self.episode_successes.extend(successful.tolist())
        self.n_episodes += self.rollout_batch_size

        # convert_episode_to_batch_major
        return {key: np.array(val).copy().swapaxes(0, 1) for key, val in episode.items()}

    def clear_history(self):
        self.success_history.clear()
        self.episode_successes = []

    def current_success_rate(self):
        return float(np.mean(self.success_history))


# ---------------------------------------------------------------- checkpoint (not in baselines)
# The arguments that shape a run: a checkpoint made under other values is
# refused. The budget (--epochs, --total-env-steps) may grow on resume.
# --threads too: torch's sums may round differently on another thread count.
RUN_KEYS = ('env', 'seed', 'cycles', 'rollouts_per_cycle', 'batches', 'test_episodes',
            'threads')


def normalizer_state(n):
    return {k: getattr(n, k) for k in ('local_sum', 'local_sumsq', 'local_count', 'sum',
                                       'sumsq', 'count', 'mean', 'std')}


def adam_state(a):
    return {'m': a.m, 'v': a.v, 't': a.t}


def load_adam(a, st):
    with torch.no_grad():
        for dst, src in zip(a.m + a.v, st['m'] + st['v']):
            dst.copy_(src)
    a.t = st['t']


def save_checkpoint(path, args, policy, venv, rollout_worker, evaluator, progress):
    """Everything the next epoch depends on: networks, Adam moments, normaliser
    sums, the stored episodes and every random stream (numpy's global one,
    torch's, each env's), so a resumed run takes the steps an uninterrupted one
    would have taken. Every epoch starts by resetting the envs, and Fetch's
    reset clears MuJoCo's data (mj_resetData), so no simulator state is kept.
    Written beside the target and renamed over it."""
    buf = policy.buffer
    state = {
        'run': {k: getattr(args, k) for k in RUN_KEYS},
        'progress': progress,
        'main': policy.main.state_dict(),
        'target': policy.target.state_dict(),
        'Q_adam': adam_state(policy.Q_adam),
        'pi_adam': adam_state(policy.pi_adam),
        'o_stats': normalizer_state(policy.o_stats),
        'g_stats': normalizer_state(policy.g_stats),
        'buffer': {'current_size': buf.current_size,
                   'n_transitions_stored': buf.n_transitions_stored,
                   'buffers': {k: v[:buf.current_size] for k, v in buf.buffers.items()}},
        'workers': [{'env_steps': w.env_steps, 'n_episodes': w.n_episodes}
                    for w in (rollout_worker, evaluator)],
        'np_random': np.random.get_state(),
        'torch_random': torch.get_rng_state(),
        'envs': [e.unwrapped.np_random.bit_generator.state for e in venv.envs],
        'venv_seeds': venv._seeds,
    }
    part = path + '.part'
    with open(part, 'wb') as f:
        pickle.dump(state, f, protocol=pickle.HIGHEST_PROTOCOL)
    os.replace(part, path)


def load_checkpoint(path, args, policy, venv, rollout_worker, evaluator):
    with open(path, 'rb') as f:
        state = pickle.load(f)
    for k in RUN_KEYS:
        if state['run'][k] != getattr(args, k):
            sys.exit(f"her_fetch: {path} was made with --{k.replace('_', '-')} "
                     f"{state['run'][k]}, not {getattr(args, k)}: refusing to resume")
    policy.main.load_state_dict(state['main'])
    policy.target.load_state_dict(state['target'])
    load_adam(policy.Q_adam, state['Q_adam'])
    load_adam(policy.pi_adam, state['pi_adam'])
    for n, st in ((policy.o_stats, state['o_stats']), (policy.g_stats, state['g_stats'])):
        for k, v in st.items():
            setattr(n, k, v)
    buf, st = policy.buffer, state['buffer']
    buf.current_size, buf.n_transitions_stored = st['current_size'], st['n_transitions_stored']
    for k, v in st['buffers'].items():
        buf.buffers[k][:buf.current_size] = v
    for w, st in zip((rollout_worker, evaluator), state['workers']):
        w.env_steps, w.n_episodes = st['env_steps'], st['n_episodes']
    np.random.set_state(state['np_random'])
    torch.set_rng_state(state['torch_random'])
    for e, st in zip(venv.envs, state['envs']):
        e.unwrapped.np_random.bit_generator.state = st
    venv._seeds = state['venv_seeds']
    return state['progress']


def epoch_of(line):
    try:
        return json.loads(line)['epoch']
    except (ValueError, KeyError, TypeError):
        return None  # cut short by a kill mid-write


def keep_epochs_up_to(out, epoch):
    """Keeps the lines of the epochs the checkpoint holds (none for a run that
    starts afresh): those after it, and a line cut short, are dropped, and the
    resumed run writes them again. Rewritten beside and renamed over."""
    if not os.path.exists(out):
        return
    with open(out) as f:
        lines = [line for line in f if (epoch_of(line) or epoch + 1) <= epoch]
    with open(out + '.part', 'w') as f:
        f.writelines(lines)
    os.replace(out + '.part', out)


def wilson(successes, n, z=1.96):
    """95 % Wilson interval of a success share, as `hindsight evaluate` gives it."""
    if n == 0:
        return [0.0, 1.0]
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return [max(0.0, centre - half), min(1.0, centre + half)]


def share(successes, n):
    return {'episodes': n, 'successes': successes, 'success': successes / n if n else 0.0,
            'interval_95': wilson(successes, n)}


EVALUATE_SEED_BASE = 1_000_000  # far from the training envs' seed + i


def evaluate(env_id, policy, episodes, seed):
    """The checkpoint's policy, deterministic, on `episodes` fresh episodes
    (env reset seeds EVALUATE_SEED_BASE + seed * episodes + i), success at the
    episode's last step; also split by the goal's distance from the object at
    reset in the table plane, 10 cm bins, and, where some goals lie on the
    table and some in the air (PickAndPlace), by that: as `hindsight
    evaluate` splits ours."""
    env = gym.make(env_id)
    bins = {}
    sides = [[0, 0], [0, 0]]  # (episodes, successes): goal on the table, in the air
    total = 0
    for i in range(episodes):
        obs, _ = env.reset(seed=EVALUATE_SEED_BASE + seed * episodes + i)
        d = float(np.linalg.norm(obs['achieved_goal'][:2] - obs['desired_goal'][:2]))
        # Above the object as it rests at reset, as our goal_in_the_air.
        side = sides[int(obs['desired_goal'][2] > obs['achieved_goal'][2] + 0.001)]
        info = {}
        done = False
        while not done:
            u = policy.get_actions(obs['observation'], obs['achieved_goal'], obs['desired_goal'])
            obs, _, term, trunc, info = env.step(np.clip(u, env.action_space.low, env.action_space.high))
            done = term or trunc
        ok = int(info.get('is_success', 0.0) > 0.5)
        total += ok
        side[0] += 1
        side[1] += ok
        b = int(d * 100 / 10)  # as hindsight evaluate bins: floor(cm / 10)
        n, k = bins.get(b, (0, 0))
        bins[b] = (n + 1, k + ok)
    split = {}
    if sides[0][0] and sides[1][0]:
        split = {'goal_on_the_table': share(sides[0][1], sides[0][0]),
                 'goal_in_the_air': share(sides[1][1], sides[1][0])}
    return {
        'env': env_id,
        'run_seed': seed,
        'all': share(total, episodes),
        **split,
        'by_goal_distance': [dict(from_m=round(b * 0.1, 1), to_m=round((b + 1) * 0.1, 1), **share(k, n))
                             for b, (n, k) in sorted(bins.items())],
    }


# ---------------------------------------------------------------- her.py train, config.py
def main():
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('--env', default='FetchPush-v4')
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--epochs', type=int, default=None, help='stop after this many epochs')
    p.add_argument('--total-env-steps', type=int, default=None,
                   help='stop once this many training env steps are taken (checked after each cycle)')
    p.add_argument('--cycles', type=int, default=DEFAULT_PARAMS['n_cycles'], help='cycles per epoch')
    p.add_argument('--rollouts-per-cycle', type=int, default=DEFAULT_PARAMS['rollout_batch_size'],
                   help='rollout_batch_size: envs stepped in lockstep, one episode each per cycle')
    p.add_argument('--batches', type=int, default=DEFAULT_PARAMS['n_batches'], help='updates per cycle')
    p.add_argument('--test-episodes', type=int, default=50, help='deterministic test episodes per epoch')
    p.add_argument('--threads', type=int, default=2, help='torch.set_num_threads')
    p.add_argument('--out', default=None, help='append one JSON line per epoch here')
    p.add_argument('--checkpoint', default=None,
                   help='save the whole run state here after every epoch; if the file exists, '
                        'resume from it (the same run arguments are required)')
    p.add_argument('--evaluate', type=int, default=None, metavar='N',
                   help='train nothing: score the --checkpoint\'s policy on N fresh test episodes, '
                        'split by goal distance, as JSON on stdout (the run arguments are required)')
    args = p.parse_args()
    if args.evaluate is not None and args.evaluate < 1:
        p.error('--evaluate needs at least 1 episode')
    if args.evaluate is not None and not (args.checkpoint and os.path.exists(args.checkpoint)):
        p.error('--evaluate needs an existing --checkpoint')
    if args.epochs is None and args.total_env_steps is None:
        p.error('give --epochs or --total-env-steps (or both)')

    torch.set_num_threads(args.threads)
    # set_global_seeds
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)

    params = dict(DEFAULT_PARAMS)
    params['rollout_batch_size'] = args.rollouts_per_cycle
    params['n_cycles'] = args.cycles
    params['n_batches'] = args.batches

    # prepare_params: T from the env's time limit, gamma = 1 - 1/T
    tmp_env = gym.make(args.env)  # cached_make_env: dims and reward_fun
    T = tmp_env.spec.max_episode_steps
    gamma = 1. - 1. / T
    tmp_env.reset(seed=args.seed)
    reward_env = tmp_env.unwrapped

    def reward_fun(ag_2, g, info):  # vectorized
        return reward_env.compute_reward(ag_2, g, info)  # (achieved_goal, goal, info)

    # configure_dims
    obs, _, _, _, _ = tmp_env.step(tmp_env.action_space.sample())
    dims = {'o': obs['observation'].shape[0], 'u': tmp_env.action_space.shape[0],
            'g': obs['desired_goal'].shape[0]}

    # configure_her, configure_ddpg
    sample_her_transitions = make_sample_her_transitions(
        params['replay_strategy'], params['replay_k'], reward_fun)
    policy = DDPG(input_dims=dims, buffer_size=params['buffer_size'], hidden=params['hidden'],
                  layers=params['layers'], polyak=params['polyak'], batch_size=params['batch_size'],
                  Q_lr=params['Q_lr'], pi_lr=params['pi_lr'], norm_eps=params['norm_eps'],
                  norm_clip=params['norm_clip'], max_u=params['max_u'],
                  action_l2=params['action_l2'], clip_obs=params['clip_obs'], T=T,
                  rollout_batch_size=params['rollout_batch_size'],
                  relative_goals=params['relative_goals'], clip_pos_returns=True,
                  clip_return=1. / (1. - gamma), sample_transitions=sample_her_transitions,
                  gamma=gamma)

    # her.learn: one vec env serves the training rollouts and the evaluator
    venv = DummyVecEnv(args.env, params['rollout_batch_size'], args.seed)
    common = dict(T=T, rollout_batch_size=params['rollout_batch_size'],
                  noise_eps=params['noise_eps'], random_eps=params['random_eps'])
    rollout_worker = RolloutWorker(venv, policy, dims, exploit=False, use_target_net=False, **common)
    evaluator = RolloutWorker(venv, policy, dims, exploit=True,
                              use_target_net=params['test_with_polyak'], **common)
    n_test_rollouts = -(-args.test_episodes // params['rollout_batch_size'])

    log = sys.stderr if args.evaluate is not None else sys.stdout  # stdout: the report
    print(f"her_fetch: {args.env} T={T} gamma={gamma:.4f} dims={dims} seed={args.seed} "
          f"cycles={args.cycles} rollouts/cycle={params['rollout_batch_size']} "
          f"batches={args.batches} test_episodes={args.test_episodes} threads={args.threads} "
          f"torch {torch.__version__}", flush=True, file=log)
    for path in (args.out, args.checkpoint):
        if path:
            os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)

    progress = {'updates': 0, 'epoch': 0, 'wall_s': 0.0,
                't_train': 0.0, 't_roll': 0.0, 't_upd': 0.0}
    if args.checkpoint and os.path.exists(args.checkpoint):
        progress = load_checkpoint(args.checkpoint, args, policy, venv, rollout_worker, evaluator)
        print(f"her_fetch: resumed from {args.checkpoint} after epoch {progress['epoch']} "
              f"({rollout_worker.env_steps} env steps)", flush=True, file=log)
    if args.evaluate is not None:
        report = evaluate(args.env, policy, args.evaluate, args.seed)
        report['after_env_steps'] = rollout_worker.env_steps
        json.dump(report, sys.stdout, indent=1)
        sys.stdout.write('\n')
        return
    if args.checkpoint and args.out:
        # The curve holds what the checkpoint holds: nothing for a fresh start.
        keep_epochs_up_to(args.out, progress['epoch'])
    updates, epoch = progress['updates'], progress['epoch']
    done = ((args.epochs is not None and epoch >= args.epochs) or
            (args.total_env_steps is not None and rollout_worker.env_steps >= args.total_env_steps))
    t_train, t_roll, t_upd = progress['t_train'], progress['t_roll'], progress['t_upd']
    # wall_s counts the epochs that finished, across resumes.
    start = time.perf_counter() - progress['wall_s']
    while not done:
        # train
        rollout_worker.clear_history()
        t0 = time.perf_counter()
        for _ in range(params['n_cycles']):
            t1 = time.perf_counter()
            episode = rollout_worker.generate_rollouts()
            t2 = time.perf_counter()
            policy.store_episode(episode)
            t3 = time.perf_counter()
            for _ in range(params['n_batches']):
                policy.train()
                updates += 1
            policy.update_target_net()
            t_roll += t2 - t1
            t_upd += time.perf_counter() - t3
            if args.total_env_steps is not None and rollout_worker.env_steps >= args.total_env_steps:
                done = True
                break
        t_train += time.perf_counter() - t0
        epoch += 1
        if args.epochs is not None and epoch >= args.epochs:
            done = True

        # test
        evaluator.clear_history()
        for _ in range(n_test_rollouts):
            evaluator.generate_rollouts()
        test_success = float(np.mean(evaluator.episode_successes[:args.test_episodes]))

        line = {
            'epoch': epoch,
            'env_steps': rollout_worker.env_steps,
            'updates': updates,
            'wall_s': round(time.perf_counter() - start, 3),
            'test_success': test_success,
            'train_success': rollout_worker.current_success_rate(),
        }
        print(json.dumps(line), flush=True)
        if args.out:
            with open(args.out, 'a') as f:
                f.write(json.dumps(line) + '\n')
        if args.checkpoint:
            t_save = time.perf_counter()
            progress = {'updates': updates, 'epoch': epoch, 'wall_s': line['wall_s'],
                        't_train': t_train, 't_roll': t_roll, 't_upd': t_upd}
            save_checkpoint(args.checkpoint, args, policy, venv, rollout_worker, evaluator, progress)
            # wall_s is the algorithm's time: writing the checkpoint is left out.
            start += time.perf_counter() - t_save

    print(f"her_fetch: done, {rollout_worker.env_steps} env steps, {updates} updates, "
          f"{time.perf_counter() - start:.1f} s ({t_train:.1f} s in training cycles: "
          f"{t_roll:.1f} s rollouts = {rollout_worker.env_steps / max(t_roll, 1e-9):.0f} env steps/s "
          f"with the policy, {t_upd:.1f} s updates = {updates / max(t_upd, 1e-9):.1f} updates/s)",
          flush=True)


if __name__ == '__main__':
    main()
