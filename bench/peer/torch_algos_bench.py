"""PyTorch CPU updates/s of DDPG, TD3 and SAC as hindsight's learner does them
(`learner --bench`): batch 256, 3 x 256 actor and critics, Adam, clipped
targets, a Polyak step of the targets once per 40 updates; TD3 with twin
critics, target smoothing and its actor every second update; SAC with twin
critics, a squashed Gaussian actor and a learned temperature.

    .venv-peer/bin/python bench/peer/torch_algos_bench.py ALGO THREADS [SECONDS]

ALGO is ddpg, td3 or sac; THREADS is torch's thread count.
"""
import copy
import math
import sys
import time

import torch
import torch.nn as nn

algo, threads = sys.argv[1], int(sys.argv[2])
seconds = float(sys.argv[3]) if len(sys.argv) > 3 else 10.0
torch.set_num_threads(threads)
torch.manual_seed(0)
O, G, A, H, B = 25, 3, 4, 256, 256
GAMMA, POLYAK, LR, EVERY = 0.98, 0.95, 1e-3, 40


def mlp(i, o):
    return nn.Sequential(nn.Linear(i, H), nn.ReLU(), nn.Linear(H, H), nn.ReLU(),
                         nn.Linear(H, H), nn.ReLU(), nn.Linear(H, o))


def adam(m):
    return torch.optim.Adam(m.parameters(), LR)


def polyak(net, target):
    with torch.no_grad():
        for p, tp in zip(net.parameters(), target.parameters()):
            tp.mul_(POLYAK).add_((1 - POLYAK) * p)


def clip(y):
    return y.clamp(-1 / (1 - GAMMA), 0)


o = torch.randn(B, O + G)
a = torch.rand(B, A) * 2 - 1
r = -(torch.rand(B, 1) > 0.5).float()
o2 = torch.randn(B, O + G)
q_of = lambda net, x, u: net(torch.cat([x, u], 1))

actor = mlp(O + G, 2 * A if algo == 'sac' else A)
critics = [mlp(O + G + A, 1) for _ in range(1 if algo == 'ddpg' else 2)]
targets = [copy.deepcopy(c) for c in critics]
actor_target = copy.deepcopy(actor)
opt_actor, opt_critics = adam(actor), [adam(c) for c in critics]
log_alpha = torch.zeros(1, requires_grad=True)
opt_alpha = torch.optim.Adam([log_alpha], LR)
n_updates = 0


def squashed(out):
    mean, log_std = out[:, :A], out[:, A:].clamp(-20, 2)
    eps = torch.randn_like(mean)
    u = mean + log_std.exp() * eps
    logp = (-0.5 * eps ** 2 - log_std - 0.5 * math.log(2 * math.pi)
            - 2 * (math.log(2) - u - nn.functional.softplus(-2 * u))).sum(1, keepdim=True)
    return torch.tanh(u), logp


def step(opt, loss):
    opt.zero_grad()
    loss.backward()
    opt.step()


def update():
    global n_updates
    n_updates += 1
    with torch.no_grad():
        if algo == 'ddpg':
            y = clip(r + GAMMA * q_of(targets[0], o2, torch.tanh(actor_target(o2))))
        elif algo == 'td3':
            noise = (0.2 * torch.randn(B, A)).clamp(-0.5, 0.5)
            a2 = (torch.tanh(actor_target(o2)) + noise).clamp(-1, 1)
            y = clip(r + GAMMA * torch.min(q_of(targets[0], o2, a2), q_of(targets[1], o2, a2)))
        else:
            a2, logp2 = squashed(actor(o2))
            q2 = torch.min(q_of(targets[0], o2, a2), q_of(targets[1], o2, a2))
            y = clip(r + GAMMA * (q2 - log_alpha.exp() * logp2))
    for c, opt in zip(critics, opt_critics):
        step(opt, ((q_of(c, o, a) - y) ** 2).mean())
    if algo == 'sac':
        pi, logp = squashed(actor(o))
        q = torch.min(q_of(critics[0], o, pi), q_of(critics[1], o, pi))
        step(opt_actor, (log_alpha.exp().detach() * logp - q).mean())
        step(opt_alpha, -(log_alpha * (logp.detach() - A)).mean())
    elif algo == 'ddpg' or n_updates % 2 == 0:
        pi = torch.tanh(actor(o))
        step(opt_actor, -q_of(critics[0], o, pi).mean() + (pi ** 2).mean())
    if n_updates % EVERY == 0:
        for c, t in zip(critics, targets):
            polyak(c, t)
        polyak(actor, actor_target)


for _ in range(50):
    update()
n, t = 0, time.perf_counter()
while time.perf_counter() - t < seconds:
    update()
    n += 1
print(f"torch {torch.__version__} threads={threads} {algo} updates/s = {n / (time.perf_counter() - t):.1f}")
