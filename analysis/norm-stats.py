#!/usr/bin/env python3
"""Prints the object-z (and goal-z) standard deviation a run's normalisers hold, from its
checkpoint or an exported policy: the diagnostic that found the missing table (an object
that fell for ever took the std of object z from about 0.03 to 51).

usage: python3 analysis/norm-stats.py RUN_DIR_OR_FILE...
"""
import json
import math
import struct
import sys
from pathlib import Path

# Index of the object's z in the observation: after 7 values per arm, then x, y, z.
OBJECT_Z = {1: 7 + 2, 2: 14 + 2}


def header(path):
    with open(path, "rb") as f:
        n = struct.unpack("<Q", f.read(8))[0]
        return n, json.loads(f.read(n))


def tensor(path, n, h, name):
    info = h[name]
    start, end = info["data_offsets"]
    with open(path, "rb") as f:
        f.seek(8 + n + start)
        data = f.read(end - start)
    return list(struct.unpack(f"<{len(data) // 4}f", data))


def stds(path):
    n, h = header(path)
    md = h["__metadata__"]
    if "state" in md:  # a checkpoint: f64 running statistics
        st = json.loads(md["state"])
        def std(norm):
            return [math.sqrt(m2 / max(norm["count"], 1)) for m2 in norm["m2"]]
        obs, goal, steps = std(st["obs_norm"]), std(st["goal_norm"]), st["env_steps"]
    else:  # an exported policy: std already floored
        obs, goal = tensor(path, n, h, "obs_norm.std"), tensor(path, n, h, "goal_norm.std")
        steps = md.get("steps", "?")
    arms = 2 if len(obs) == 35 else 1
    return steps, obs[OBJECT_Z[arms]], goal[2]


for arg in sys.argv[1:]:
    p = Path(arg)
    if p.is_dir():
        p = p / "checkpoint.safetensors" if (p / "checkpoint.safetensors").exists() else p / "policy.safetensors"
    steps, oz, gz = stds(p)
    print(f"{arg}: steps {steps}, object-z std {oz:.4f}, goal-z std {gz:.4f}")
