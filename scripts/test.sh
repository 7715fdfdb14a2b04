#!/usr/bin/env bash
# Every test: formatting and lints (rustfmt; clippy, warnings as errors, on every build), the
# native workspace tests, the Python package's tests (Gymnasium's env checker among them), a
# few seconds of fuzzing per loader, the core build for wasm32, the web crate's tests in
# headless Chromium, and the playground end to end (playwright-core driving Debian's
# Chromium). Ends with one summed "N passed, N failed" line.
set -uo pipefail
cd "$(dirname "$0")/.."

logs=$(mktemp -d)
# The tests' scratch folders go to one temporary folder, removed at the end.
TMPDIR=$(mktemp -d)
# Open to the munge user that the sweep test's one-node Slurm runs as (mktemp makes it 0700).
chmod 755 "$TMPDIR"
export TMPDIR
trap 'rm -rf "$TMPDIR"' EXIT
status=0
# Each step's wall time, printed at the end: which step a slow (e.g. cold-cache) run spent on.
timings=()
run() {
  local name=$1; shift
  echo "== $name: $*"
  local start=$SECONDS
  "$@" 2>&1 | tee "$logs/$name.log"
  local rc=${PIPESTATUS[0]}
  timings+=("$name $((SECONDS - start))s")
  if [ "$rc" -ne 0 ]; then
    echo "== $name failed (exit $rc)"
    status=1
  fi
}

run fmt cargo fmt --all --check
# Every relative link and #anchor of README.md, docs/ and results/README.md resolves.
run links python3 tests/links.py
# Clippy lints our crates while the builds below compile them: clippy-driver as cargo's
# workspace wrapper, which is how `cargo clippy` itself runs it, with its arguments in
# CLIPPY_ARGS. A separate `cargo clippy` type-checked every dependency a second time (check
# artifacts are not build artifacts): 7 of a cold run's 20 minutes. Every cargo step below
# builds through it, so they share one fingerprint of our crates; warnings are errors.
export RUSTC_WORKSPACE_WRAPPER="${CLIPPY_DRIVER:-clippy-driver}"
export CLIPPY_ARGS="-D__CLIPPY_HACKERY__warnings__CLIPPY_HACKERY__"
run native cargo test --workspace
# The Python package, built by maturin and installed, then Gymnasium's checker and the rest.
# Built in the dev profile, so that it reuses the native tests' build of core and its
# dependencies instead of a release build of its own (minutes on a cold cache).
MATURIN_PEP517_ARGS="--profile dev" \
  run python-install python3 -m pip install --quiet --disable-pip-version-check --root-user-action=ignore \
  --no-build-isolation ./python
run python python3 tests/python/test_gym.py "${CARGO_TARGET_DIR:-target}/debug/acssil"
run python-surrol python3 tests/python/test_surrol.py "${CARGO_TARGET_DIR:-target}/debug/acssil"
# A bounded libFuzzer run of every loader's harness (scripts/fuzz.sh SECONDS for longer).
run fuzz bash scripts/fuzz.sh 5
# Debug info only bloats the wasm test module (and slows wasm-bindgen); every wasm step uses
# the same settings so that they share one build. Core builds for wasm32 together with the
# playground: built alone, core resolves wasm-bindgen, bytemuck and hashbrown with fewer
# features than the playground's tree, and every crate above them would be built twice.
export CARGO_PROFILE_DEV_DEBUG=false
run wasm-build cargo build -p acssil-core -p acssil-web --target wasm32-unknown-unknown
CHROMEDRIVER=${CHROMEDRIVER:-/usr/bin/chromedriver} \
  run browser cargo test -p acssil-web --target wasm32-unknown-unknown
# The page runs the unoptimised build (dependencies optimised), which shares the browser
# tests' artifacts; `npm start` serves the release build.
run web-build bash scripts/build-web.sh --dev
run e2e node tests/e2e/playground.mjs

read -r passed failed < <(cat "$logs"/*.log | awk '/^test result: / {p += $4; f += $6} END {print p + 0, f + 0}')
for suite in browser e2e; do
  if ! grep -q '^test result: ok\. [1-9]' "$logs/$suite.log"; then
    echo "== no $suite test passed"
    status=1
  fi
done
echo "== times: $(IFS=,; echo "${timings[*]}" | sed 's/,/, /g')"
echo "${passed:-0} passed, ${failed:-0} failed"
exit $status
