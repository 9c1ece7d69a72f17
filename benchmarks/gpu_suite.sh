#!/usr/bin/env bash
# The single-GPU measurements, in parts that each fit one 10-minute device call (kernels and eval
# need the MuJoCo wheels installed first):
#
#   bash benchmarks/gpu_suite.sh OUT kernels   # field, infer and sim benches
#   bash benchmarks/gpu_suite.sh OUT train     # train_bench: 4 variants, batch 32/256, f32/bf16
#   bash benchmarks/gpu_suite.sh OUT short     # about 9 minutes: the UNet's convolutions as XLA's
#                                              # vs as matmuls (conv_bench: a DDIM-10 loop and a
#                                              # batch-256 forward+backward), the FiLM change
#                                              # (film_bench), DDIM-10 chunk latency (bfloat16
#                                              # weights cast once and at every step), the field
#                                              # at batch 256
#   bash benchmarks/gpu_suite.sh OUT profile   # about 5 minutes: where a chunk's and a train
#                                              # step's device time goes, dp and tfdp (profile_bench)
#   bash benchmarks/gpu_suite.sh OUT latency   # about 9 minutes: short's benches but conv_bench,
#                                              # then the profile of tfdp alone (for a call with
#                                              # less time)
#   bash benchmarks/gpu_suite.sh OUT chunks    # about 6 minutes: chunk latency of dp and tfdp for
#                                              # DDIM-10, DDPM-100 and flow-10, float32 and bfloat16,
#                                              # with the UNet's convolutions as XLA's and as matmuls
#   bash benchmarks/gpu_suite.sh OUT eval      # about 5 minutes: closed-loop evaluation episodes/s
#                                              # at 24 and 256 seeds (eval_bench)
#   bash benchmarks/gpu_suite.sh OUT graphs    # about 6 minutes: tfdp's DDIM-10 chunk latency,
#                                              # its loop and unrolled (--unroll 1 10), with XLA's
#                                              # command buffers (CUDA graphs) as by default, off,
#                                              # and over loops too
#
# Each bench writes OUT/<bench>_<config>.json (the card's name inside) and its log beside it;
# a bench that overruns its time slot is stopped and the next one runs.
set -u
out=${1:?usage: gpu_suite.sh OUT kernels|train|short|profile|latency|chunks|eval|graphs}
part=${2:?usage: gpu_suite.sh OUT kernels|train|short|profile|latency|chunks|eval|graphs}
mkdir -p "$out"
export PYTHONUNBUFFERED=1

COMMAND_BUFFER_LOOPS=FUSION,CUBLAS,CUBLASLT,CUDNN,CUSTOM_CALL,WHILE,CONDITIONAL
# XLA's command buffer kinds: its usual ones and the loops' and branches' (the denoising loop is a
# while loop: with WHILE one CUDA graph runs every step, without it each step's kernels launch)

bench() {  # bench SECONDS NAME MODULE ARGS...
  local seconds=$1 name=$2 module=$3
  shift 3
  echo "== $name ($seconds s max): python -m benchmarks.$module $*"
  timeout "$seconds" python -m "benchmarks.$module" "$@" --json "$out/$name.json" 2>&1 \
    | grep -v -e '^Failed to import \(mujoco_\)\?warp' | tee "$out/$name.log"
}

latency_benches() {  # short's benches but conv_bench: the first part of latency
  bench 70 film_gpu film_bench --presets paper --samplers ddim
  bench 190 infer_gpu_ddim infer_bench --variants dp tfdp --samplers ddim --dtypes float32 bfloat16 --cast-every-step
  bench 90 field_gpu_b256 field_bench --sizes 128 --points 1000 --batches 256
}

case $part in
  kernels)
    bench 120 field_gpu field_bench --sizes 128 --points 300 1000 --batches 1 256
    bench 240 infer_gpu infer_bench --variants dp tfdp --samplers ddpm flow --dtypes bfloat16 float32
    bench 200 sim_gpu sim_bench --batches 1,64,1024 --steps 10
    ;;
  short)
    bench 180 conv_gpu conv_bench --preset gpu --parts chunk train --batch 256 --dtype bfloat16 --chunk-dtype float32
    latency_benches
    ;;
  profile)
    bench 300 profile_gpu profile_bench --variants dp tfdp --parts chunk train --batch 256 --dtype bfloat16
    ;;
  latency)
    latency_benches
    bench 200 profile_gpu_tfdp profile_bench --variants tfdp --parts chunk train --batch 256 --dtype bfloat16
    ;;
  chunks)
    bench 480 infer_gpu_chunks infer_bench --variants dp tfdp --samplers ddim ddpm flow \
      --dtypes float32 bfloat16 --conv-impls xla matmul
    ;;
  eval)
    bench 300 eval_gpu eval_bench --seeds 24,256 --variant tfdp --preset gpu
    ;;
  train)
    bench 220 train_gpu_b32_f32 train_bench --batch 32 --dtype float32 --steps 10
    bench 150 train_gpu_b32_bf16 train_bench --batch 32 --dtype bfloat16 --steps 10 --variants dp,tfdp
    bench 200 train_gpu_b256_bf16 train_bench --batch 256 --dtype bfloat16 --steps 5 --variants dp,tfdp,dp_histact
    ;;
  graphs)  # XLA_FLAGS are read when a process starts its backend: one process per setting
    for setting in default off loops; do
      case $setting in
        default) flags="" ;;
        off) flags="--xla_gpu_enable_command_buffer=" ;;
        loops) flags="--xla_gpu_enable_command_buffer=$COMMAND_BUFFER_LOOPS --xla_gpu_graph_min_graph_size=1" ;;
      esac
      joined=${XLA_FLAGS:-}
      [ -n "$flags" ] && joined="${joined:+$joined }$flags"
      XLA_FLAGS=$joined bench 150 "infer_gpu_graphs_$setting" infer_bench --variants tfdp \
        --samplers ddim --dtypes float32 --unroll 1 10
    done
    ;;
  *) echo "unknown part $part (kernels, train, short, profile, latency, chunks, eval or graphs)" >&2; exit 2 ;;
esac
