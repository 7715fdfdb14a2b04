"""Stable-Baselines3's DDPG with its HER replay buffer on acssil/NeedlePick-v0, with the 100
shipped demos preloaded into the buffer as the paper's (the DEX code's) protocol does: code
nobody here wrote, on our scene. Needs torch and stable-baselines3 (in a venv outside the
repository; not part of the tests):

    python3 -m venv --system-site-packages ~/sb3 && ~/sb3/bin/pip install stable-baselines3
    ~/sb3/bin/python examples/sb3_her_needle_pick.py [STEPS, default 30000] [SEED, default 1]

Prints the training speed and, every 10,000 steps and at the end, the success rate over 20
deterministic episodes (`acssil eval`'s episodes of seed SEED)."""
import os
import sys
import time

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import DDPG, HerReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

import acssil

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
steps = int(sys.argv[1]) if len(sys.argv) > 1 else 30_000
seed = int(sys.argv[2]) if len(sys.argv) > 2 else 1
torch.set_num_threads(1)


def success_rate(model, episodes=20):
    env = gym.make("acssil/NeedlePick-v0")
    norm = model.get_vec_normalize_env()
    wins = 0
    for e in range(episodes):
        obs, _ = env.reset(seed=seed) if e == 0 else env.reset()
        for _ in range(acssil.MAX_STEPS):
            action, _ = model.predict(norm.normalize_obs(obs), deterministic=True)
            obs, _, _, _, info = env.step(action)
        wins += info["is_success"] == 1.0
    return wins / episodes


def preload_demos(model, path):
    """Every demo transition into the HER buffer, episode by episode, as the env would add them."""
    d = acssil.load_demos(path, with_actions=True)
    env = model.get_vec_normalize_env().venv.envs[0].unwrapped
    buffer = model.replay_buffer
    for e in range(d["episodes"]):
        for t in range(acssil.MAX_STEPS):
            obs = {k: d[k][e, t][None] for k in ("observation", "achieved_goal", "desired_goal")}
            nxt = {k: d[k][e, t + 1][None] for k in ("observation", "achieved_goal", "desired_goal")}
            reward = env.compute_reward(d["achieved_goal"][e, t + 1], d["desired_goal"][e, t], {})
            last = t == acssil.MAX_STEPS - 1
            buffer.add(obs, nxt, d["action"][e, t][None], np.array([reward]), np.array([last]),
                       [{"TimeLimit.truncated": last, "is_success": float(reward == 0)}])
    return d["episodes"]


class Report(BaseCallback):
    def __init__(self, every=10_000):
        super().__init__()
        self.every, self.start = every, time.perf_counter()

    def _on_step(self):
        if self.num_timesteps % self.every == 0:
            rate = self.num_timesteps / (time.perf_counter() - self.start)
            print(f"step {self.num_timesteps}: {rate:.0f} steps/s, success {success_rate(self.model):.2f}", flush=True)
        return True


# Observations normalised by running statistics, clipped to 5, as the DEX code (and ours) does;
# without it DDPG + HER learns nothing here in 30K steps. The buffer keeps raw observations
# (SB3 normalises at sampling), so the demos go in raw.
env = VecNormalize(DummyVecEnv([lambda: gym.make("acssil/NeedlePick-v0")]), norm_reward=False, clip_obs=5.0, gamma=0.99)
model = DDPG(
    "MultiInputPolicy",
    env,
    replay_buffer_class=HerReplayBuffer,
    replay_buffer_kwargs=dict(n_sampled_goal=4, goal_selection_strategy="future"),
    learning_rate=1e-3,
    buffer_size=100_000,
    batch_size=128,
    gamma=0.99,
    tau=0.005,
    learning_starts=1_000,
    train_freq=(1, "episode"),
    gradient_steps=40,
    action_noise=NormalActionNoise(np.zeros(5), 0.1 * np.ones(5)),
    policy_kwargs=dict(net_arch=[256, 256, 256]),
    seed=seed,
    verbose=0,
)
n = preload_demos(model, os.path.join(ROOT, "assets/demos/needle-pick.safetensors"))
print(f"SB3 DDPG + HER on acssil/NeedlePick-v0, {n} demo episodes preloaded, {steps} steps, seed {seed}")
start = time.perf_counter()
model.learn(total_timesteps=steps, callback=Report())
elapsed = time.perf_counter() - start
print(f"done: {steps} steps in {elapsed:.0f} s ({steps / elapsed:.0f} steps/s), success {success_rate(model):.2f}")
