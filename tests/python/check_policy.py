"""Reads an acssil policy.safetensors with numpy and checks that it gives the same actions as
`acssil eval --trace` recorded. Usage: check_policy.py POLICY TRACE.jsonl"""
import json
import sys

import numpy as np
from safetensors.numpy import load_file
from safetensors import safe_open


def act(t, obs, goal):
    x = np.concatenate([
        np.clip((np.clip(obs, -200, 200) - t["obs_norm.mean"]) / t["obs_norm.std"], -5, 5),
        np.clip((np.clip(goal, -200, 200) - t["goal_norm.mean"]) / t["goal_norm.std"], -5, 5),
    ]).astype(np.float32)
    n = len([k for k in t if k.startswith("actor.layers.") and k.endswith(".weight")])
    for i in range(n):
        x = t[f"actor.layers.{i}.weight"] @ x + t[f"actor.layers.{i}.bias"]
        x = np.maximum(x, 0) if i < n - 1 else np.tanh(x)
    return x


def main(policy, trace):
    t = load_file(policy)
    with safe_open(policy, "np") as f:
        meta = f.metadata()
    assert meta["format"] == "acssil-policy", meta
    assert meta["activation"] == "relu,tanh", meta
    n = 0
    for line in open(trace):
        row = json.loads(line)
        ours = act(t, np.array(row["observation"], np.float32), np.array(row["desired_goal"], np.float32))
        theirs = np.array(row["action"], np.float32)
        assert ours.shape == (int(meta["act_dim"]),), ours.shape
        if not np.allclose(ours, theirs, atol=1e-5):
            print(f"step {n}: numpy {ours} vs acssil {theirs}")
            sys.exit(1)
        n += 1
    print(f"{n} actions agree")


if __name__ == "__main__":
    main(*sys.argv[1:])
