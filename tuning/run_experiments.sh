#!/usr/bin/env bash
# The committed tuning results under experiments/tuning/: what this writes (docs/tuning.md, Results).
set -euo pipefail
cd "$(dirname "$0")/.."
mkdir -p experiments/tuning

tune() {  # tune OUT ARGS...: one run, its printed tables kept as OUT/heldout.txt, checkpoints dropped
  local out=experiments/tuning/$1
  shift
  python -m legjax.tune "$@" --out "$out" --force | tee "$out.table.txt"
  mv "$out.table.txt" "$out/heldout.txt"
  rm -f "$out"/checkpoint-*.json
}

# The main job since issue 24: sp in the realistic scenario family, its inner loop (smc alone, the
# same family, torque limit and force sensing) tuned first into sp_realistic/smc/ and set beside it
# (docs/tuning.md, "The realistic world"); smc_realistic is that smc run on its own, with its own
# held-out record (the same gains).
tune sp_realistic --scheme sp
tune smc_realistic --scheme smc --scenario realistic --force-sensor lowpass --force-law integral --force-reference matched \
  --force-samples regular --command-scaling on --force-decoupling on --saturation 200 \
  --batch 8 --weights 0.25,1,1,1,30 --steps 50 --short-steps 35 --patience 8 --test 256 --no-adversary
python tuning/feedback_ablation.py experiments/tuning/sp_realistic/gains.json --smc experiments/tuning/sp_realistic/smc/gains.json \
  --out experiments/tuning/sp_realistic/feedback_ablation.json

# The paper's scenario (the defaults before issue 24; sp's spelled out, since its defaults changed).
PAPER_SP=(--scenario paper --mismatch 0.2 --z0-mode absolute --force-law proportional --smith-filter off --weights 1,1,1
          --force-reference direct --command-scaling off --force-decoupling off
          --test 16 --steps 80 --short-steps 40 --patience 15 --reference-feedforward off --inner-first off)
for scheme in smc ladrc; do
  tune "$scheme" --scheme "$scheme"
done
tune sp --scheme sp "${PAPER_SP[@]}"
# The main job's gains under ±20 % plant mismatch with the model predictor, 64 draws, with plots.
python -m legjax.mc --scheme sp --gains experiments/tuning/sp/gains.json --predictor model --force-sensor lowpass \
  --mismatch 0.2 --n 64 --out experiments/tuning/sp/mismatch --force --quiet
# The risk-averse aggregate: CVaR over the worst quarter of the training rollouts instead of the mean.
tune sp_cvar --scheme sp "${PAPER_SP[@]}" --aggregate cvar:0.25
# K_f under both force sensors: the same job trained with the paper's ideal (algebraic) sensing.
tune sp_ideal_force --scheme sp "${PAPER_SP[@]}" --force-sensor ideal
# The paper's structure (N = 4, the predictor outputs S'(θ̂1): k_pv left at 0) with the same search.
tune sp_paper_structure --scheme sp "${PAPER_SP[@]}" --order 4 --tune omega_o,omega_c,b0,Kp,Kf,Delta,k_ff,z0
# The receding-horizon MPC (not in the paper), the fair MPC baseline of claim C1.
tune rhmpc --scheme rhmpc
# smc at rhmpc's budget: ±200 N·m and the lowpass force sensor (issue 27), then the two side by side.
tune smc_saturated --scheme smc --saturation 200 --force-sensor lowpass
python -m experiments.rhmpc_vs_smc
# The paper's claim on tuned gains: LADRC-SMC (N = 4, sensor) with the 2 s delay and no predictor.
tune ladrc4 --scheme ladrc4
