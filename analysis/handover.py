"""How easy a task is for its own expert made noisy, measured by the same code on SurRoL and
on acssil (through the drop-in): issue 29, results/reference/README.md. usage: handover.py surrol|acssil TASK EPISODES"""
import json
import sys
import time

import numpy as np

which, task, episodes = sys.argv[1], sys.argv[2], int(sys.argv[3])
if which == "surrol":
    import torch._dynamo  # noqa: F401  (peer-reference.md: before SurRoL's EGL plugin)
    import surrol.gym  # noqa: F401
else:
    import acssil.surrol  # noqa: F401
import gym

env = gym.make(task)
out = {"sim": which, "task": task, "episodes": episodes}
t0 = time.time()
steps = 0
for sigma in (0.0, 0.1, 0.2, 0.3):  # epsilon: a uniform random action with this probability
    np.random.seed(1)
    finals, firsts, starts, goals = [], [], [], []
    for _ in range(episodes):
        obs = env.reset()
        starts.append(obs["achieved_goal"].copy()); goals.append(obs["desired_goal"].copy())
        first = None
        for t in range(50):
            a = np.asarray(env.get_oracle_action(obs), dtype=np.float64)
            if np.random.uniform() < sigma:
                a = np.random.uniform(-1, 1, a.shape)
            obs, r, done, info = env.step(a)
            steps += 1
            if first is None and info["is_success"] > 0:
                first = t + 1
        finals.append(float(info["is_success"]))
        firsts.append(first)
    reached = [f for f in firsts if f is not None]
    out[f"epsilon_{sigma}"] = {
        "final_success": float(np.mean(finals)),
        "ever_success": len(reached) / episodes,
        "steps_to_first_success_mean": float(np.mean(reached)) if reached else None,
    }
    if sigma == 0.0:
        out["start_achieved_goal_std"] = np.std(starts, axis=0).round(4).tolist()
        out["desired_goal_std"] = np.std(goals, axis=0).round(4).tolist()
        out["start_to_goal_distance_mean"] = float(np.mean(np.linalg.norm(np.array(starts) - np.array(goals), axis=1)))
np.random.seed(1)
rand = []
for _ in range(episodes):
    env.reset()
    for t in range(50):
        obs, r, done, info = env.step(env.action_space.sample())
        steps += 1
    rand.append(float(info["is_success"]))
out["random_final_success"] = float(np.mean(rand))
out["steps_per_s"] = steps / (time.time() - t0)
print(json.dumps(out))
