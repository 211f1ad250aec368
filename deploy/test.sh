#!/usr/bin/env bash
# Set up, then run the test suite. Extra arguments go to pytest (e.g. -m "not slow").
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
# The Franka protocol simulator's own venv, installed meanwhile (the two installs share
# nothing but the download cache); without it the franka-sim tests skip.
sim_log="$(mktemp)"
bash "$root/deploy/franka-sim-setup.sh" >"$sim_log" 2>&1 &
sim_setup=$!
bash "$root/deploy/setup.sh"
if ! wait "$sim_setup"; then
  echo "franka-sim could not be installed: its tests skip" >&2
fi
cat "$sim_log" >&2
rm -f "$sim_log"
cd "$root"
.venv/bin/ruff check .
# The plant and the whole system against franka-sim with its reflexes enforced, first and
# alone (nothing else may load the machine meanwhile), gating. A 1 kHz loop on a shared 2-core
# VM is soft real time: a stall of the VM can still trip a reflex or starve a subscriber, so a
# test that fails is run again, alone, after a pause, at most twice, and must pass then (see
# README, Real robot).
if [ $# -eq 0 ]; then
  robot=(-m robot_timing tests/test_franka.py tests/test_franka_loop.py)
  if ! timeout 400 .venv/bin/python -m pytest -q "${robot[@]}"; then
    for again in 1 2; do
      sleep 10
      echo "franka-sim tests: running the failed ones again ($again of 2)" >&2
      if timeout 400 .venv/bin/python -m pytest -q --last-failed \
          --last-failed-no-failures none "${robot[@]}"; then
        break
      fi
      [ "$again" -eq 2 ] && exit 1
    done
  fi
fi
exec .venv/bin/python -m pytest -q -m "not robot_timing" "$@"
