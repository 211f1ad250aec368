"""The loop's plan inbox (services/loop/inbox.py): what it keeps, refuses and counts."""

import numpy as np

from vicmpc.common import protocol as P
from vicmpc.services.loop.inbox import PlanInbox
from vicmpc.services.loop.realtime import RingStats


class _Sample:
    """What the inbox reads of a zenoh sample: ``payload.to_bytes()``."""

    def __init__(self, payload: bytes):
        self.payload = self
        self._bytes = payload

    def to_bytes(self) -> bytes:
        return self._bytes


def _sample(payload: bytes) -> _Sample:
    return _Sample(payload)


def _inbox(latency=None, now=10.0):
    inbox = PlanInbox(2, latency if latency is not None else RingStats())
    inbox.now = now  # the loop's time: the plans below are from its past
    return inbox


def _gains(seq, t0=1.0, found=True, xi=0.7, state_seq=3, m=2, N=3, sender="mpc-1"):
    return _sample(P.encode(
        "gains", seq=seq, t=t0, sender=sender, t0=t0, dt=0.04, N=N, m=m,
        v=np.ones((N, m)), xi=np.full((N, m), xi), found=found, status="ok", solver="fast",
        wall_s=0.001, iterations=4, cost=0.1, state_seq=state_seq))


def test_keeps_the_newest_valid_plan_and_counts_the_superseded_one():
    inbox = _inbox()
    inbox(_gains(1, t0=1.0))
    inbox(_gains(2, t0=1.1))
    plan = inbox.take()
    assert plan.t0 == 1.1 and plan.v.shape == (3, 2)
    assert inbox.take() is None
    assert inbox.counts["gains_superseded"] == 1


def test_refuses_replays_bad_ratios_other_dimensions_and_not_found_plans():
    inbox = _inbox()
    inbox(_gains(5))
    inbox.take()
    inbox(_gains(5))  # replayed
    inbox(_gains(6, xi=11.0))  # ξ beyond 10
    inbox(_gains(7, m=3))  # another task dimension
    inbox(_gains(8, found=False))
    inbox(_sample(b"\x93\x01\x02"))  # not a map
    assert inbox.take() is None
    assert inbox.rejections == {"gains:replay": 1, "gains:invalid": 1, "gains:shape": 1,
                                "gains:malformed": 1}
    assert inbox.counts["gains_not_found"] == 1


def test_refuses_plans_from_the_future_or_older_than_the_plan_age():
    inbox = _inbox(now=2.0)
    inbox.max_age = 1.0
    inbox(_gains(1, t0=2.5))
    inbox(_gains(2, t0=0.5))
    inbox(_gains(3, t0=1.5))
    assert inbox.rejections == {"gains:future": 1, "gains:stale": 1}
    assert inbox.take().t0 == 1.5


def test_latency_of_a_plan_from_a_state_sample_the_loop_sent():
    latency = RingStats()
    inbox = _inbox(latency)
    inbox.sent(41)
    inbox(_gains(1, state_seq=41))
    inbox(_gains(2, state_seq=40))  # a sample it did not note: no latency
    assert latency.count == 1 and 0.0 <= latency.values[0] < 1.0


def test_reset_forgets_the_plan_and_the_senders():
    inbox = _inbox()
    inbox(_gains(9))
    inbox.reset()
    assert inbox.take() is None
    inbox(_gains(1))  # seq 1 again is fine from a fresh start
    assert inbox.take() is not None and inbox.wait(0.0) is False
