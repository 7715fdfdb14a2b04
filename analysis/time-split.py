#!/usr/bin/env python3
"""Where a training run's wall time went, from its metrics.csv: rollouts (each train row's
steps at perf/env_steps_per_s), updates (its updated episodes times train.updates_per_episode
at perf/update_steps_per_s), of which the k-NN search (perf/knn_ms per update), and the rest
of the total, which is evaluations, policy exports and checkpoints.

    python3 analysis/time-split.py RUN_DIR TOTAL_SECONDS

TOTAL_SECONDS is the trainer's last line ("N steps in T s"). Standard library only.
"""
import csv
import sys
import tomllib
from pathlib import Path


def main() -> None:
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    run, total = Path(sys.argv[1]), float(sys.argv[2])
    train = tomllib.loads((run / "config.toml").read_text()).get("train", {})
    seed_episodes = train.get("seed_episodes", 20)
    per_episode = train.get("updates_per_episode", 40)
    env = updates = knn = 0.0
    prev_step = prev_episode = 0
    with open(run / "metrics.csv", newline="") as f:
        for row in csv.DictReader(f):
            if row["kind"] != "train":
                continue
            step, episode = int(row["step"]), int(row["episode"])
            env += (step - prev_step) / float(row["perf/env_steps_per_s"])
            n = max(0, episode - max(prev_episode, seed_episodes)) * per_episode
            if n:
                updates += n / float(row["perf/update_steps_per_s"])
                knn += n * float(row["perf/knn_ms"]) / 1e3
            prev_step, prev_episode = step, episode
    rest = total - env - updates
    print(f"total {total:.0f} s: env {env:.0f} s ({env / total:.0%}), updates {updates:.0f} s ({updates / total:.0%}; "
          f"k-NN {knn:.0f} s, {knn / total:.0%}), evaluation and checkpoints {rest:.0f} s ({rest / total:.0%})")


if __name__ == "__main__":
    main()
