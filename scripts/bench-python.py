"""Env steps per second from Python (the installed `acssil` package), for one env, for the
vector env of 2 copies and, where classic gym is installed, for the SurRoL drop-in, beside `acssil bench env` (Rust, one thread) run in the same process
tree, with random actions and the resets every 50 steps included on both sides; each number is
the median of 3 measurements.
Usage: python3 scripts/bench-python.py ACSSIL_BINARY [STEPS per measurement, default 20000]"""
import json
import statistics
import subprocess
import sys
import time

import gymnasium as gym
import numpy as np

import acssil

try:
    import gym as classic_gym

    import acssil.surrol
except ImportError:
    classic_gym = None

binary = sys.argv[1]
steps = int(sys.argv[2]) if len(sys.argv) > 2 else 20_000


def rust(task):
    out = subprocess.run(
        [binary, "bench", "env", "--task", task, "--episodes", str(steps // 50), "--json"],
        capture_output=True, text=True, check=True,
    ).stdout
    row = next(json.loads(line) for line in out.splitlines() if json.loads(line)["policy"] == "random")
    return row["steps_per_s_with_reset"]


def single(env):
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, env.action_space.shape[0])).astype(np.float32)
    env.reset(seed=0)
    start = time.perf_counter()
    for i in range(steps):
        _, _, terminated, truncated, _ = env.step(actions[i])
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - start)


def single_classic(env):
    """The SurRoL drop-in's loop: classic gym's 4-tuple, `done` from gym's TimeLimit."""
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, env.action_space.shape[0])).astype(np.float32)
    env.seed(0)
    env.reset()
    start = time.perf_counter()
    for i in range(steps):
        if env.step(actions[i])[2]:
            env.reset()
    return steps / (time.perf_counter() - start)


def vector(task, n):
    venv = acssil.make_vec(task, n)
    actions = np.random.default_rng(0).uniform(-1, 1, (steps // n, n, venv.single_action_space.shape[0])).astype(np.float32)
    venv.reset(seed=0)
    start = time.perf_counter()
    for a in actions:
        venv.step(a)  # next-step autoreset: resets happen inside, as Gymnasium's vector envs do
    return len(actions) * n / (time.perf_counter() - start)


def median(measure, *args):
    return statistics.median(measure(*args) for _ in range(3))


surrol_ids = {task: surrol_id for surrol_id, task in acssil.surrol.SURROL_IDS.items()} if classic_gym else {}
classic = " SurRoL drop-in, classic gym.make |" if classic_gym else ""
print(f"| task | Rust `bench env` | Python, gym.make | ratio | Python, unwrapped | vector env, 2 copies | vector / one env |{classic}")
print("|---|---|---|---|---|---|---|" + ("---|" if classic_gym else ""))
for env_id, task in acssil.ENV_IDS.items():
    r = median(rust, task)
    wrapped = median(lambda: single(gym.make(env_id)))
    raw = median(lambda: single(gym.make(env_id).unwrapped))
    vec = median(vector, task, 2)
    row = f"| {task} | {r:,.0f} | {wrapped:,.0f} | {wrapped / r:.2f} | {raw:,.0f} | {vec:,.0f} | {vec / wrapped:.2f} |"
    if classic_gym:
        row += f" {median(lambda: single_classic(classic_gym.make(surrol_ids[task]))):,.0f} |"
    print(row)
