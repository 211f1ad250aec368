#!/usr/bin/env bash
# Set up, then run the test suite. Extra arguments go to pytest (e.g. -m "not slow").
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/deploy/setup.sh"
# The Franka protocol simulator's own venv; without it the franka-sim tests skip.
bash "$root/deploy/franka-sim-setup.sh" || echo "franka-sim could not be installed: its tests skip" >&2
cd "$root"
.venv/bin/ruff check .
# The whole system against franka-sim with its reflexes enforced: reported, not yet gating —
# the simulator's communication reflex still trips at the system's start-up on a 2-core VM
# (see README, Real robot).
if [ $# -eq 0 ]; then
  timeout 300 .venv/bin/python -m pytest -q -m robot_timing tests/test_franka.py \
    tests/test_franka_loop.py || echo "franka-sim system tests failed (reported, not gating)" >&2
fi
exec .venv/bin/python -m pytest -q -m "not robot_timing" "$@"
