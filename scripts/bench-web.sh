#!/usr/bin/env bash
# The playground's speed: frames per second at 1280x720 in headless Chromium's software WebGL2,
# and env steps/s in wasm against native (the same loop, `time_episodes`, expert with resets),
# both measured in this run on this machine. Prints one JSON line per task with the ratio.
set -euo pipefail
cd "$(dirname "$0")/.."
target_dir=${CARGO_TARGET_DIR:-target}
bash scripts/build-web.sh >/dev/null
cargo build --release -q -p acssil-trainer
web=$(node tests/e2e/playground.mjs --bench | tail -1)
echo "$web"
"$target_dir/release/acssil" bench env --episodes 100 --json | python3 -c '
import json, sys
web = json.loads(sys.argv[1])["wasm_steps_per_s_with_reset"]
for line in sys.stdin:
    r = json.loads(line)
    if r["policy"] != "expert":
        continue
    native = r["steps_per_s_with_reset"]
    print(json.dumps({"task": r["task"], "wasm_steps_per_s": web[r["task"]], "native_steps_per_s": native,
                      "wasm_over_native": round(web[r["task"]] / native, 2)}))
' "$web"
