"""The loop's cmd/strategy on a real loop service (its own zenoh session, ticked in this
process, asked over zenoh): a strategy switched in starts from the applied gains, so the
torque does not jump, and the state samples carry the passivity monitor."""

import threading
import time

import msgpack
import numpy as np
import pytest

from vicmpc.common import protocol as P
from vicmpc.common.passivity import PASSIVITY_FIELDS
from vicmpc.common.trace import tick_fields
from vicmpc.services.loop.inbox import QUEUE

from .support.loop import in_process_loop
from .support.zenoh_io import PayloadSample


@pytest.fixture
def service():
    with in_process_loop(clock="sim", strategy="constant") as loop:
        yield loop


def _ask(loop, verb, args):
    """Query cmd/<verb> over zenoh while the loop handles its commands; the loop's reply."""
    replies = []

    def ask():
        payload = msgpack.packb(args, use_bin_type=True)
        for answer in loop.session.get(P.key(loop.robot, f"cmd/{verb}"), payload=payload,
                                       timeout=5.0):
            if answer.ok is not None:
                replies.append(msgpack.unpackb(answer.ok.payload.to_bytes(), raw=False))

    thread = threading.Thread(target=ask)
    thread.start()
    while thread.is_alive():
        loop._handle_commands()
        time.sleep(0.001)
    assert len(replies) == 1
    return replies[0]


def _ticks(loop, count):
    applied = []
    for _ in range(count):
        loop.tick()
        applied.append((loop.core.gains.K, loop.plant_state.tau))
    return applied


@pytest.mark.parametrize("name, continuous", [("filtered", True), ("condition", True),
                                              ("tank", False)])
def test_a_baseline_switched_in_starts_from_the_applied_gains(service, name, continuous):
    """filtered and condition continue from the applied gains; the tank has no such state:
    it pays the step to K_ref at once when it holds enough (½ x̃ᵀΔK x̃, here millijoules)."""
    before = _ticks(service, 1500)  # pushed since 1 s; K_ref,yy ≠ K_ref(0) held by constant
    rate_limited = service.core.guard.counters.rate_limited
    answer = _ask(service, "strategy", {"name": name})
    assert answer["ok"] and answer["strategy"] == name
    after = _ticks(service, 200)
    assert np.allclose(after[0][0], before[-1][0], rtol=1e-9, atol=1e-9) == continuous
    steps = np.abs(np.diff([tau for _, tau in before[-50:] + after], axis=0)).max(axis=1)
    assert steps.max() < 0.2  # Nm per tick; the guard allows 1
    assert service.core.guard.counters.rate_limited == rate_limited
    if continuous:
        assert abs(service.core.monitor.switch_energy) < 1e-12
    assert not np.allclose(after[-1][0], before[-1][0])  # and it moves on towards K_ref


def test_a_switch_to_naive_is_booked_and_samples_carry_the_monitor(service):
    _ticks(service, 1500)
    assert _ask(service, "strategy", {"name": "naive"})["ok"]
    _ticks(service, 1)
    assert service.core.monitor.switch_energy != 0.0
    core = service.core
    fields = tick_fields(core, service.plant_state, core.act(service.plant_state), np.zeros(6))
    message = P.decode("state", service.encode_state(fields, solve=False))
    for name in PASSIVITY_FIELDS:
        assert isinstance(message[name], float), name
    assert message["switch_energy"] == core.monitor.switch_energy
    assert _ask(service, "strategy", {"name": "bogus"})["ok"] is False


def test_a_refusal_carries_the_loops_configuration_and_is_counted(service):
    """A client tells the loop's answer from others by its configuration: a refused command
    (unknown strategy) says why and carries it too, and the loop counts the refusal."""
    answer = _ask(service, "strategy", {"name": "nope"})
    assert answer["ok"] is False and "name must be one of" in answer["message"]
    assert answer["clock"] == "sim" and answer["strategy"] == "constant"
    assert service.rejections["cmd/strategy:refused"] == 1


def test_a_reset_starts_the_runs_counts_afresh(service):
    """status/loop counts a run's own: after cmd/reset no refusal, acceptance, drop or
    latency from before it (the MPC's counts start again at the same reset)."""
    kref = P.encode("kref", seq=1, t=0.0, sender="cli-test", start=0.0,
                    schedule={"kind": "constant", "K": [600.0] * 3 + [80.0] * 3})
    service.session.put(P.key(service.robot, "kref"), kref)
    deadline = time.monotonic() + 5.0
    while not service.accepted["kref"] and time.monotonic() < deadline:
        _ticks(service, 1)
        time.sleep(0.001)
    assert service.accepted["kref"] == 1
    assert _ask(service, "strategy", {"name": "nope"})["ok"] is False
    for _ in range(QUEUE + 1):  # a flood of junk plans: one dropped, the rest refused
        service.inbox(PayloadSample(b"\x93not a plan"))
    assert service.inbox.drain() == QUEUE
    before = service.rejections + service.inbox.refused()
    assert before["cmd/strategy:refused"] == 1 and before["gains:queue_full"] == 1
    assert sum(before.values()) == QUEUE + 2
    answer = _ask(service, "reset", {"scenario": "paper-fr3-contact", "strategy": "mpc"})
    assert answer["ok"] and service.k == 0
    assert not service.rejections and not service.inbox.refused() and not service.accepted
    assert answer["kref_accepted"] == 0 and answer["kref_rejected"] == {}
    # where the MPC strategy counts its refusals and the inbox times the plans
    assert service.strategy.rejections is service.rejections
    assert service.inbox.latency is service.latency and service.latency.count == 0


def test_a_refused_reset_keeps_the_runs_counts(service):
    assert _ask(service, "strategy", {"name": "nope"})["ok"] is False
    answer = _ask(service, "reset", {"scenario": "no-such-scenario"})
    assert answer["ok"] is False
    assert service.rejections["cmd/strategy:refused"] == 1
