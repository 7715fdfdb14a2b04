#!/usr/bin/env bash
# Times acssil's updates for every method beside the DEX code's PyTorch equivalent of each,
# on the same core, and prints the ratios. Needs a PyTorch venv outside the repo (TORCH_PY,
# default ~/.venvs/torch/bin/python); never part of the tests. Each method is timed next to
# its counterpart, ROUNDS times (default 3), and the fastest of each is kept: this machine's
# speed drifts by tens of percent within minutes, which pairs close in time and minima ride
# out. THREADS (default 1) picks the thread counts, e.g. THREADS="1 2"; FIRST_CORE (default 0)
# the first core they pin to; PAIRS a subset of the pairs below, e.g. PAIRS="ac-ssil:dex dex:dex".
set -euo pipefail
cd "$(dirname "$0")/.."
py=${TORCH_PY:-$HOME/.venvs/torch/bin/python}
bin=${CARGO_TARGET_DIR:-target}/release/acssil
cargo build --release -q -p acssil-trainer
out=$(mktemp)
# Each of ours beside the DEX code's method it is, or (no public code) the nearest one: the
# SSIL methods and AC-STD beside DEX (DDPG plus k-NN guidance), AC-BC beside DDPGBC. The k-NN
# methods run with the default search (auto: gemm for the learner's batches) and again with
# the k-d tree alone.
pairs=${PAIRS:-"base-ac:ddpg ddpgbc:ddpgbc col:col dex:dex awac:awac amp:amp ac-bc:ddpgbc
  actor-ssil:dex ac-ssil:dex ac-std:dex actor-ssil+kd-tree:dex ac-ssil+kd-tree:dex ac-std+kd-tree:dex"}
for round in $(seq "${ROUNDS:-3}"); do
  for threads in ${THREADS:-1}; do
    first=${FIRST_CORE:-0}
    cores=$first-$((first + threads - 1))
    for pair in $pairs; do
      method=${pair%%:*} ref=${pair#*:} knn=()
      [ "${method%+kd-tree}" != "$method" ] && knn=(--set 'ssil.knn="kd-tree"')
      RAYON_NUM_THREADS=$threads taskset -c "$cores" "$bin" bench update --json --method "${method%+kd-tree}" \
        "${knn[@]}" | grep '"update"' | sed "s/}\$/,\"round\":$round,\"counterpart\":\"$ref\"}/" >> "$out"
      OMP_NUM_THREADS=$threads taskset -c "$cores" "$py" bench/torch_update.py "$threads" "$ref" \
        | sed "s/}\$/, \"round\": $round, \"for\": \"$method\"}/" >> "$out"
    done
  done
done
cat "$out"
python3 - "$out" <<'PY'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1])]
best = {}
for r in rows:
    if r["bench"] == "update":
        key = (r["threads"], r["method"], r["knn"])
        best[key] = min(best.get(key, r), r, key=lambda x: x["ms_per_update"])
torch = {}
for r in rows:
    if r["bench"] == "torch-update":
        key = (r["threads"], r["variant"])
        torch[key] = min(torch.get(key, r["ms_per_update"]), r["ms_per_update"])
print("threads | method (k-NN) | acssil ms | PyTorch ms (DEX code's method) | ratio")
for (threads, method, knn), r in best.items():
    knn_note = f" ({knn}, k-NN {r['knn_ms_per_update']:.2f})" if r["knn_ms_per_update"] > 0 else ""
    ref = r["counterpart"]
    ms, ref_ms = r["ms_per_update"], torch[(threads, ref)]
    print(f"{threads} | {method}{knn_note} | {ms:.2f} | {ref_ms:.2f} ({ref}) | {ms / ref_ms:.2f}x")
PY
