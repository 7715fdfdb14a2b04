#!/usr/bin/env bash
# Every checkpoint of a DEX-code run on SurRoL, imported as our policy file and recorded in
# SurRoL (50 episodes, closed loop), for the transfer and rank-agreement measurements
# (scripts/fidelity/transfer.py). Waits for checkpoints while the run goes on, until its
# last one (150K steps: weights_ep3000.pth) is done.
#
#   SURROL_PYTHON=/path/to/surrol-venv/bin/python scripts/fidelity/checkpoints.sh \
#       /path/to/DEX/exp_local/NeedlePick-v0/DEX/d100/s1 needle-pick dex-surrol-s1
#
# Writes results/reference/policies-surrol/<task>/<name>-step<N>.safetensors (imported with
# `python3 -m acssil.surrol import-policy`, our package's Python) and
# results/reference/fidelity/<task>/policy-<name>-step<N>.safetensors (SurRoL's rollouts).
set -euo pipefail
cd "$(dirname "$0")/../.."
run=$1 task=$2 name=$3
last=${LAST_EPISODE:-3000}
surrol_python=${SURROL_PYTHON:?set SURROL_PYTHON to the python of a SurRoL venv}
policies=results/reference/policies-surrol/$task
mkdir -p "$policies"
while :; do
  for ckpt in "$run"/model/weights_ep*.pth; do
    [ -e "$ckpt" ] || continue
    ep=${ckpt##*weights_ep}; ep=${ep%.pth}
    step=$((ep * 50))
    policy=$policies/$name-step$step.safetensors
    recording=results/reference/fidelity/$task/policy-$name-step$step.safetensors
    [ -e "$recording" ] && continue
    sleep 5 # a checkpoint being written
    python3 -m acssil.surrol import-policy "$ckpt" --task "$task" --out "$policy" --method "$name"
    OMP_NUM_THREADS=1 "$surrol_python" scripts/fidelity/record_surrol.py "$task" \
      --kinds "policy:$name-step$step=$policy" --episodes 50 --out results/reference/fidelity 2>&1 | grep '^{' || true
    [ "$ep" -ge "$last" ] && exit 0
  done
  sleep 60
done
