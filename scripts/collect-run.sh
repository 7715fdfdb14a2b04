#!/usr/bin/env bash
# Copies a finished run into results/ (config.toml, run.json, metrics.csv, policy.safetensors,
# and an `inferred` run's idm.csv) and measures it on episodes training never evaluated (seed
# 1000, 50 episodes): the final policy into unseen-eval.json, every evaluated policy into
# unseen-eval-curve.csv; an `inferred` run's model against the shipped demos' recorded
# actions into idm-check.txt.
#
# usage: scripts/collect-run.sh runs/<task>/<method>-<setting>/s<seed> [CORE]
# ACSSIL (default target/release/acssil) names the binary.
set -euo pipefail
cd "$(dirname "$0")/.."
run=${1%/}
core=${2:-0}
bin=${ACSSIL:-target/release/acssil}
[ -f "$run/policy.safetensors" ] || { echo "$run: not finished (no policy.safetensors)" >&2; exit 2; }
task=$(python3 -c 'import sys, tomllib; print(tomllib.load(open(sys.argv[1], "rb"))["task"])' "$run/config.toml")
dest=results/${run#runs/}
mkdir -p "$dest"
cp "$run"/{config.toml,run.json,metrics.csv,policy.safetensors} "$dest/"
if [ -f "$run/idm.csv" ]; then
  cp "$run/idm.csv" "$dest/"
  "$bin" idm-check --run "$run" --demos "assets/demos/$task.safetensors" > "$dest/idm-check.txt"
fi
unseen() { OMP_NUM_THREADS=1 taskset -c "$core" "$bin" eval --policy "$1" --task "$task" --episodes 50 --seed 1000 --json; }
unseen "$run/policy.safetensors" > "$dest/unseen-eval.json"
{
  echo "step,unseen_success_rate_50"
  for p in $(ls -v "$run"/policies/step-*.safetensors); do
    step=$(basename "$p" .safetensors); step=${step#step-}
    echo "$step,$(unseen "$p" | python3 -c 'import json, sys; print(json.load(sys.stdin)["success_rate"])')"
  done
} > "$dest/unseen-eval-curve.csv"
echo "$dest: unseen $(python3 -c 'import json, sys; print(json.load(open(sys.argv[1]))["success_rate"])' "$dest/unseen-eval.json")"
