#!/usr/bin/env bash
# Every test: the native workspace tests, the core build for wasm32, and the web crate's
# tests in headless Chromium. Ends with one summed "N passed, N failed" line.
set -uo pipefail
cd "$(dirname "$0")/.."

logs=$(mktemp -d)
status=0
run() {
  local name=$1; shift
  echo "== $name: $*"
  "$@" 2>&1 | tee "$logs/$name.log"
  local rc=${PIPESTATUS[0]}
  if [ "$rc" -ne 0 ]; then
    echo "== $name failed (exit $rc)"
    status=1
  fi
}

run native cargo test --workspace
# Debug info only bloats the wasm test module (and slows wasm-bindgen); both wasm steps use
# the same settings so the second reuses the first's build of core.
export CARGO_PROFILE_DEV_DEBUG=false
run wasm-build cargo build -p acssil-core --target wasm32-unknown-unknown
CHROMEDRIVER=${CHROMEDRIVER:-/usr/bin/chromedriver} \
  run browser cargo test -p acssil-web --target wasm32-unknown-unknown

read -r passed failed < <(cat "$logs"/*.log | awk '/^test result: / {p += $4; f += $6} END {print p + 0, f + 0}')
browser_ran=$(grep -c '^test result: ok\. [1-9]' "$logs/browser.log" || true)
if [ "${browser_ran:-0}" -eq 0 ]; then
  echo "== no browser test ran"
  status=1
fi
echo "${passed:-0} passed, ${failed:-0} failed"
exit $status
