"""The loop's plan inbox (services/loop/inbox.py): what it keeps, refuses and counts."""

import numpy as np
import pytest

from vicmpc.common import protocol as P
from vicmpc.common.diagonalisation import ModeTracker
from vicmpc.common.horizon import prepare
from vicmpc.common.kref import TimedSchedule
from vicmpc.common.mpc import MpcSettings, build_problem
from vicmpc.common.ocp import OcpBounds
from vicmpc.common.safety import PlanLimits
from vicmpc.common.sampled_oscillator import sampled_v_max
from vicmpc.common.schedules import Sinusoid, as_matrix
from vicmpc.common.strategies import MpcStrategy
from vicmpc.services.loop.inbox import QUEUE, PlanInbox
from vicmpc.services.loop.realtime import RingStats

from .support.zenoh_io import PayloadSample

LAMBDA = np.diag([3.0, 2.0])
BOUNDS = OcpBounds(v_max=sampled_v_max(1e-3, 3.0, 0.1))
SETTINGS = MpcSettings(T=0.12, N=3, period=0.04, w=np.ones(2), eta=1.0,
                       xi_ref=np.full(2, 0.7), eps=np.full(4, 1e-3), bounds=BOUNDS)
#: K_ref(t) = diag(300 + 200 sin 2t, 100): the horizon's v_ref changes from step to step
KREF = TimedSchedule(Sinusoid(offset=as_matrix([300.0, 100.0], 2),
                              amplitude=as_matrix([200.0, 0.0], 2),
                              omega=np.full((2, 2), 2.0), phase=np.zeros((2, 2))))


def _inbox(latency=None, now=10.0):
    inbox = PlanInbox(latency if latency is not None else RingStats())
    limits = PlanLimits(N=3, dt=0.04, bounds=BOUNDS, loop_dt=1e-3, margin=0.1)
    inbox.configure(2, SETTINGS, limits, KREF.at_many)
    inbox.now = now  # the loop's time: the plans below are from its past
    return inbox


def _put(inbox, sample):
    """zenoh's callback with ``sample``, then the loop's check of what is queued."""
    inbox(sample)
    assert inbox.drain() == 1


def _modes(t0):
    return ModeTracker().update(LAMBDA, KREF.at(t0))


def _H(t0):
    return _modes(t0).H


def _send(inbox, seq, t0):
    """The loop sent state sample ``seq`` at t0 (the plans below are solved for it)."""
    modes = _modes(t0)
    inbox.sent(seq, t0, LAMBDA, modes.H, modes.v)


def _v_ref(t0):
    return prepare(build_problem(SETTINGS, t0, np.zeros(2), np.zeros(2), LAMBDA, np.zeros(2),
                                 KREF, _H(t0)))


def _gains(seq, t0=1.0, found=True, xi=0.7, state_seq=3, m=2, N=3, sender="mpc-1", v=None,
           dt=0.04):
    v = _v_ref(t0).v_ref if v is None else v
    return PayloadSample(P.encode(
        "gains", seq=seq, t=t0, sender=sender, t0=t0, dt=dt, N=N, m=m,
        v=np.broadcast_to(v, (N, m)).copy(), xi=np.full((N, m), xi), found=found,
        status="ok", solver="fast", wall_s=0.001, iterations=4, cost=0.1, state_seq=state_seq))


def test_keeps_the_newest_valid_plan_and_counts_the_superseded_one():
    inbox = _inbox()
    _send(inbox, 3, 1.0)
    _send(inbox, 4, 1.1)
    _put(inbox, _gains(1, t0=1.0))
    _put(inbox, _gains(2, t0=1.1, state_seq=4))
    plan = inbox.take()
    assert plan.t0 == 1.1 and plan.v.shape == (3, 2)
    assert inbox.take() is None
    assert inbox.counts["gains_superseded"] == 1 and not inbox.rejections


def test_refuses_replays_other_dimensions_and_not_found_plans():
    inbox = _inbox()
    _send(inbox, 3, 1.0)
    _put(inbox, _gains(5))
    inbox.take()
    _put(inbox, _gains(5))  # replayed
    _put(inbox, _gains(7, m=3, v=np.ones(3)))  # another task dimension
    _put(inbox, _gains(8, found=False))
    _put(inbox, PayloadSample(b"\x93\x01\x02"))  # not a map
    assert inbox.take() is None
    assert inbox.rejections == {"gains:replay": 1, "gains:shape": 1, "gains:malformed": 1}
    assert inbox.counts["gains_not_found"] == 1


def test_refuses_plans_from_the_future_or_older_than_the_plan_age():
    inbox = _inbox(now=2.0)
    inbox.max_age = 1.0
    _send(inbox, 3, 1.5)
    _put(inbox, _gains(1, t0=2.5))
    _put(inbox, _gains(2, t0=0.5))
    _put(inbox, _gains(3, t0=1.5))
    assert inbox.rejections == {"gains:future": 1, "gains:stale": 1}
    assert inbox.take().t0 == 1.5


def test_a_plan_must_be_solved_for_a_state_sample_this_loop_sent():
    latency = RingStats()
    inbox = _inbox(latency)
    _send(inbox, 41, 1.0)
    _put(inbox, _gains(1, state_seq=40))  # a sample it did not send
    _put(inbox, _gains(2, state_seq=41, t0=0.9))  # the sample's seq, another time
    assert inbox.rejections == {"gains:unknown_state": 2} and latency.count == 0
    _put(inbox, _gains(3, state_seq=41))
    assert inbox.take() is not None
    assert latency.count == 1 and 0.0 <= latency.values[0] < 1.0


def test_a_lower_cost_plan_for_the_same_state_replaces_the_first_and_is_not_timed_again():
    """The MPC hands on a solve's first plan and then, for the same state sample, a cheaper
    one: the inbox hands on the second (the first, not taken yet, counted as replaced for
    its instant, not as superseded by a newer one), and the state→gains latency is the
    first's alone."""
    latency = RingStats()
    inbox = _inbox(latency)
    _send(inbox, 3, 1.0)
    _put(inbox, _gains(1, t0=1.0, xi=0.7))
    _put(inbox, _gains(2, t0=1.0, xi=0.8))
    assert inbox.take().xi[0, 0] == 0.8
    assert latency.count == 1 and inbox.counts == {"gains_same_instant": 1}
    _send(inbox, 4, 1.1)
    _put(inbox, _gains(3, t0=1.1, state_seq=4))
    _send(inbox, 5, 1.2)
    _put(inbox, _gains(4, t0=1.2, state_seq=5))
    assert latency.count == 3
    assert inbox.counts == {"gains_same_instant": 1, "gains_superseded": 1}


def test_a_plan_past_its_first_element_has_its_horizon_checked_as_it_arrives():
    """A cheaper plan for an instant already passed (its element 1 applies at once): its
    boxes are computed in the slack, when it is checked, not in the tick that takes it; a
    plan still in its first element waits for the strategy's ``prepare``."""
    inbox = _inbox(now=1.0 + 0.5 * SETTINGS.T / SETTINGS.N)
    _send(inbox, 3, 1.0)
    _put(inbox, _gains(1, t0=1.0))
    assert inbox.check_cost()["count"] == 0
    inbox.now = 1.0 + 1.5 * SETTINGS.T / SETTINGS.N  # element 1's time
    _put(inbox, _gains(2, t0=1.0, xi=0.8))
    assert inbox.check_cost()["count"] == 1
    plan = inbox.take()
    assert plan.verify(1) is None and inbox.check_cost()["count"] == 1 and plan.sender == "mpc-1"
    # the last tick of element 0 ran: the next, which takes the plan, is element 1's
    _send(inbox, 4, 2.0)
    inbox.now = 2.0 + SETTINGS.T / SETTINGS.N - 0.5e-3
    _put(inbox, _gains(3, t0=2.0, state_seq=4))
    assert inbox.check_cost()["count"] == 2


def test_a_plan_held_is_not_pushed_out_by_an_older_one_or_another_senders():
    """Two optimisers for one loop: a slow one's plan for an earlier sample, or its plan for
    the sample of the one held, leaves the held plan in place (as the strategy would)."""
    inbox = _inbox()
    _send(inbox, 3, 1.0)
    _send(inbox, 4, 1.1)
    _put(inbox, _gains(1, t0=1.1, state_seq=4, sender="mpc-1"))
    _put(inbox, _gains(1, t0=1.0, state_seq=3, sender="mpc-2"))
    _put(inbox, _gains(2, t0=1.1, state_seq=4, sender="mpc-2"))
    assert inbox.rejections == {"gains:older": 1, "gains:other_sender": 1}
    plan = inbox.take()
    assert (plan.t0, plan.sender) == (1.1, "mpc-1")


def test_each_bound_of_the_settings_is_a_reason_of_its_own():
    inbox = _inbox()
    _send(inbox, 3, 1.0)
    v_ref = _v_ref(1.0).v_ref
    _put(inbox, _gains(1, N=4, v=v_ref[0]))  # another horizon
    _put(inbox, _gains(2, dt=1e6))  # not T/N
    _put(inbox, _gains(3, xi=10.0))  # over ξ_max = 3
    _put(inbox, _gains(4, xi=0.0))  # under ξ_min = 0.01
    _put(inbox, _gains(5, v=1e9))  # unstable at 1 kHz
    _put(inbox, _gains(6, v=v_ref * 101.0))  # stable, over v_max_ratio
    _put(inbox, _gains(7, v=v_ref * 0.009))  # under v_min_ratio
    _put(inbox, _gains(8, v=1e9, xi=10.0, dt=1e6))  # everything at once: the first reason
    assert inbox.take() is None
    assert inbox.rejections == {"gains:horizon": 1, "gains:dt": 2, "gains:xi_bounds": 2,
                                "gains:unstable": 1, "gains:v_bounds": 2}


def test_the_box_is_the_optimisers_own_along_the_horizon():
    """v_ref changes from step to step (K_ref(t) does): the loop bounds each element as the
    optimiser did, from the sample's Λ, H and its own K_ref(t_j + iΔt) — the first on
    arrival, the later ones by the plan's ``verify``, the horizon computed once per plan."""
    inbox = _inbox()
    _send(inbox, 3, 1.0)
    horizon = _v_ref(1.0)
    assert np.ptp(horizon.v_ref[:, 0]) > 1.0  # the steps differ
    for seq, v in ((1, horizon.v_upper), (2, horizon.v_lower)):
        _put(inbox, _gains(seq, v=v))
        plan = inbox.take()
        assert np.array_equal(plan.v, v) and [plan.verify(i) for i in range(3)] == [None] * 3
    assert not inbox.rejections and inbox.check_cost()["count"] == 2
    _put(inbox, _gains(3, v=horizon.v_upper * (1 + 1e-4)))  # its first element is out: on arrival
    assert inbox.rejections == {"gains:v_bounds": 1} and inbox.take() is None
    assert horizon.v_upper[0, 0] > horizon.v_upper[-1, 0]  # K_ref falls over this horizon
    _put(inbox, _gains(4, v=np.repeat(horizon.v_upper[:1], 3, axis=0)))  # the first step's bound
    plan = inbox.take()
    assert plan.verify(0) is None and plan.verify(2) == "v_bounds"
    assert plan.verify(1) == "v_bounds" and inbox.check_cost()["count"] == 3


def test_a_later_element_out_of_its_box_is_refused_by_the_strategy_before_it_applies():
    """The watchdog follows a plan whose second element is over its box: the first applies,
    the second is refused (counted) at its first tick, and the strategy holds."""
    inbox = _inbox()
    _send(inbox, 3, 1.0)
    horizon = _v_ref(1.0)
    _put(inbox, _gains(1, v=np.repeat(horizon.v_upper[:1], 3, axis=0)))
    strategy = MpcStrategy(SETTINGS.xi_ref)
    assert strategy.accept(inbox.take())
    modes = _modes(1.0)
    assert strategy.gains(1.0, modes, KREF.at(1.0)).source == "plan"
    held = strategy.gains(1.0 + SETTINGS.T / SETTINGS.N, modes, KREF.at(1.0))
    assert held.source == "hold" and strategy.rejections == {"gains:v_bounds": 1}
    assert strategy.plan is None and strategy.state == "hold"


def test_a_backlog_past_its_first_elements_has_the_boxes_of_the_plan_kept_only():
    """Plans that waited in the queue until past their first element (a loop short of
    slack): each is checked, but the horizon's boxes — the costly part — are computed once,
    for the plan that is kept, so a backlog costs no more to clear than it took to build."""
    dt = SETTINGS.T / SETTINGS.N
    inbox = _inbox(now=1.0 + 0.5 * dt)
    for k in range(8):
        _send(inbox, 3 + k, 1.0 + 0.1 * dt * k)
        inbox(_gains(1 + k, t0=1.0 + 0.1 * dt * k, state_seq=3 + k))
    inbox.now = 1.0 + 2.5 * dt  # the loop comes back to the queue: all past element 1
    assert inbox.drain() == 8 and inbox.counts["gains_superseded"] == 7
    assert inbox.check_cost()["count"] == 1
    plan = inbox.take()
    assert plan.t0 == pytest.approx(1.0 + 0.7 * dt) and plan.verify(2) is None
    assert inbox.check_cost()["count"] == 1


def test_reset_forgets_the_plan_the_samples_the_senders_and_the_counts():
    inbox = _inbox(now=1.0 + 1.5 * SETTINGS.T / SETTINGS.N)  # the plans past element 0
    _send(inbox, 3, 1.0)
    _put(inbox, _gains(9))
    _put(inbox, _gains(9))  # a replay
    for seq in range(10, QUEUE + 12):
        inbox(_gains(seq))
    assert inbox.drain() == QUEUE
    assert inbox.refused() == {"gains:replay": 1, "gains:queue_full": 2}
    assert inbox.counts["gains_same_instant"] == QUEUE and inbox.check_cost()["count"] == 2
    inbox.reset()
    assert inbox.take() is None and not inbox.counts and not inbox.refused()
    assert inbox.check_cost() == {"count": 0, "mean": None, "max": 0.0}
    _put(inbox, _gains(1))  # seq 1 again is fine from a fresh start, the sample is forgotten
    assert inbox.rejections == {"gains:unknown_state": 1}
    _send(inbox, 3, 1.0)
    _put(inbox, _gains(2))
    assert inbox.take() is not None and inbox.wait(0.0) is False


def test_the_callback_only_queues_and_the_loop_checks_within_its_slack():
    inbox = _inbox()
    _send(inbox, 3, 1.0)
    inbox(_gains(1))
    inbox(_gains(1))  # a replay: refused only once checked
    assert inbox.take() is None and not inbox.rejections
    assert inbox.wait(0.0)  # an arrival wakes a waiting loop
    assert inbox.drain(until=0.0) == 0  # no slack left: stays queued
    assert inbox.wait(0.0)  # and a waiting loop still finds it
    assert inbox.drain() == 2 and inbox.drain() == 0
    assert inbox.take().t0 == 1.0 and inbox.refused() == {"gains:replay": 1}


def test_a_flood_is_dropped_at_a_full_queue_and_counted():
    inbox = _inbox()
    _send(inbox, 3, 1.0)
    for seq in range(1, QUEUE + 11):
        inbox(_gains(seq))
    assert inbox.refused() == {"gains:queue_full": 10}
    assert inbox.drain() == QUEUE and inbox.counts["gains_same_instant"] == QUEUE - 1
    assert inbox.take().t0 == 1.0
