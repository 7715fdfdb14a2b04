"""Writes tests/fixtures/dex-checkpoint/: a small checkpoint in the DEX code's own format (its
`DeterministicActor`, `Critic` and `Normalizer` classes, saved as its `rl_trainer.py` saves
them) and the actions the DEX code's preprocessing and actor give on a few observations, so
that the torch-free `import-policy` is tested against torch's own numbers.

Run once in a venv with torch and the DEX code (`pip install -e DEX --no-deps`):

    python scripts/fidelity/make_dex_fixture.py tests/fixtures/dex-checkpoint
"""

import json
import os
import sys

import numpy as np
import torch
import torch.nn as nn
from dex.components.normalizer import Normalizer
from dex.modules.critics import Critic
from dex.modules.policies import DeterministicActor

OBS, GOAL, ACT, HIDDEN = 19, 3, 5, 16  # needle-pick's sizes, a narrow actor to keep it small
CLIP_OBS, NORM_CLIP = 200, 5  # dex/configs/agent/dex.yaml


class Agent(nn.Module):
    """The modules of the DEX code's DDPG agent whose state_dict the checkpoint holds."""

    def __init__(self):
        super().__init__()
        self.actor = DeterministicActor(OBS + GOAL, ACT, HIDDEN)
        self.actor_target = DeterministicActor(OBS + GOAL, ACT, HIDDEN)
        self.critic = Critic(OBS + GOAL + ACT, HIDDEN)
        self.critic_target = Critic(OBS + GOAL + ACT, HIDDEN)


def main(out):
    torch.manual_seed(3)
    rng = np.random.RandomState(3)
    agent = Agent()
    o_norm = Normalizer(OBS, eps=0.01, default_clip_range=NORM_CLIP)
    g_norm = Normalizer(GOAL, eps=0.01, default_clip_range=NORM_CLIP)
    o_norm.update(rng.normal(2.0, 0.3, (500, OBS)).astype(np.float32))
    g_norm.update(rng.normal(3.0, 0.05, (500, GOAL)).astype(np.float32))
    o_norm.recompute_stats()
    g_norm.recompute_stats()
    os.makedirs(out, exist_ok=True)
    torch.save({"episode": 3, "global_step": 150, "state_dict": agent.state_dict(), "o_norm": o_norm,
                "g_norm": g_norm, "score": 0.25}, os.path.join(out, "weights_ep3.pth"))
    cases = []
    for _ in range(4):
        o = rng.normal(2.0, 0.5, OBS).astype(np.float32)
        g = rng.normal(3.0, 0.1, GOAL).astype(np.float32)
        o[0] = 250.0  # past clip_obs, and far past the normaliser's clip
        x = np.concatenate([o_norm.normalize(np.clip(o, -CLIP_OBS, CLIP_OBS)),
                            g_norm.normalize(np.clip(g, -CLIP_OBS, CLIP_OBS))])
        with torch.no_grad():
            a = agent.actor(torch.tensor(x, dtype=torch.float32).unsqueeze(0)).numpy()[0]
        cases.append({"observation": o.tolist(), "desired_goal": g.tolist(), "action": a.tolist()})
    with open(os.path.join(out, "expected.json"), "w") as f:
        json.dump({"task": "needle-pick", "hidden": HIDDEN, "global_step": 150,
                   "torch": torch.__version__, "cases": cases}, f, indent=1)
        f.write("\n")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "tests/fixtures/dex-checkpoint")
