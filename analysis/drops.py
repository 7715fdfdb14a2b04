#!/usr/bin/env python3
"""Reads `acssil eval --trace` lines of NeedleRegrasp and counts, per episode, whether the
needle was dropped (its centre of mass fell 0.1 below where it started, i.e. onto the table)
and whether PSM1 opened before PSM2 had closed on it. Diagnoses hypothesis 2 of issue 9
(exploration noise flipping PSM1's small jaw output).

usage: python3 analysis/drops.py TRACE.jsonl
"""
import json
import sys
from collections import defaultdict

OBJECT_Z, PSM1_JAW_ACTION, PSM2_JAW_ACTION = 16, 4, 9

episodes = defaultdict(list)
with open(sys.argv[1]) as f:
    for line in f:
        s = json.loads(line)
        episodes[s["episode"]].append(s)

dropped = early_release = success = 0
psm1_jaw_actions = []
for steps in episodes.values():
    z0 = steps[0]["observation"][OBJECT_Z]
    dropped += any(s["observation"][OBJECT_Z] < z0 - 0.1 for s in steps)
    success += steps[-1]["success"]
    psm2_closed = False
    for s in steps:
        a = s["action"]
        psm1_jaw_actions.append(a[PSM1_JAW_ACTION])
        if a[PSM1_JAW_ACTION] >= 0 and not psm2_closed:
            early_release += 1
            break
        psm2_closed = psm2_closed or a[PSM2_JAW_ACTION] < 0
n = len(episodes)
small = sum(abs(a) < 0.2 for a in psm1_jaw_actions) / max(len(psm1_jaw_actions), 1)
print(json.dumps({
    "episodes": n,
    "success": success / n,
    "needle_dropped": dropped / n,
    "psm1_opened_before_psm2_closed": early_release / n,
    "psm1_jaw_action_abs_below_0.2": round(small, 3),
}))
