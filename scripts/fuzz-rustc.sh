#!/usr/bin/env bash
# RUSTC_WORKSPACE_WRAPPER of scripts/fuzz.sh: cargo runs the workspace's own crates through
# it (never a dependency), and it adds LLVM's sanitizer-coverage passes to them. Only our code
# is instrumented, so the dependencies are the native tests' build, shared instead of built
# a second time.
rustc=$1
shift
# A build script runs at build time, without libFuzzer's runtime to link against.
for arg in "$@"; do
  [ "$arg" = build_script_build ] && exec "$rustc" "$@"
done
exec "$rustc" "$@" -Cpasses=sancov-module -Cllvm-args=-sanitizer-coverage-level=4 \
  -Cllvm-args=-sanitizer-coverage-inline-8bit-counters -Cllvm-args=-sanitizer-coverage-pc-table \
  -Cllvm-args=-sanitizer-coverage-trace-compares --cfg fuzzing
