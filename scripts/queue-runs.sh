#!/usr/bin/env bash
# Runs 150K-step trainings one after another on one core, each into
# runs/<task>/<method>-<replay.demos>/s<seed> with its own log beside it; a run whose folder
# holds a checkpoint is resumed, a finished one skipped. AC-SSIL and Actor-SSIL use the
# gemm k-NN (the exact batched search), as the committed results do. DEMOS is a replay.demos
# value, or recorded-keep for replay.demos = "recorded" with replay.keep_demos = true. An
# optional VARIANT:SETTINGS pair names a variant (appended to the folder name) and the
# `--set` settings it adds, separated by ';' (hypothesis experiments).
#
# usage: scripts/queue-runs.sh CORE TASK:METHOD:SEED:DEMOS[:VARIANT:SETTINGS]...
#   e.g. nohup scripts/queue-runs.sh 1 peg-transfer:ac-ssil:2:recorded peg-transfer:base-ac:1:recorded &
#        scripts/queue-runs.sh 0 'needle-regrasp:ac-ssil:3:recorded:match-obs:ssil.match="obs"'
# ACSSIL (default target/release/acssil) names the binary; WAIT_PID waits for a process first.
set -uo pipefail
cd "$(dirname "$0")/.."
core=$1; shift
bin=${ACSSIL:-target/release/acssil}
if [ -n "${WAIT_PID:-}" ]; then
  while kill -0 "$WAIT_PID" 2>/dev/null; do sleep 20; done
fi
for spec in "$@"; do
  IFS=: read -r task method seed demos variant settings <<<"$spec"
  dir=runs/$task/$method-$demos${variant:+-$variant}/s$seed
  mkdir -p "$(dirname "$dir")"
  if [ -f "$dir/policy.safetensors" ]; then
    echo "$dir: finished, skipped"
    continue
  fi
  knn=()
  [ "$method" != base-ac ] && knn=(--set 'ssil.knn="gemm"')
  replay=(--set "replay.demos=\"${demos%-keep}\"")
  [ "$demos" = recorded-keep ] && replay+=(--set replay.keep_demos=true)
  if [ -n "${settings:-}" ]; then
    IFS=';' read -ra extra <<<"$settings"
    for setting in "${extra[@]}"; do replay+=(--set "$setting"); done
  fi
  if [ -f "$dir/checkpoint.safetensors" ]; then
    cmd=("$bin" train --resume "$dir")
  else
    cmd=("$bin" train --task "$task" --method "$method" --seed "$seed" "${replay[@]}" "${knn[@]}" --out "$dir")
  fi
  echo "$(date -u +%FT%TZ) start: ${cmd[*]}"
  OMP_NUM_THREADS=1 taskset -c "$core" "${cmd[@]}" >>"$dir.log" 2>&1
  echo "$(date -u +%FT%TZ) $dir: exit $?"
done
