"""What the MPC service publishes for a state sample (services/mpc/solving.py): with
``fast-multistart`` on the realtime clock a solve's first plan at once and the solve's own
only where cheaper; on the sim clock one plan per solve."""

import threading
import time

import numpy as np
import pytest

from vicmpc.common import protocol as P
from vicmpc.common.loopcore import LoopCore, make_strategy
from vicmpc.common.plant import PlantState
from vicmpc.common.scenarios import make_scenario
from vicmpc.services.mpc.arguments import parse_arguments
from vicmpc.services.mpc.main import MpcService

from .support.zenoh_io import wait_matching

SAMPLES = 6  # scenario B's first instants, 40 ms apart: its transient, where solves iterate


def _states():
    """State samples as the loop sends them, from scenario B's start."""
    scenario = make_scenario("paper-fr3")
    core = LoopCore(scenario, make_strategy("mpc", scenario))
    out = []
    for j in range(SAMPLES):
        core.prepare(PlantState(0.04 * j, scenario.q0, scenario.qd0, np.zeros(7)))
        task = core.state
        out.append({"seq": j + 1, "t": 0.04 * j, "sender": "loop-1", "kref_version": 0,
                    "x_err": task.x_err, "xd_err": task.xd_err, "Lambda": task.Lambda,
                    "F_ext_hat": np.zeros(6), "H": core.modes.H})
    return out


@pytest.mark.parametrize("clock", ["realtime", "sim"])
def test_a_solves_first_plan_goes_out_at_once_and_a_cheaper_one_after_it(loop_settings,
                                                                         clock):
    loop, mpc = loop_settings("paper-fr3")
    plans, arrived = [], threading.Event()

    def received(sample):
        plans.append(P.decode("gains", sample.payload.to_bytes(), {"m": 6}))
        arrived.set()

    subscriber = loop.declare_subscriber(P.key("fr3", "gains"), received)
    service = MpcService(parse_arguments(["--solver", "fast-multistart", "--clock", clock,
                                          "--settings-timeout", "2"]), mpc)
    try:
        wait_matching(service.gains_pub)
        for state in _states():
            service.solve(state)
        deadline = time.monotonic() + 5.0
        counts = service.counts
        expected = counts["solves"] + counts["improved_plans"]
        while len(plans) < expected and time.monotonic() < deadline:
            arrived.wait(0.1)
    finally:
        subscriber.undeclare()
    assert counts["solves"] == counts["found"] == SAMPLES
    assert [p["seq"] for p in plans] == list(range(1, len(plans) + 1))
    by_state = {}
    for plan in plans:
        by_state.setdefault(plan["state_seq"], []).append(plan)
    assert sorted(by_state) == list(range(1, SAMPLES + 1))
    if clock == "sim":  # one plan per solve, the solve's own: a run is the same anywhere
        assert counts["early_plans"] == 0 and len(plans) == SAMPLES
        return
    assert counts["early_plans"] > 0 and counts["improved_plans"] > 0
    assert len(plans) == SAMPLES + counts["improved_plans"]
    for pair in (p for p in by_state.values() if len(p) == 2):
        first, cheaper = pair
        assert cheaper["cost"] < first["cost"] and first["wall_s"] <= cheaper["wall_s"]
        assert cheaper["t0"] == first["t0"] and first["found"] and cheaper["found"]
