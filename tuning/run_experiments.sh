#!/usr/bin/env bash
# Tune smc, ladrc and sp with the defaults; the results under experiments/tuning/ are what this writes.
set -euo pipefail
cd "$(dirname "$0")/.."
mkdir -p experiments/tuning
for scheme in smc ladrc sp; do
  out=experiments/tuning/$scheme
  python -m legjax.tune --scheme "$scheme" --out "$out" --force | tee "$out.table.txt"
  mv "$out.table.txt" "$out/heldout.txt"
  rm -f "$out"/checkpoint-*.json
done
