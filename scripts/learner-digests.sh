#!/usr/bin/env bash
# Short seeded runs of every method, one digest line each: a refactor of the learner must
# leave every line unchanged. Digests cover metrics.csv without its perf/ (timing) columns and
# the exported policy's bytes.
#
# usage: scripts/learner-digests.sh [BINARY] > digests.txt   (BINARY: target/release/acssil)
# STEPS (default 3000) and TASK (default needle-regrasp) override the run.
set -euo pipefail
cd "$(dirname "$0")/.."
bin=${1:-target/release/acssil}
steps=${STEPS:-3000}
task=${TASK:-needle-regrasp}
scratch=$(mktemp -d)
trap 'rm -rf "$scratch"' EXIT
# Every method, as `train --help` lists them ("[possible values: a, b, c]").
methods=${METHODS:-$("$bin" train --help | sed -n 's/.*\[possible values: \(.*\)\]/\1/p' | head -1 | tr -d ',')}
for demos in recorded none; do
  for method in $methods; do
    out=$scratch/$method-$demos
    OMP_NUM_THREADS=1 "$bin" train --task "$task" --method "$method" --seed 7 \
      --set train.steps="$steps" --set train.eval_every=1000 --set train.eval_episodes=5 \
      --set train.checkpoint_every="$steps" --set replay.demos="\"$demos\"" --out "$out" >/dev/null 2>"$out.log" \
      || { cat "$out.log" >&2; exit 1; }
    metrics=$(python3 -c '
import csv, sys
rows = list(csv.reader(open(sys.argv[1])))
keep = [i for i, name in enumerate(rows[0]) if not name.startswith("perf/")]
print("\n".join(",".join(r[i] for i in keep) for r in rows))' "$out/metrics.csv" | sha256sum | cut -c1-16)
    policy=$(sha256sum "$out/policy.safetensors" | cut -c1-16)
    echo "$task $method $demos metrics $metrics policy $policy"
  done
done
