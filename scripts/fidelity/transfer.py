"""Closed-loop transfer between SurRoL and our scenes, from the same starts, and SIMPLER's rank
agreement over a run's checkpoints.

Each argument is a SurRoL recording of a policy (`record_surrol.py TASK --kinds
policy:NAME=FILE`), optionally `=POLICY` to name the policy file when the recording's metadata
path does not resolve. SurRoL's success is the recording's (closed loop in SurRoL, 50
episodes); ours is the same policy run closed loop in our scene from each recorded SurRoL
start (`acssil.surrol.reset_to`), and from our own draws (`acssil eval --seed 1000`'s
episodes) for comparison. Recordings whose kind is `policy-<run>-step<N>` are one run's
checkpoints: their successes give the Pearson r and the mean maximum rank violation (MMRV) of
SIMPLER (simpler-env/SimplerEnv, simpler_env/utils/metrics.py).

    python3 scripts/fidelity/transfer.py results/reference/fidelity/*/policy-*.safetensors \\
        --out results/reference/fidelity/transfer.json

`--scene-version 5` runs our side in scene version 5 (`transfer-v5.json`).

Needs the project's Python package (`pip install ./python`), safetensors and gym 0.15.6.
"""

import argparse
import json
import os
import re
import sys

import numpy as np
from safetensors import safe_open
from safetensors.numpy import load_file

import acssil.surrol

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from record_surrol import policy_actor  # noqa: E402  (the same forward pass SurRoL's side ran)

STEPS = 50


def run_ours(task, act, starts=None, seed=None, episodes=STEPS, scene_version=4):
    """Success at the final step of each episode: from recorded starts, or `acssil eval`'s own
    draws for `seed` (episode 0 of `--seed seed` and on), in our scene version `scene_version`."""
    env = acssil.surrol.SurrolEnv(task, scene_version=scene_version)
    wins = []
    if starts is None:
        env.seed(seed)
        starts = [None] * episodes
    for start in starts:
        obs = env.reset() if start is None else env.reset_to(start)
        info = {}
        for _ in range(STEPS):
            obs, _, _, info = env.step(act(obs))
        wins.append(bool(info["is_success"]))
    return wins


def starts_of(rec):
    return [{"objects": rec["objects"][e], "target": int(rec["target"][e]), "goal": rec["goal"][e],
             "arms": rec["arms"][e]} for e in range(len(rec["seed"]))]


def pearson(x, y):
    """None where either side is constant (JSON has no NaN)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    if x.std() == 0 or y.std() == 0:
        return None
    return float(np.corrcoef(x, y)[0, 1])


def mmrv(real, sim):
    """SIMPLER's mean maximum rank violation: per policy, the largest real-success gap to a
    policy the simulator ranks the other way round, averaged over policies."""
    real, sim = np.asarray(real, float), np.asarray(sim, float)
    n = len(real)
    total = 0.0
    for i in range(n):
        worst = 0.0
        for j in range(n):
            if (sim[i] < sim[j]) != (real[i] < real[j]):
                worst = max(worst, abs(real[i] - real[j]))
        total += worst
    return total / n


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("recordings", nargs="+", help="RECORDING[=POLICY]")
    ap.add_argument("--out", help="write the rows and rank agreements as JSON")
    ap.add_argument("--seed", type=int, default=1000, help="our own draws' seed (acssil eval --seed)")
    ap.add_argument("--markdown", action="store_true", help="print the rows and rank agreements as markdown tables")
    ap.add_argument("--scene-version", type=int, default=4, help="our scene version to run in (4 or 5)")
    args = ap.parse_args(argv)
    rows = []
    for spec in args.recordings:
        path, _, policy = spec.partition("=")
        with safe_open(path, "numpy") as f:
            meta = f.metadata()
        task, kind = meta["task"], meta["kind"]
        policy = policy or meta.get("policy", "")
        if not os.path.exists(policy):
            print(f"error: {path}: its policy {policy!r} does not exist; pass RECORDING=POLICY", file=sys.stderr)
            return 2
        rec = load_file(path)
        act = policy_actor(policy)
        surrol = rec["success"][:, -1].astype(bool)
        same_starts = run_ours(task, act, starts=starts_of(rec), scene_version=args.scene_version)
        own = run_ours(task, act, seed=args.seed, episodes=len(surrol), scene_version=args.scene_version)
        row = {"task": task, "kind": kind, "policy": policy, "episodes": int(len(surrol)),
               "scene_version": args.scene_version,
               "surrol": float(surrol.mean()), "ours_same_starts": float(np.mean(same_starts)),
               "ours_own_draws": float(np.mean(own)),
               "episode_agreement": float(np.mean(surrol == np.array(same_starts)))}
        rows.append(row)
        print(json.dumps(row), flush=True)
    runs = {}
    for r in rows:
        m = re.fullmatch(r"policy-(.+)-step(\d+)", r["kind"])
        if m:
            runs.setdefault((r["task"], m.group(1)), []).append((int(m.group(2)), r))
    ranks = []
    for (task, run), pts in sorted(runs.items()):
        if len(pts) < 3:  # a ranking needs a few checkpoints
            continue
        pts.sort()
        real = [r["surrol"] for _, r in pts]
        sim = [r["ours_same_starts"] for _, r in pts]
        ranks.append({"task": task, "run": run, "steps": [s for s, _ in pts], "surrol": real, "ours": sim,
                      "pearson_r": pearson(real, sim), "mmrv": mmrv(real, sim)})
        print(json.dumps(ranks[-1]), flush=True)
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"rows": rows, "rank_agreement": ranks}, f, indent=1)
            f.write("\n")
    if args.markdown:
        print(markdown(rows, ranks))
    return 0


def markdown(rows, ranks):
    out = ["| task | policy | trained in | episodes | SurRoL | ours, same starts | ours, own draws | kept in the other simulator | same outcome per episode |",
           "|---|---|---|---|---|---|---|---|---|"]
    def order(r):
        m = re.fullmatch(r"policy-(.+)-step(\d+)", r["kind"])
        return (r["task"], m.group(1) if m else r["kind"], int(m.group(2)) if m else 0)

    for r in sorted(rows, key=order):
        # A policy named *surrol* was trained on SurRoL; the others (ours) on our scenes.
        home = "SurRoL" if "surrol" in r["kind"] else "ours"
        there, here = (r["ours_same_starts"], r["surrol"]) if home == "SurRoL" else (r["surrol"], r["ours_same_starts"])
        # A policy that fails at home keeps no share of anything.
        kept = f"{there / here:.2f}x" if here > 0 else "—"
        out.append(f"| {r['task']} | {r['kind'][len('policy-'):]} | {home} | {r['episodes']} | {r['surrol']:.2f} | "
                   f"{r['ours_same_starts']:.2f} | {r['ours_own_draws']:.2f} | {kept} | {r['episode_agreement']:.2f} |")
    for k in ranks:
        out.append("")
        out.append(f"{k['task']} {k['run']}, checkpoints at {', '.join(str(s // 1000) + 'K' for s in k['steps'])}: "
                   f"SurRoL {', '.join(f'{v:.2f}' for v in k['surrol'])}; ours {', '.join(f'{v:.2f}' for v in k['ours'])}; "
                   f"Pearson r {'undefined' if k['pearson_r'] is None else format(k['pearson_r'], '.2f')}, MMRV {k['mmrv']:.3f}")
    return "\n".join(out)


if __name__ == "__main__":
    sys.exit(main())
