#!/usr/bin/env python3
"""How many of the demo episodes a run stored (replay.demos = "recorded") are still in its
replay buffer: each demo episode is looked for, by its recorded actions, among the
checkpoint's replay episodes. Once the buffer is full, new episodes replace random slots
(the DEX code's rule), so demos are lost too.

usage: python3 analysis/demo-share.py RUN_DIR DEMO_FILE
"""
import sys

import numpy as np
from safetensors.numpy import load_file

run, demo_file = sys.argv[1], sys.argv[2]
replay = load_file(f"{run}/checkpoint.safetensors")["replay.actions"]
demos = load_file(demo_file)["action"]
episodes = demos.shape[0]
per_episode = demos[0].size
stored = replay.reshape(-1, per_episode)
present = sum(bool((stored == demos[e].reshape(1, -1)).all(axis=1).any()) for e in range(episodes))
print(f"{run}: {present} of {episodes} demo episodes still in the replay buffer ({stored.shape[0]} episodes held)")
