#!/usr/bin/env bash
# Builds the wasm playground into web/pkg (cargo + wasm-bindgen; no wasm-opt, see
# ../shared/spec/toolchain.md). `--dev` builds the unoptimised profile (dependencies are still
# optimised), which the end-to-end test uses to share the browser tests' build.
set -euo pipefail
cd "$(dirname "$0")/.."
target_dir=${CARGO_TARGET_DIR:-target}
profile=release
if [ "${1:-}" = "--dev" ]; then
  profile=debug
  CARGO_PROFILE_DEV_DEBUG=false cargo build -p acssil-web --target wasm32-unknown-unknown
else
  cargo build --release -p acssil-web --target wasm32-unknown-unknown
fi
wasm-bindgen --target web --out-dir web/pkg --remove-name-section --remove-producers-section \
  "$target_dir/wasm32-unknown-unknown/$profile/acssil_web.wasm"
echo "built web/pkg ($profile)"
