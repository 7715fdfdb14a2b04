#!/usr/bin/env bash
# Coverage-guided fuzzing of every loader (fuzz/src/lib.rs) with libFuzzer, on the stable
# toolchain: the binaries are built with LLVM's sanitizer-coverage passes (stable codegen
# flags; no sanitizer runtime, so no nightly), seeded with fuzz/seeds and the shipped files.
# Usage: scripts/fuzz.sh [SECONDS per harness, default 60] [HARNESS...]
# Prints, per harness, the inputs tried and the crashes found; a crash's input is kept under
# fuzz/artifacts/<harness>/ (replay it with the binary, then add it to fuzz/regressions/).
# Exit status 1 when any harness crashed.
set -euo pipefail
cd "$(dirname "$0")/.."
seconds=${1:-60}
shift || true
targets=("$@")
[ ${#targets[@]} -gt 0 ] || targets=(demos policy checkpoint config set grid web_drop record start)

target_dir="${CARGO_TARGET_DIR:-$HOME/.cache/acssil-target}"
# The dev profile's optimised dependencies, exactly as the native tests build them: the same
# workspace-wide feature resolution (--workspace, then only the harnesses), so they are shared
# rather than built a second time. Our crates go through the wrapper, which instruments them,
# at opt-level 3 without debug info: settings that also give them their own artifacts beside
# the tests' uninstrumented ones.
bins=()
for t in "${targets[@]}"; do bins+=(--bin "$t"); done
RUSTC_WORKSPACE_WRAPPER="$PWD/scripts/fuzz-rustc.sh" CARGO_PROFILE_DEV_OPT_LEVEL=3 CARGO_PROFILE_DEV_DEBUG=false \
  CARGO_TARGET_DIR="$target_dir" cargo build --quiet --workspace --features acssil-fuzz/libfuzzer "${bins[@]}"
corpus_root="$target_dir/fuzz/corpus"

shipped() {
  case $1 in
    demos) ls assets/demos/*.safetensors ;;
    policy) ls assets/policies/*.safetensors ;;
    # Not the shipped demos: playing one back first replays the expert over all 100 episodes
    # to find their seeds (a second per input); fuzz/seeds has a one-episode file.
    web_drop) ls assets/policies/needle-pick.safetensors ;;
  esac
}

failed=0
for t in "${targets[@]}"; do
  corpus="$corpus_root/$t"
  artifacts="fuzz/artifacts/$t"
  mkdir -p "$corpus" "$artifacts"
  cp -n fuzz/seeds/"$t"/* "$corpus"/
  for f in $(shipped "$t"); do cp -n "$f" "$corpus/shipped-$(basename "$f")"; done
  log="$target_dir/fuzz/$t.log"
  # -rss_limit_mb catches an allocation a header talks it into; -timeout a hang.
  if "$target_dir/debug/$t" -max_total_time="$seconds" -rss_limit_mb=2048 -timeout=20 \
      -print_final_stats=1 -artifact_prefix="$artifacts/" "$corpus" > "$log" 2>&1; then
    status="no crash"
  else
    status="CRASH (see $log; input under $artifacts/)"
    failed=1
  fi
  runs=$(awk '/stat::number_of_executed_units/ {print $NF}' "$log" | tail -1)
  cov=$(grep -aoE 'cov: [0-9]+' "$log" | tail -1 | awk '{print $2}')
  echo "fuzz $t: ${runs:-0} inputs in ${seconds} s, coverage ${cov:-?} edges, $status"
done
rmdir fuzz/artifacts/* 2>/dev/null || true
rmdir fuzz/artifacts 2>/dev/null || true
exit $failed
