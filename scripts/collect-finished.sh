#!/usr/bin/env bash
# Collects every finished run under runs/ that results/ does not hold yet, through
# scripts/collect-run.sh, then rebuilds results/report, README's Table I, aggregates, claims
# and state-only table, and results/README's tables. A grid's runs finish one by one; this is the
# step to run after each batch of them.
#
# usage: scripts/collect-finished.sh [CORE]
# ACSSIL (default target/release/acssil) names the binary, as for collect-run.sh.
set -euo pipefail
cd "$(dirname "$0")/.."
core=${1:-0}
bin=${ACSSIL:-target/release/acssil}
collected=0
for policy in runs/*/*/s*/policy.safetensors; do
  [ -f "$policy" ] || continue
  run=$(dirname "$policy")
  dest=results/${run#runs/}
  # A run collected before is skipped unless it was trained further since.
  if [ -f "$dest/unseen-eval.json" ] && cmp -s "$run/metrics.csv" "$dest/metrics.csv"; then
    continue
  fi
  ACSSIL="$bin" bash scripts/collect-run.sh "$run" "$core"
  collected=$((collected + 1))
done
echo "collected $collected run(s)"
[ "$collected" -gt 0 ] || exit 0
"$bin" report results/needle-pick results/gauze-retrieve results/peg-transfer results/needle-regrasp --out results/report
# README's Table I, aggregates, claims and state-only table are the report's, copied block for block.
python3 - <<'PY'
import re
def table(text, head, name):
    m = re.search(r"^\| " + re.escape(head) + r".*?\n(?=[^|]|\Z)", text, re.S | re.M)
    if not m:
        raise SystemExit(f"no {name} block")
    return m
report = open("results/report/report.md").read()
readme = open("README.md").read()
for head, name in [
    ("task | base-ac", "Table I"),
    ("method | tasks | runs | IQM", "aggregates"),
    ("claim | paper | ours | verdict", "claims"),
    ("task | method | recorded | state-only", "state-only"),
]:
    new, old = table(report, head, name).group(0), table(readme, head, name)
    readme = readme[: old.start()] + new + readme[old.end() :]
open("README.md", "w").write(readme)
PY
# shellcheck disable=SC2046 # one argument per run folder
python3 scripts/results-table.py --readme results/README.md $(ls -d results/*/*/s* | grep -v "scene-v\|reference\|external\|bench")
