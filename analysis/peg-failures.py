#!/usr/bin/env python3
"""Reads `acssil eval --trace` lines of PegTransfer and sorts each failed episode by what went
wrong: the block never lifted; lifted but never over the goal peg; or over it (a success at
some step) and then settled off it at the end. The last class found scene version 3's loose
block hole: a block dropped over the goal peg rested up to 6.4 mm real from it, beyond the
5 mm success radius (issue 9, hypothesis 4).

usage: python3 analysis/peg-failures.py TRACE.jsonl
"""
import json
import math
import sys
from collections import defaultdict

# Observation layout (19): tip xyz, euler, jaw | block centre xyz (7-9) | ...
BLOCK = slice(7, 10)
LIFTED = 0.05  # sim units above its start

episodes = defaultdict(list)
with open(sys.argv[1]) as f:
    for line in f:
        step = json.loads(line)
        episodes[step["episode"]].append(step)

classes = defaultdict(list)
for e, steps in sorted(episodes.items()):
    if steps[-1]["success"]:
        classes["success"].append(e)
        continue
    goal = steps[0]["desired_goal"]
    z0 = steps[0]["observation"][BLOCK][2]
    lift = max(s["observation"][BLOCK][2] for s in steps) - z0
    x, y, z = steps[-1]["observation"][BLOCK]
    off_mm = math.hypot(x - goal[0], y - goal[1]) / 5.0 * 1000.0
    if lift < LIFTED:
        classes["never lifted"].append(e)
    elif any(s["success"] for s in steps):
        classes[f"succeeded, then settled off the peg"].append((e, round(off_mm, 1)))
    else:
        classes["lifted, never over the goal peg"].append((e, round(off_mm, 1)))

total = len(episodes)
for name, members in classes.items():
    print(f"{name}: {len(members)} of {total}" + ("" if name == "success" else f"  {members}"))
