"""The DEX code's gradient iterations written in PyTorch (CPU), for a side-by-side ratio with
`acssil bench update`. Not part of the tests; run through bench/compare.sh.

One iteration per variant, as `dex/agents/*.py` (0307c64) does it, batch 128, 4-layer
256-wide MLPs. Every batch comes as the DEX code's `get_samples` makes it, since `acssil
bench update` times its own sampling too: HER (`future`, k = 4; `her_seq` for DEX's demo
batch) from float64 numpy episode buffers (2,000 random episodes of 50 steps for the replay,
100 for the demos), the sparse reward recomputed, clip, normalise, to float32 tensors.
  ddpg    critic MSE to clamp(r + γQ'(s', π'(s')), -100, 0); actor -mean Q + mean π²; Polyak.
  ddpgbc  ddpg on a replay batch, then a critic and an actor step on a demo batch whose actor
          loss adds 5·D(π(s), a_E) under the Q-filter (target critic); Polyak.
  col     ddpgbc without the Q-filter (its online phase).
  dex     ddpg plus softmin k = 5 action propagation over a 128-sample demo batch in the
          critic target (clamp -500) and the actor loss.
  awac    twin critics to r + γ min Q'(s', a'~π) (no entropy), the advantage-weighted actor
          with the batch sum; Polyak on the critics (its online phase).
  amp     a SAC iteration (twin critics with entropy, actor, temperature) plus half a
          discriminator step (20 LSGAN + gradient-penalty steps per 40 iterations).
"""
import json
import math
import sys
import time

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

torch.set_num_threads(int(sys.argv[1]) if len(sys.argv) > 1 else 1)
torch.manual_seed(0)
O, G, A, H, B = 19, 3, 5, 256, 128
S = O + G
W = 5.0


def mlp(i, o):
    return nn.Sequential(nn.Linear(i, H), nn.ReLU(), nn.Linear(H, H), nn.ReLU(), nn.Linear(H, H), nn.ReLU(), nn.Linear(H, o))


def adam(*nets, lr=1e-3):
    return torch.optim.Adam([p for n in nets for p in n.parameters()], lr=lr)


def polyak(net, tgt):
    with torch.no_grad():
        for p, tp in zip(net.parameters(), tgt.parameters()):
            tp.mul_(0.995).add_(0.005 * p)


class Buffer:
    """HerReplayBuffer + HERSampler(Seq) + BaseAgent.get_samples, on random episodes."""

    T = 50

    def __init__(self, episodes, rng):
        self.obs = rng.standard_normal((episodes, self.T + 1, O))
        self.ag = rng.standard_normal((episodes, self.T + 1, G)) * 0.01
        self.g = rng.standard_normal((episodes, self.T, G)) * 0.01
        self.actions = rng.uniform(-1, 1, (episodes, self.T, A))
        self.mean = [np.zeros(O), np.zeros(G)]
        self.std = [np.ones(O), np.ones(G)]

    def sample(self, seq=False):
        T = self.T
        ep = np.random.randint(0, self.obs.shape[0], B)
        t = np.random.randint(T - 1 if seq else T, size=B)
        obs, obs_next, ag_next = self.obs[ep, t].copy(), self.obs[ep, t + 1].copy(), self.ag[ep, t + 1].copy()
        g, act = self.g[ep, t].copy(), self.actions[ep, t].copy()
        her = np.where(np.random.uniform(size=B) < 0.8)
        future_t = (t + 1 + (np.random.uniform(size=B) * (T - t)).astype(int))[her]
        g[her] = self.ag[ep[her], future_t]
        # SurRoL's compute_reward: success (distance below the threshold) - 1.
        r = ((np.linalg.norm(ag_next - g, axis=-1) < 0.005).astype(np.float32) - 1.0)[:, None]

        def inputs(o):
            o, gg = np.clip(o, -200, 200), np.clip(g, -200, 200)
            on = np.clip((o - self.mean[0]) / self.std[0], -5, 5)
            gn = np.clip((gg - self.mean[1]) / self.std[1], -5, 5)
            return torch.tensor(np.concatenate([on, gn], axis=1), dtype=torch.float32)

        out = [inputs(obs), torch.tensor(act, dtype=torch.float32), torch.tensor(r, dtype=torch.float32), inputs(obs_next)]
        if seq:
            out.append(torch.tensor(self.actions[ep, t + 1].copy(), dtype=torch.float32))
        return out


np.random.seed(0)
REPLAY, DEMOS = Buffer(2000, np.random.default_rng(1)), Buffer(100, np.random.default_rng(2))


def transitions():
    return REPLAY.sample()


def demo_transitions(seq=False):
    return DEMOS.sample(seq)


def dist(a1, a2):
    return ((a1 - a2) ** 2).sum(1, keepdim=True) / A


def knn_actions(query, demo_s, demo_a, k=5):
    top, idx = torch.cdist(query, demo_s).topk(k, largest=False)
    w = torch.softmax(-top, dim=1)
    return (w.unsqueeze(-1) * demo_a[idx]).sum(1)


class Ddpg:
    def __init__(self):
        self.actor, self.critic = mlp(S, A), mlp(S + A, 1)
        self.actor_t, self.critic_t = mlp(S, A), mlp(S + A, 1)
        self.actor_t.load_state_dict(self.actor.state_dict())
        self.critic_t.load_state_dict(self.critic.state_dict())
        self.opt_a, self.opt_c = adam(self.actor), adam(self.critic)

    def pi(self, s, target=False):
        return torch.tanh((self.actor_t if target else self.actor)(s))

    def q(self, s, a, target=False):
        return (self.critic_t if target else self.critic)(torch.cat([s, a], 1))

    def critic_step(self, s, a, r, s2, penalty=None, low=-100.0):
        with torch.no_grad():
            a2 = self.pi(s2, True)
            y = r + 0.99 * self.q(s2, a2, True)
            if penalty is not None:
                y = y - W * dist(a2, penalty)
            y = y.clamp(low, 0.0)
        loss = F.mse_loss(self.q(s, a), y)
        self.opt_c.zero_grad()
        loss.backward()
        self.opt_c.step()

    def actor_step(self, s, label=None, q_filter=False):
        pi = self.pi(s)
        aux = 0.0
        if label is not None:
            aux = dist(pi, label)
            if q_filter:
                with torch.no_grad():
                    aux = aux * (self.q(s, label, True) >= self.q(s, pi, True)).float()
        loss = -(self.q(s, pi) - W * aux).mean() + (pi ** 2).mean()
        self.opt_a.zero_grad()
        loss.backward()
        self.opt_a.step()

    def targets(self):
        polyak(self.actor, self.actor_t)
        polyak(self.critic, self.critic_t)


def replay_steps(agent):
    s, a, r, s2 = transitions()
    agent.critic_step(s, a, r, s2)
    agent.actor_step(s)


def ddpg_iteration(agent):
    replay_steps(agent)
    agent.targets()


def bc_iteration(agent, q_filter):
    replay_steps(agent)
    s, a, r, s2 = demo_transitions()
    agent.critic_step(s, a, r, s2)
    agent.actor_step(s, label=a, q_filter=q_filter)
    agent.targets()


def dex_iteration(agent):
    s, a, r, s2 = transitions()
    ds, da, _, ds2, da2 = demo_transitions(seq=True)
    agent.critic_step(s, a, r, s2, penalty=knn_actions(s2, ds2, da2), low=-500.0)
    with torch.no_grad():
        label = knn_actions(s, ds, da)
    agent.actor_step(s, label=label)
    agent.targets()


def squashed(actor, s):
    mu, log_std = actor(s).chunk(2, dim=-1)
    log_std = -4.0 + 3.0 * (torch.tanh(log_std) + 1)
    return torch.distributions.TransformedDistribution(
        torch.distributions.Normal(mu, log_std.exp()), [torch.distributions.transforms.TanhTransform(cache_size=1)])


class Sac:
    def __init__(self):
        self.actor = mlp(S, 2 * A)
        self.q1, self.q2 = mlp(S + A, 1), mlp(S + A, 1)
        self.q1_t, self.q2_t = mlp(S + A, 1), mlp(S + A, 1)
        self.q1_t.load_state_dict(self.q1.state_dict())
        self.q2_t.load_state_dict(self.q2.state_dict())
        self.log_alpha = torch.tensor(math.log(0.1), requires_grad=True)
        self.opt_a, self.opt_c = adam(self.actor, lr=1e-4), adam(self.q1, self.q2, lr=1e-4)
        self.opt_t = torch.optim.Adam([self.log_alpha], lr=1e-4)
        self.disc = nn.Sequential(nn.Linear(S, H), nn.Tanh(), nn.Linear(H, H), nn.Tanh(), nn.Linear(H, 1))
        self.opt_d = adam(self.disc, lr=1e-4)

    def q(self, s, a, target=False):
        sa = torch.cat([s, a], 1)
        return (self.q1_t(sa), self.q2_t(sa)) if target else (self.q1(sa), self.q2(sa))

    def critic_step(self, s, a, r, s2, entropy):
        with torch.no_grad():
            d = squashed(self.actor, s2)
            a2 = d.rsample()
            v = torch.min(*self.q(s2, a2, True))
            if entropy:
                v = v - self.log_alpha.exp() * d.log_prob(a2).sum(-1, keepdim=True)
            y = r + 0.99 * v
        q1, q2 = self.q(s, a)
        loss = F.mse_loss(q1, y) + F.mse_loss(q2, y)
        self.opt_c.zero_grad()
        loss.backward()
        self.opt_c.step()

    def actor_and_alpha_step(self, s):
        d = squashed(self.actor, s)
        a = d.rsample()
        log_prob = d.log_prob(a).sum(-1, keepdim=True)
        loss = (self.log_alpha.exp().detach() * log_prob - torch.min(*self.q(s, a))).mean() + (a ** 2).mean()
        self.opt_a.zero_grad()
        loss.backward()
        self.opt_a.step()
        alpha_loss = (self.log_alpha.exp() * (-log_prob - (-A)).detach()).mean()
        self.opt_t.zero_grad()
        alpha_loss.backward()
        self.opt_t.step()

    def awac_actor_step(self, s, a):
        d = squashed(self.actor, s)
        log_prob = d.log_prob(a.clamp(-0.999999, 0.999999)).sum(-1, keepdim=True).clamp(-30, 30)
        with torch.no_grad():
            adv = (torch.min(*self.q(s, a)) - torch.min(*self.q(s, d.sample()))).view(-1)
            weights = F.softmax(adv, dim=0).view(-1, 1) * B
        loss = -(log_prob * weights).sum() + (a ** 2).mean()
        if not math.isnan(loss.item()):
            self.opt_a.zero_grad()
            loss.backward()
            self.opt_a.step()

    def disc_step(self):
        expert, policy = demo_transitions()[0], transitions()[0]
        gan = (self.disc(expert) - 1).pow(2).mean() + (self.disc(policy) + 1).pow(2).mean()
        alpha = torch.rand(B, 1).expand_as(expert)
        mix = (alpha * expert + (1 - alpha) * policy).requires_grad_(True)
        out = self.disc(mix)
        grad = torch.autograd.grad(out, mix, torch.ones_like(out), create_graph=True, retain_graph=True, only_inputs=True)[0]
        loss = gan + 10.0 * (grad.norm(2, dim=1) - 1).pow(2).mean()
        self.opt_d.zero_grad()
        loss.backward()
        self.opt_d.step()

    def targets(self):
        polyak(self.q1, self.q1_t)
        polyak(self.q2, self.q2_t)


def awac_iteration(agent):
    s, a, r, s2 = transitions()
    agent.critic_step(s, a, r, s2, entropy=False)
    agent.awac_actor_step(s, a)
    agent.targets()


def amp_iteration(agent, count=[0]):
    # 20 discriminator steps per 40 SAC iterations: one every second iteration.
    count[0] += 1
    if count[0] % 2 == 0:
        agent.disc_step()
    s, a, r, s2 = transitions()
    agent.critic_step(s, a, r, s2, entropy=True)
    agent.actor_and_alpha_step(s)
    agent.targets()


VARIANTS = {
    "ddpg": (Ddpg, ddpg_iteration),
    "ddpgbc": (Ddpg, lambda agent: bc_iteration(agent, q_filter=True)),
    "col": (Ddpg, lambda agent: bc_iteration(agent, q_filter=False)),
    "dex": (Ddpg, dex_iteration),
    "awac": (Sac, awac_iteration),
    "amp": (Sac, amp_iteration),
}

for variant in sys.argv[2:] or VARIANTS:
    build, iteration = VARIANTS[variant]
    agent = build()
    for _ in range(20):
        iteration(agent)
    n = 200
    t0 = time.perf_counter()
    for _ in range(n):
        iteration(agent)
    ms = (time.perf_counter() - t0) * 1e3 / n
    print(json.dumps({"bench": "torch-update", "variant": variant, "threads": torch.get_num_threads(), "batch": B, "ms_per_update": ms}))
