#!/usr/bin/env bash
# Start, stop or inspect the three vicmpc services on this machine.
#   deploy/vicmpc.sh start [vicmpc up options, e.g. --clock sim --robot fr3]
#   deploy/vicmpc.sh stop
#   deploy/vicmpc.sh status
# Uses the repository's .venv when present (deploy/setup.sh creates it), else vicmpc on PATH.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
vicmpc="$root/.venv/bin/vicmpc"
[ -x "$vicmpc" ] || vicmpc="$(command -v vicmpc || true)"
if [ -z "$vicmpc" ]; then
  echo "vicmpc is not installed: run deploy/setup.sh first" >&2
  exit 2
fi
run_dir="${VICMPC_RUN_DIR:-$root/runs/live}"
command="${1:-}"
shift || true
case "$command" in
  start)  exec "$vicmpc" up --run-dir "$run_dir" "$@" ;;
  stop)   exec "$vicmpc" down --run-dir "$run_dir" ;;
  status) exec "$vicmpc" status "$@" ;;
  *) echo "usage: $0 start|stop|status [options]" >&2; exit 2 ;;
esac
