#!/usr/bin/env bash
# The main job: set up, bring up the three services (loop with the MuJoCo FR3 emulator, MPC,
# supervisor) as separate processes talking over zenoh, drive the paper's contact scenario (C)
# with the MPC, record it and write trace.npz, metrics.json and figures to
# runs/paper-fr3-contact/, then take the services down again.
# Options: --clock realtime (wall clock instead of the deterministic simulated clock); the
# rest goes to `vicmpc scenario run` (e.g. --duration 20).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/deploy/setup.sh"
cd "$root"
clock=sim
if [ "${1:-}" = "--clock" ]; then clock="$2"; shift 2; fi
.venv/bin/vicmpc up --clock "$clock" --run-dir runs/live
trap '.venv/bin/vicmpc down --run-dir runs/live >/dev/null' EXIT
.venv/bin/vicmpc scenario run paper-fr3-contact --record runs/paper-fr3-contact --timeout 120 "$@"
