#!/usr/bin/env bash
# Times acssil's updates and the PyTorch equivalents in one run, on the same core, and
# prints the ratios. Needs a PyTorch venv outside the repo (TORCH_PY, default
# ~/.venvs/torch/bin/python); never part of the tests.
set -euo pipefail
cd "$(dirname "$0")/.."
py=${TORCH_PY:-$HOME/.venvs/torch/bin/python}
cargo build --release -q -p acssil-trainer
out=$(mktemp)
for threads in 1 2; do
  RAYON_NUM_THREADS=$threads taskset -c 0-$((threads - 1)) target/release/acssil bench update --json | grep '"update"' >> "$out"
  RAYON_NUM_THREADS=$threads taskset -c 0-$((threads - 1)) target/release/acssil bench update --json --method ac-ssil \
    --set 'ssil.knn="gemm"' | grep '"update"' >> "$out"
  taskset -c 0-$((threads - 1)) "$py" bench/torch_update.py "$threads" >> "$out"
done
cat "$out"
python3 - "$out" <<'PY'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1])]
for t in (1, 2):
    ours = {(r["method"], r["knn"]): r["ms_per_update"] for r in rows if r["bench"] == "update" and r["threads"] == t}
    torch = {r["variant"]: r["ms_per_update"] for r in rows if r["bench"] == "torch-update" and r["threads"] == t}
    base = ours[("base-ac", "kd-tree")]
    print(f"{t} thread(s): base-ac {base:.2f} ms vs torch ddpg {torch['ddpg']:.2f} ms = {base / torch['ddpg']:.2f}x")
    for knn in ("kd-tree", "gemm"):
        ms = ours[("ac-ssil", knn)]
        print(f"  ac-ssil (k-NN {knn}) {ms:.2f} ms vs torch dex {torch['dex']:.2f} ms = {ms / torch['dex']:.2f}x")
PY
