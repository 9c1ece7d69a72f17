#!/usr/bin/env bash
# A GPU job that outlives the call that starts it, watched by the calls that follow (on a lent
# machine a call lasts at most 10 minutes; the processes of a new session run on until the machine
# goes back, if the commands run as root):
#
#   bash experiments/detached_job.sh start DIR 'command' ['command' ...]
#       runs `experiments/device_job.sh DIR command ...` in a new process session and returns at once;
#       DIR receives its job.log and results.tgz as they grow, DIR/sid (the session) at once and
#       DIR/exit (the job's status) when it has ended.
#   bash experiments/detached_job.sh watch DIR OUT UNTIL
#       copies DIR's job.log and results.tgz into OUT every 20 s, and prints the job's new log
#       lines, until the job has ended or the Unix time UNTIL. Where the job would not outlive the
#       call (not root), the watch sends SIGINT at UNTIL to the job's Python processes (which
#       checkpoints every training in them) and waits up to 90 s for the job to end: the same start
#       later resumes it.
set -uo pipefail
mode=$1 dir=$2
shift 2
case $mode in
start)
  mkdir -p "$dir"
  rm -f "$dir/exit"
  # A background process of a script is no process group leader, so setsid makes it a session's
  # leader without forking: $! is the session's id. It also starts with SIGINT ignored, which
  # Python would keep (no KeyboardInterrupt, so no checkpoint on an interrupt): the job's shell
  # is exec'd with SIGINT's default action back.
  setsid python3 -c 'import os, signal, sys
signal.signal(signal.SIGINT, signal.SIG_DFL)
os.execvp("bash", ["bash", "-c", "bash \"$0/device_job.sh\" \"$@\"; echo $? > \"$1/exit\""] + sys.argv[1:])' \
    "$(dirname "$0")" "$dir" "$@" > "$dir/detached.log" 2>&1 < /dev/null &
  echo $! > "$dir/sid"
  echo "$0: started in session $! (uid $(id -u)): $dir"
  ;;
watch)
  out=$1 until=$2
  mkdir -p "$out"
  shown=0
  copy() {
    cp -f "$dir"/job.log "$dir"/results.tgz "$out"/ 2>/dev/null
    local lines; lines=$(cat "$dir/job.log" 2>/dev/null | wc -l)
    [ "$lines" -gt "$shown" ] && sed -n "$((shown + 1)),${lines}p" "$dir/job.log"
    shown=$lines
  }
  while [ ! -e "$dir/exit" ] && [ "$(date +%s)" -lt "$until" ]; do
    copy
    for _ in $(seq 20); do [ -e "$dir/exit" ] || [ "$(date +%s)" -ge "$until" ] && break; sleep 1; done
  done
  if [ ! -e "$dir/exit" ] && [ "$(id -u)" -ne 0 ]; then
    echo "$0: not root, so the job would end with this call: interrupting it"
    pkill -INT -s "$(cat "$dir/sid")" '^python'  # by process name: the shells' arguments name python too
    for _ in $(seq 90); do [ -e "$dir/exit" ] && break; sleep 1; done
  fi
  copy
  [ -e "$dir/exit" ] && echo "$0: the job ended: exit $(cat "$dir/exit")" || echo "$0: the job goes on"
  ;;
*)
  echo "usage: $0 start DIR COMMAND... | watch DIR OUT UNTIL" >&2
  exit 2
  ;;
esac
