#!/usr/bin/env bash
# The keyboard study on one GPU, run inside experiments/device_job.sh. Each run trains one variant
# with the `gpu` preset, evaluates it with DDIM-10 every 50 epochs and at the end with one
# compiled program, and writes runs/.../curve.json (and each point's results.json) as it goes.
#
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
#       several `long` runs side by side on the one GPU, each logged to runs/long_<spec>[_tilt<T>].log
#       and interrupted (so checkpointed, to be resumed by the same call later) at the Unix time UNTIL.
#       The demonstrations must be collected first (two runs would collect them at once).
set -uo pipefail
mode=$1
tilt=$(printf %g "${GLOBAL_CAMERA_TILT:-0}")
tilted=""
[ "$tilt" != 0 ] && tilted="_tilt${tilt}"
if [ "$mode" = long ]; then
  epochs=$2 variant=${3:-tfdp} batch=${4:-256} limit=${5:-270}
  shift $(($# < 5 ? $# : 5))
  curve=$(seq -s, 50 50 $((epochs - 1)))
  run="runs/keyboard_gpu_${variant}_b${batch}_${epochs}ep"
  for assignment in "$@"; do
    name=${assignment%%=*}
    run="${run}_${name##*.}${assignment#*=}"
  done
  run="${run}${tilted}"
  resume=""
  [ -e "$run/training_data.json" ] && resume=--resume
  export XLA_PYTHON_CLIENT_PREALLOCATE=false
  exec python -m experiments.train --task keyboard --preset gpu --variant "$variant" --epochs "$epochs" \
    --batch-size "$batch" ${curve:+--eval-epochs "$curve"} --eval-seeds "${EVAL_SEEDS:-0-23}" --eval-max-steps "$limit" \
    --global-camera-tilt "$tilt" --checkpoint-every 1000000 --out "$run" $resume ${1:+--set "$@"}
fi
if [ "$mode" = parallel ]; then
  until=$2; shift 2
  left=$((until - $(date +%s)))
  [ "$left" -gt 0 ] || { echo "$0: UNTIL ($until) has passed" >&2; exit 2; }
  . "$(dirname "$0")/wait_all.sh"
  pids=() names=()
  for spec in "$@"; do
    timeout -s INT "$left" bash "$0" long $spec > "runs/long_${spec// /_}${tilted}.log" 2>&1 &
    pids+=($!) names+=("$spec")
  done
  wait_all
  exit
fi
echo "usage: $0 long EPOCHS [VARIANT [BATCH [LIMIT [FIELD=VALUE ...]]]] | parallel UNTIL SPEC..." >&2
exit 2
