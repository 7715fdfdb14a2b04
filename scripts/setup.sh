#!/usr/bin/env bash
# Installs, idempotently, everything a fresh machine of this kind lacks to build, run and test
# acssil: the wasm32 target, wasm-bindgen-cli at Cargo.lock's wasm-bindgen version, Debian's
# chromium, chromium-driver, slurm-wlm and munge, numpy, safetensors, gymnasium, classic gym
# 0.15.6 and maturin, rustfmt and clippy, and the npm packages.
# Only crates.io, Debian, PyPI and npm are used.
set -euo pipefail
cd "$(dirname "$0")/.."

log() { printf '[setup] %s\n' "$*"; }

# The test command checks formatting and lints.
for component in rustfmt clippy; do
  if ! rustup component list --installed | grep -q "^$component"; then
    log "adding rust component $component"
    rustup component add "$component"
  fi
done

if ! rustup target list --installed | grep -qx wasm32-unknown-unknown; then
  log "adding rust target wasm32-unknown-unknown"
  rustup target add wasm32-unknown-unknown
fi

# The CLI must match the wasm-bindgen crate exactly, or the test runner refuses the module.
wb_version=$(awk '/^name = "wasm-bindgen"$/ {getline; gsub(/version = |"/, ""); print; exit}' Cargo.lock)
if [ -z "$wb_version" ]; then
  echo "[setup] could not read the wasm-bindgen version from Cargo.lock" >&2
  exit 1
fi
if ! command -v wasm-bindgen >/dev/null || [ "$(wasm-bindgen --version | awk '{print $2}')" != "$wb_version" ]; then
  log "installing wasm-bindgen-cli $wb_version (a few minutes)"
  # Not --locked: one of its pinned dependencies is missing from this registry.
  cargo install wasm-bindgen-cli --version "$wb_version"
fi

if ! command -v chromium >/dev/null || ! command -v chromedriver >/dev/null; then
  log "installing Debian's chromium and chromium-driver"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq chromium chromium-driver >/dev/null
fi

# The sweep's Slurm test starts a one-node cluster (tests/slurm/cluster.sh).
if ! command -v sbatch >/dev/null || ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
  log "installing Debian's slurm-wlm and munge"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq slurm-wlm munge >/dev/null
fi

# The Python tests (tests/python) need numpy and safetensors; the Python package (python/) is
# built by maturin and runs on gymnasium; its SurRoL drop-in (acssil.surrol) on classic gym,
# pinned to 0.15.6, the version SurRoL and the DEX code were written for (built from its sdist).
if ! python3 -c "import numpy, safetensors, gymnasium, maturin; import gym; assert gym.__version__ == '0.15.6'" 2>/dev/null; then
  log "installing numpy, safetensors, gymnasium, gym 0.15.6 and maturin from PyPI"
  python3 -m pip install --quiet --disable-pip-version-check --root-user-action=ignore numpy safetensors gymnasium "gym==0.15.6" maturin
fi

if [ -f package-lock.json ]; then
  npm ci --no-audit --no-fund --loglevel=error
else
  npm install --no-audit --no-fund --loglevel=error
fi
log "done"
