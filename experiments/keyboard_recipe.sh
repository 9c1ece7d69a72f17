#!/usr/bin/env bash
# The keyboard recipe study on one GPU (run inside experiments/device_job.sh, after the
# demonstrations are collected into data/keyboard_128px_seed0):
#   - TF-DP with the paper's networks at 150 epochs, learning curve at 50 / 100 / 150 epochs;
#   - beside it, the same TF-DP with the CPU-sized 'quick' networks in a 2 x 2 grid of the two
#     settings under test (random-crop fraction 0.9 / 1.0, field floor 0 / 0.3), each with its
#     learning curve: cheap (~1/10 of a paper step each), so the grid says which setting matters.
# Every run evaluates 24 seeds with DDIM-10 and writes runs/<name>/curve.json as it goes.
#
#   bash experiments/keyboard_recipe.sh PAPER_CROP PAPER_FLOOR
set -uo pipefail
paper_crop=${1:-1.0} paper_floor=${2:-0.3}
common="--task keyboard --image-size 128 --variant tfdp --batch-size 256 --learning-rate 3e-4
  --epochs 150 --eval-epochs 50,100 --eval-seeds 0-23 --eval-sampler ddim
  --checkpoint-every 1000000 --log-every 50"
export XLA_PYTHON_CLIENT_PREALLOCATE=false

python -m experiments.train $common --preset paper --dtype bfloat16 \
  --crop-fraction "$paper_crop" --field-floor "$paper_floor" \
  --out "runs/kb_tfdp_paper_crop${paper_crop}_floor${paper_floor}" &
for crop in 0.9 1.0; do
  for floor in 0.0 0.3; do
    python -m experiments.train $common --preset quick --crop-fraction "$crop" --field-floor "$floor" \
      --out "runs/kb_tfdp_quick_crop${crop}_floor${floor}" > "runs/quick_crop${crop}_floor${floor}.log" 2>&1 &
  done
done
wait
