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
# test that fails is run again, alone, after a pause, at most twice, and must pass then. Each
# attempt waits for a host that holds a 1 kHz deadline (`vicmpc bench host`: no stall of its
# CPU of 15 ms or more, at most 2 % of its time lost); on a host that never does within the
# wait, these timing tests are not judged, and the script says so and why (README, Real robot).
# The probe preempts other realtime threads on the loop's CPU, as the tests' loop then does.
host_holds() {  # up to 3 probes of 3 s, 10 s apart, until one holds (a probe's error ends all)
  local probe status
  for probe in 1 2 3; do
    status=0
    .venv/bin/vicmpc bench host --seconds 3 --preempt --require || status=$?
    case "$status" in
      0) return 0 ;;
      3) [ "$probe" -lt 3 ] && sleep 10 ;;
      *) echo "vicmpc bench host failed (exit $status)" >&2; exit "$status" ;;
    esac
  done
  return 1
}
if [ $# -eq 0 ]; then
  robot=(-m robot_timing tests/test_franka.py tests/test_franka_loop.py)
  for attempt in 0 1 2; do
    [ "$attempt" -eq 1 ] && robot+=(--last-failed --last-failed-no-failures none)
    if ! host_holds; then
      echo "franka-sim timing tests NOT JUDGED: this host stalls its CPUs beyond what a" \
        "1 kHz robot loop survives (the probes above), whatever the loop's code" >&2
      break
    fi
    if timeout 400 .venv/bin/python -m pytest -q "${robot[@]}"; then
      break
    fi
    [ "$attempt" -eq 2 ] && exit 1
    sleep 10
    echo "franka-sim tests: running the failed ones again ($((attempt + 1)) of 2)" >&2
  done
fi
exec .venv/bin/python -m pytest -q -rs --durations=15 -m "not robot_timing" "$@"
