# Sourced by the scripts that run processes side by side on one GPU (keyboard_gpu.sh,
# replicate_gpu.sh).
#
# wait_all: waits for every process of the array `pids`, each named by the same entry of `names`,
# says each one's exit status on stderr, and returns the first failed one's: 0 when each finished
# or was stopped at its time limit (124: `timeout` sent its SIGINT; 130: interrupted).
wait_all() {
  local status=0 code i
  for i in "${!pids[@]}"; do
    wait "${pids[$i]}"; code=$?
    echo "$0: ${names[$i]}: exit $code" >&2
    case $code in 0|124|130) ;; *) [ "$status" -ne 0 ] || status=$code ;; esac
  done
  return "$status"
}
