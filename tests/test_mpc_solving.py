"""What the MPC service publishes for a state sample (services/mpc/solving.py): with
``fast-multistart`` on the realtime clock a solve's first plan at once and the solve's own
after it where cheaper by more than IMPROVEMENT; on the sim clock one plan per solve."""

import threading
import time

import numpy as np
import pytest

from vicmpc.common import protocol as P
from vicmpc.common.scenarios import make_scenario
from vicmpc.common.simulator import run
from vicmpc.services.mpc.arguments import parse_arguments
from vicmpc.services.mpc.main import MpcService
from vicmpc.services.mpc.solving import IMPROVEMENT

from .support.zenoh_io import wait_matching

#: scenario B's sample instants up to the one (1.04 s) whose solve, warm from the ones
#: before, finds a plan much cheaper than its first
UNTIL = 1.05
WALL = 10.0  # no start cut, with or without the compiled kernels: the same plans anywhere


@pytest.fixture(scope="module")
def solved():
    """Scenario B's problems up to UNTIL as the in-process run solved them, and its plans."""
    scenario = make_scenario("paper-fr3", solver="fast-multistart", max_wall_s=WALL)
    out = []
    run(scenario, "mpc", duration=UNTIL, on_solve=lambda p, s: out.append((p, s)))
    return out


def _state(seq: int, problem) -> dict:
    """The state sample the loop would have sent for ``problem``."""
    m = problem.Lambda.shape[0]
    return {"seq": seq, "t": problem.t0, "sender": "loop-1", "kref_version": 0,
            "x_err": problem.z0[:m], "xd_err": problem.z0[m:], "Lambda": problem.Lambda,
            "F_ext_hat": problem.F_ext, "H": problem.H0}


@pytest.mark.parametrize("clock", ["realtime", "sim"])
def test_a_solves_first_plan_goes_out_at_once_and_a_cheaper_one_after_it(loop_settings,
                                                                         solved, clock):
    loop, mpc = loop_settings("paper-fr3")
    plans, arrived = [], threading.Event()

    def received(sample):
        plans.append(P.decode("gains", sample.payload.to_bytes(), {"m": 6}))
        arrived.set()

    subscriber = loop.declare_subscriber(P.key("fr3", "gains"), received)
    service = MpcService(parse_arguments(["--solver", "fast-multistart", "--clock", clock,
                                          "--max-wall", str(WALL), "--settings-timeout", "2"]),
                         mpc)
    try:
        wait_matching(service.gains_pub)
        for seq, (problem, _) in enumerate(solved, start=1):
            service.solve(_state(seq, problem))
        deadline = time.monotonic() + 5.0
        while len(plans) < service.seq and time.monotonic() < deadline:
            arrived.wait(0.1)
    finally:
        subscriber.undeclare()
    counts = service.counts
    assert counts["solves"] == counts["found"] == len(solved)
    assert [p["seq"] for p in plans] == list(range(1, service.seq + 1))
    by_state = {}
    for plan in plans:
        by_state.setdefault(plan["state_seq"], []).append(plan)
    assert sorted(by_state) == list(range(1, len(solved) + 1))
    if clock == "sim":  # one plan per solve, the solve's own: the in-process run's
        assert counts["early_plans"] == 0 and len(plans) == len(solved)
        for seq, (_, ours) in enumerate(solved, start=1):
            plan = by_state[seq][0]
            assert np.array_equal(plan["v"], ours.v) and np.array_equal(plan["xi"], ours.xi)
        return
    for seq, (_, ours) in enumerate(solved, start=1):  # the last plan: as cheap as the solve's
        assert by_state[seq][-1]["cost"] <= ours.cost * (1.0 + 2.0 * IMPROVEMENT)
    assert counts["early_plans"] > counts["improved_plans"] >= 1
    pairs = [p for p in by_state.values() if len(p) == 2]
    assert len(pairs) == counts["improved_plans"] and len(plans) == len(solved) + len(pairs)
    for first, cheaper in pairs:
        assert cheaper["cost"] < first["cost"] * (1.0 - IMPROVEMENT)
        assert cheaper["t0"] == first["t0"] and first["found"] and cheaper["found"]
