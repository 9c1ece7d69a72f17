#!/usr/bin/env bash
# Cells of `experiments.replicate` side by side on one GPU, run inside experiments/device_job.sh:
#
#   bash experiments/replicate_gpu.sh UNTIL PATTERN[,PATTERN ...] [REPLICATE OPTION ...]
#
# first collects the demonstrations of all the patterns' cells in one process
# (`experiments.replicate OPTION ... --cells PATTERN ... --collect-only`; cached ones are reused),
# then runs `python -m experiments.replicate OPTION ... --cells PATTERN` once per comma-separated
# PATTERN, all at once (one process per pattern: their compilations overlap on the host's cores
# while another trains on the GPU), each logged to runs/replicate_<PATTERN>.log (with '/', '*' and
# any other character outside [A-Za-z0-9_.-] as '_'). Every process is interrupted with SIGINT at
# the Unix time UNTIL, which checkpoints a training, so that the same call later resumes every
# unfinished cell. Each process writes the tables of the cells it finds finished when it stops;
# `experiments.replicate` with the same options and the finished cells' patterns, run anywhere on
# the results, writes them all (it skips finished cells). Cells that share a training run (the
# ddpm and ddim cores of one variant and task) belong in one PATTERN: in two processes, the one
# that finds the run busy leaves that cell for a later call. Exits with the first failed process's
# status (0 when each finished or was stopped at UNTIL).
set -uo pipefail
until=$1
IFS=, read -r -a patterns <<< "$2"  # as given: a glob such as 'keyboard/*' is replicate's, not the shell's
shift 2
seconds_left() {
  local left=$((until - $(date +%s)))
  [ "$left" -gt 0 ] || { echo "$0: UNTIL ($until) has passed" >&2; return 1; }
  echo "$left"
}
export XLA_PYTHON_CLIENT_PREALLOCATE=false  # each process takes the memory it needs, not 75 % of it
left=$(seconds_left) || exit 2
timeout -s INT "$left" python -m experiments.replicate "$@" --cells "${patterns[@]}" --collect-only || exit
left=$(seconds_left) || exit 2
mkdir -p runs
. "$(dirname "$0")/wait_all.sh"
pids=() names=()
for pattern in "${patterns[@]}"; do
  timeout -s INT "$left" python -m experiments.replicate "$@" --cells "$pattern" \
    > "runs/replicate_${pattern//[^A-Za-z0-9_.-]/_}.log" 2>&1 &
  pids+=($!) names+=("$pattern")
done
wait_all
