#!/usr/bin/env bash
# The long fault run: the kill -9 test with many kills, over several seeds of kill moments.
# Usage: scripts/faults.sh [KILLS per seed, default 50] [SEEDS, default 4]
set -euo pipefail
cd "$(dirname "$0")/.."
kills=${1:-50}
seeds=${2:-4}
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/acssil-target}"
for seed in $(seq 1 "$seeds"); do
  ACSSIL_KILLS=$kills ACSSIL_KILL_SEED=$seed \
    cargo test -q -p acssil-trainer --test faults kill_9 -- --nocapture 2>&1 | grep -E "survived|panicked|FAILED" \
    | sed "s/^/seed $seed: /"
done
