#!/usr/bin/env bash
# The keyboard study on one GPU, run inside experiments/device_job.sh once the demonstrations are
# collected into data/keyboard_128px_seed0. The recipe, grid and variants runs train for 150 epochs
# at batch 256 (AdamW 3e-4, the paper's 500 warm-up steps, 4 executed actions), evaluate 24 seeds
# with DDIM-10 at 50, 100 and 150 epochs with one compiled program, and write
# runs/.../curve.json (and each point's results.json) as they go. Runs started together share the
# GPU.
#
#   bash experiments/keyboard_gpu.sh recipe CROP FLOOR
#       TF-DP with the paper's networks (bfloat16) and crop fraction CROP, field floor FLOOR, into
#       runs/replicate_keyboard_paper/tfdp; beside it the overfit check: TF-DP with the 'quick'
#       networks trained for 1500 epochs on the 2 demonstrations in data/keyboard_64px_overfit2
#       (collected on the CPU and carried), then evaluated closed loop from their own scenes.
#   bash experiments/keyboard_gpu.sh grid CROP FLOOR
#       the quick-network grid alone, beside quick-network DP and TF-DP (trace) at CROP / FLOOR:
#       what a few minutes of GPU can say about the settings and about the variants.
#   bash experiments/keyboard_gpu.sh variants CROP FLOOR dp,dp_histact,tfdp_trace
#       the other variants with the paper's networks and the same settings, side by side, into
#       runs/replicate_keyboard_paper/<variant> (where experiments.replicate finds them).
#   bash experiments/keyboard_gpu.sh long EPOCHS [VARIANT [BATCH [LIMIT [FIELD=VALUE ...]]]]
#       one variant (default tfdp) with the 'gpu' preset (tfdp_jax.presets) at batch BATCH
#       (default 256) for EPOCHS epochs, evaluated over 24 seeds (or the seeds in $EVAL_SEEDS,
#       e.g. 0-47) every 50 epochs and at the end with a time limit of LIMIT control steps
#       (default 270, 1.5 times the task's 180: the episodes' step counts give the success within
#       180 from the same rollouts), into
#       runs/keyboard_gpu_<variant>_b<BATCH>_<EPOCHS>ep, with the preset's fields changed by any
#       FIELD=VALUE given (`experiments.train --set`, e.g. policy.horizon=16) and the values
#       appended to the folder's name (..._200ep_horizon16). With $GLOBAL_CAMERA_TILT (degrees) its
#       demonstrations and evaluations see the global camera tilted that much
#       (`experiments.train --global-camera-tilt`, folder ..._tilt45). A run folder that exists is
#       resumed, so a run cut off by `timeout -s INT` (which checkpoints it) goes on in the next job.
#   bash experiments/keyboard_gpu.sh parallel UNTIL 'EPOCHS VARIANT BATCH LIMIT [FIELD=VALUE ...]' ...
#       several `long` runs side by side on the one GPU, each logged to runs/long_<spec>.log and
#       interrupted (so checkpointed, to be resumed by the same call later) at the Unix time UNTIL.
#       The demonstrations must be collected first (two runs would collect them at once).
set -uo pipefail
mode=$1
if [ "$mode" = long ]; then
  epochs=$2 variant=${3:-tfdp} batch=${4:-256} limit=${5:-270}
  shift $(($# < 5 ? $# : 5))
  curve=$(seq -s, 50 50 $((epochs - 1)))
  run="runs/keyboard_gpu_${variant}_b${batch}_${epochs}ep"
  for assignment in "$@"; do
    name=${assignment%%=*}
    run="${run}_${name##*.}${assignment#*=}"
  done
  tilt=${GLOBAL_CAMERA_TILT:-0}
  [ "$tilt" != 0 ] && run="${run}_tilt${tilt}"
  resume=""
  [ -e "$run/training_data.json" ] && resume=--resume
  export XLA_PYTHON_CLIENT_PREALLOCATE=false
  exec python -m experiments.train --task keyboard --preset gpu --variant "$variant" --epochs "$epochs" \
    --batch-size "$batch" ${curve:+--eval-epochs "$curve"} --eval-seeds "${EVAL_SEEDS:-0-23}" --eval-max-steps "$limit" \
    --global-camera-tilt "$tilt" --checkpoint-every 1000000 --out "$run" $resume ${1:+--set "$@"}
fi
if [ "$mode" = parallel ]; then
  until=$2; shift 2
  for spec in "$@"; do
    timeout -s INT $((until - $(date +%s))) bash "$0" long $spec > "runs/long_${spec// /_}.log" 2>&1 &
  done
  wait
  exit
fi
crop=$2 floor=$3
common="--task keyboard --image-size 128 --batch-size 256 --learning-rate 3e-4 --epochs 150
  --eval-epochs 50,100 --eval-seeds 0-23 --eval-sampler ddim --checkpoint-every 1000000
  --log-every 50 --crop-fraction $crop --field-floor $floor"
paper="$common --preset paper --dtype bfloat16"
export XLA_PYTHON_CLIENT_PREALLOCATE=false

quick_grid() {
    for grid_crop in 0.9 1.0; do
      for grid_floor in 0.0 0.3; do
        name="quick_crop${grid_crop}_floor${grid_floor}"
        python -m experiments.train $common --preset quick --variant tfdp --crop-fraction "$grid_crop" \
          --field-floor "$grid_floor" --out "runs/grid/$name" > "runs/grid_$name.log" 2>&1 &
      done
    done
}

overfit() {
    local run=runs/overfit2_gpu
    python -m experiments.train --data data/keyboard_64px_overfit2 --preset quick --variant tfdp \
      --epochs 1500 --batch-size 64 --learning-rate 1e-3 --log-every 200 --checkpoint-every 1000000 \
      --out $run > runs/overfit2_gpu.log 2>&1 &&
    python -m experiments.evaluate --checkpoint $run --demos data/keyboard_64px_overfit2 --eval-seeds 0-1 \
      --out $run/eval_demos >> runs/overfit2_gpu.log 2>&1
}

case $mode in
  recipe)
    python -m experiments.train $paper --variant tfdp --out runs/replicate_keyboard_paper/tfdp &
    overfit &
    ;;
  grid)
    quick_grid
    for variant in dp tfdp_trace; do
      python -m experiments.train $common --preset quick --variant "$variant" \
        --out "runs/grid/quick_${variant}_crop${crop}_floor${floor}" > "runs/grid_quick_$variant.log" 2>&1 &
    done
    ;;
  variants)
    for variant in ${4//,/ }; do
      python -m experiments.train $paper --variant "$variant" --out "runs/replicate_keyboard_paper/$variant" \
        > "runs/paper_$variant.log" 2>&1 &
    done
    ;;
  *) echo "usage: $0 recipe|grid|variants CROP FLOOR [VARIANTS] | long EPOCHS [VARIANT [BATCH [LIMIT [FIELD=VALUE ...]]]] | parallel UNTIL SPEC..." >&2; exit 2 ;;
esac
wait
