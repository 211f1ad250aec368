#!/usr/bin/env bash
# The main job: set up, then run the paper's FR3 contact scenario (C) on the MuJoCo emulator
# with the MPC, and write trace.npz, metrics.json and figures to runs/paper-fr3-contact/.
# Extra arguments go to `vicmpc sim` (e.g. --duration 20).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/deploy/setup.sh"
cd "$root"
exec .venv/bin/vicmpc sim paper-fr3-contact --strategy mpc --out runs/paper-fr3-contact "$@"
