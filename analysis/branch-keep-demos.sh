#!/usr/bin/env bash
# The paired measurement of replay.keep_demos: waits until run SRC has written its checkpoint
# at STEP env steps (before the buffer's first replacement: under 95K with the defaults),
# copies the folder to DST and resumes the copy with --keep-demos on one core. SRC goes on
# as it was, so the two runs differ in that option alone.
#
# usage: analysis/branch-keep-demos.sh CORE SRC STEP DST
#   e.g. analysis/branch-keep-demos.sh 0 runs/needle-regrasp/ac-ssil-recorded/s3 90000 runs/needle-regrasp/ac-ssil-recorded-keep/s3
# ACSSIL (default target/release/acssil) names the binary; WAIT_PID, a process to wait for
# after the copy and before the resumed run starts (the one holding the core).
set -euo pipefail
cd "$(dirname "$0")/.."
core=$1 src=${2%/} step=$3 dst=${4%/}
bin=${ACSSIL:-target/release/acssil}
# The checkpoint and the eval row of a step are written together; copy while the checkpoint
# is the one of STEP (before the next is due).
next=$((step + 10000))
until grep -q "^$step,.*,eval," "$src/metrics.csv" 2>/dev/null; do sleep 15; done
if grep -q "^$next,.*,eval," "$src/metrics.csv"; then
  echo "$src is already past $next steps; its $step-step checkpoint is gone" >&2
  exit 2
fi
if [ ! -d "$dst" ]; then
  mkdir -p "$(dirname "$dst")"
  cp -r "$src" "$dst.partial" && mv "$dst.partial" "$dst"
fi
echo "$(date -u +%FT%TZ) copied $src at $step steps to $dst"
if [ -n "${WAIT_PID:-}" ]; then
  while kill -0 "$WAIT_PID" 2>/dev/null; do sleep 20; done
fi
echo "$(date -u +%FT%TZ) start: $bin train --resume $dst --keep-demos"
OMP_NUM_THREADS=1 taskset -c "$core" "$bin" train --resume "$dst" --keep-demos >>"$dst.log" 2>&1
echo "$(date -u +%FT%TZ) $dst: exit $?"
