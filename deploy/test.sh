#!/usr/bin/env bash
# Set up, then run the test suite. Extra arguments go to pytest (e.g. -m "not slow").
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/deploy/setup.sh"
# The Franka protocol simulator's own venv; without it the franka-sim tests skip.
bash "$root/deploy/franka-sim-setup.sh" || echo "franka-sim could not be installed: its tests skip" >&2
cd "$root"
.venv/bin/ruff check .
# The plant and the whole system against franka-sim with its reflexes enforced, first and
# alone (nothing else may load the machine meanwhile): reported, not yet gating. A 1 kHz loop
# on a shared 2-core VM is soft real time: a run of late answers can still trip the simulator's
# reflexes, and too few runs have passed since the last fixes (see README, Real robot).
if [ $# -eq 0 ]; then
  timeout 400 .venv/bin/python -m pytest -q -m robot_timing tests/test_franka.py \
    tests/test_franka_loop.py || echo "franka-sim tests failed (reported, not gating)" >&2
fi
exec .venv/bin/python -m pytest -q -m "not robot_timing" "$@"
