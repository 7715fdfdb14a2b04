"""The same gradient iterations written in PyTorch (CPU), for a side-by-side ratio with
`acssil bench update`. Not part of the tests; run through bench/compare.sh.

ddpg: DEX's DDPG update (critic MSE to clamp(r + γQ'(s', π'(s')), -100, 0); actor
-mean Q + mean π²; Polyak τ = 0.005 on both targets), batch 128, 4-layer 256-wide MLPs.
dex: DEX's update (surrol-dex-reference.md §4.4): the same plus, over a 128-sample demo
minibatch, softmin-weighted k = 5 nearest-neighbour action propagation into actor and critic.
"""
import json
import sys
import time

import torch
import torch.nn as nn

torch.set_num_threads(int(sys.argv[1]) if len(sys.argv) > 1 else 1)
torch.manual_seed(0)
O, G, A, H, B = 19, 3, 5, 256, 128


def mlp(i, o):
    return nn.Sequential(nn.Linear(i, H), nn.ReLU(), nn.Linear(H, H), nn.ReLU(), nn.Linear(H, H), nn.ReLU(), nn.Linear(H, o))


actor, critic = mlp(O + G, A), mlp(O + G + A, 1)
actor_t, critic_t = mlp(O + G, A), mlp(O + G + A, 1)
actor_t.load_state_dict(actor.state_dict())
critic_t.load_state_dict(critic.state_dict())
opt_a = torch.optim.Adam(actor.parameters(), lr=1e-3)
opt_c = torch.optim.Adam(critic.parameters(), lr=1e-3)


def batch():
    return (torch.randn(B, O + G), torch.rand(B, A) * 2 - 1, -torch.randint(0, 2, (B, 1)).float(), torch.randn(B, O + G))


def knn_actions(query, demo_s, demo_a, k=5):
    d = torch.cdist(query, demo_s)
    top, idx = d.topk(k, largest=False)
    w = torch.softmax(-top, dim=1)
    return (w.unsqueeze(-1) * demo_a[idx]).sum(1)


def update(dex):
    s, a, r, s2 = batch()
    if dex:
        ds, da, ds2, da2 = torch.randn(B, O + G), torch.rand(B, A) * 2 - 1, torch.randn(B, O + G), torch.rand(B, A) * 2 - 1
    with torch.no_grad():
        a2 = torch.tanh(actor_t(s2))
        q2 = critic_t(torch.cat([s2, a2], 1))
        if dex:
            prop = knn_actions(s2, ds2, da2)
            q2 = q2 - 5.0 * ((a2 - prop) ** 2).sum(1, keepdim=True) / A
        y = (r + 0.99 * q2).clamp(-500.0 if dex else -100.0, 0.0)
    lc = ((critic(torch.cat([s, a], 1)) - y) ** 2).mean()
    opt_c.zero_grad()
    lc.backward()
    opt_c.step()
    pi = torch.tanh(actor(s))
    la = -critic(torch.cat([s, pi], 1)).mean() + (pi ** 2).mean()
    if dex:
        with torch.no_grad():
            prop = knn_actions(s, ds, da)
        la = la + 5.0 * (((pi - prop) ** 2).sum(1) / A).mean()
    opt_a.zero_grad()
    la.backward()
    opt_a.step()
    with torch.no_grad():
        for net, tgt in ((actor, actor_t), (critic, critic_t)):
            for p, tp in zip(net.parameters(), tgt.parameters()):
                tp.mul_(0.995).add_(0.005 * p)


for variant in ("ddpg", "dex"):
    for _ in range(20):
        update(variant == "dex")
    n = 200
    t0 = time.perf_counter()
    for _ in range(n):
        update(variant == "dex")
    ms = (time.perf_counter() - t0) * 1e3 / n
    print(json.dumps({"bench": "torch-update", "variant": variant, "threads": torch.get_num_threads(), "batch": B, "ms_per_update": ms}))
