#!/usr/bin/env bash
# Builds the wasm playground into web/pkg (cargo + wasm-bindgen; no wasm-opt, see
# ../shared/spec/toolchain.md).
set -euo pipefail
cd "$(dirname "$0")/.."
target_dir=${CARGO_TARGET_DIR:-target}
cargo build --release -p acssil-web --target wasm32-unknown-unknown
wasm-bindgen --target web --out-dir web/pkg --remove-name-section --remove-producers-section \
  "$target_dir/wasm32-unknown-unknown/release/acssil_web.wasm"
echo "built web/pkg"
