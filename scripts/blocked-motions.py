#!/usr/bin/env python3
"""How often a policy commands a motion that does not happen: the share of (step, motion
dimension) pairs of an `acssil eval --trace` file where |action| > THRESHOLD and the tip moved
less than 1e-4 in that axis: its wrist on a face of its reach box (`Task::wrist_reach`, the
scene's clamp; nothing else stops a kinematic arm).
Where a commanded motion moves nothing, the action cannot be read from the states, so an
inverse-dynamics model learnt from such transitions labels demos worse (results/README.md,
issue 32).

usage: acssil eval --policy P --task T --episodes 10 --seed 1000 --noise 0.1 --trace F
       python3 scripts/blocked-motions.py F [--threshold 0.3]
Arm i's tip is observation values 7i..7i+2 (Task::observation_layout) and its motion actions
5i..5i+2.
"""
import argparse
import json

p = argparse.ArgumentParser()
p.add_argument("trace")
p.add_argument("--threshold", type=float, default=0.3)
args = p.parse_args()
rows = [json.loads(line) for line in open(args.trace)]
if not rows:
    raise SystemExit(f"{args.trace}: no steps")
arms = len(rows[0]["action"]) // 5
pairs = [(5 * i + k, 7 * i + k) for i in range(arms) for k in range(3)]
blocked = [0] * len(pairs)
steps = 0
for r, r2 in zip(rows, rows[1:]):
    if r["episode"] != r2["episode"]:
        continue
    steps += 1
    for j, (a, o) in enumerate(pairs):
        moved = abs(r2["observation"][o] - r["observation"][o])
        blocked[j] += abs(r["action"][a]) > args.threshold and moved < 1e-4
shares = [b / steps for b in blocked]
print(
    f"{steps} steps; commanded (|action| > {args.threshold}) but unmoved, per motion action "
    + ", ".join(f"{a}: {s:.2f}" for (a, _), s in zip(pairs, shares))
    + f"; mean {sum(shares) / len(shares):.3f}"
)
