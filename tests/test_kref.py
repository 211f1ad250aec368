"""The loop's K_ref store (common/kref.py): switching, versions, pruning, the limit, the wire
form."""

import numpy as np
import pytest

from vicmpc.common import schedules as S
from vicmpc.common.errors import ScheduleError
from vicmpc.common.kref import (
    MAX_LEAD,
    MAX_SCHEDULES,
    StartTooLate,
    TimedSchedule,
    TooManySchedules,
)


def _constant(k: float, m: int = 1) -> S.Schedule:
    return S.from_dict({"kind": "constant", "K": k}, m=m)


def test_timed_schedule_switches_at_start_times():
    timed = TimedSchedule(_constant(100.0))
    ramp = S.from_dict({"kind": "ramp", "start": 100.0, "end": 200.0, "t0": 0.0, "t1": 1.0}, m=1)
    ident = timed.add(5.0, ramp)
    assert timed.at(4.9)[0, 0] == 100.0
    assert timed.at(5.5)[0, 0] == pytest.approx(150.0)  # evaluated at t − start
    assert timed.id_at(6.0) == ident and timed.count == 1
    assert timed.drop(ident) and timed.at(6.0)[0, 0] == 100.0
    with pytest.raises(ScheduleError, match="dimensional"):
        timed.add(0.0, S.from_dict({"kind": "constant", "K": [1.0, 1.0]}, m=2))


def test_at_many_equals_at_at_every_instant_across_schedule_changes():
    from vicmpc.common.schedules import Constant, Sinusoid, Steps

    timed = TimedSchedule(Sinusoid(np.diag([600.0, 500.0]), np.diag([100.0, 50.0]), 1.0, 0.3))
    timed.add(0.55, Steps([0.0, 0.1], [np.eye(2) * 300.0, np.eye(2) * 400.0]))
    timed.add(0.8, Constant(np.eye(2) * 200.0))
    times = np.linspace(0.0, 1.2, 31)
    many = timed.at_many(times)
    for k, t in enumerate(times):
        np.testing.assert_allclose(many[k], timed.at(float(t)), rtol=1e-15, atol=1e-12)
    np.testing.assert_allclose(timed.at_many(times[:5]), [timed.at(float(t)) for t in times[:5]],
                               rtol=1e-15)


def test_the_version_moves_with_every_change_of_the_entries_and_only_then():
    timed = TimedSchedule(_constant(100.0))
    versions = [timed.version]
    first = timed.add(1.0, _constant(200.0))
    versions.append(timed.version)
    timed.at(2.0), timed.at_many(np.array([0.0, 2.0]))  # reading changes nothing
    assert timed.version == versions[-1]
    assert not timed.drop(99) and not timed.drop(0)  # nothing removed: no new version
    assert timed.version == versions[-1]
    assert timed.drop(first)
    versions.append(timed.version)
    timed.reset(_constant(300.0))
    versions.append(timed.version)
    assert versions == sorted(set(versions))  # strictly increasing, through a reset too
    assert timed.count == 0 and timed.ids() == [0] and timed.at(0.0)[0, 0] == 300.0


def test_prune_forgets_superseded_schedules_and_keeps_the_initial_one():
    timed = TimedSchedule(_constant(100.0))
    a = timed.add(1.0, _constant(200.0))
    b = timed.add(2.0, _constant(300.0))
    c = timed.add(3.0, _constant(400.0))
    late = timed.add(0.5, _constant(150.0))  # sent last, starts before a: superseded at 1.0
    assert timed.prune(0.7) == 0 and timed.ids() == [0, late, a, b, c]
    version = timed.version
    assert timed.prune(2.5) == 2 and timed.ids() == [0, b, c]
    assert timed.version > version
    assert [timed.at(t)[0, 0] for t in (2.5, 3.5)] == [300.0, 400.0]  # values unchanged
    assert timed.prune(2.6) == 0 and timed.version == version + 1
    assert timed.drop(b) and timed.at(2.5)[0, 0] == 100.0  # b's predecessors are gone


def test_past_the_limit_a_schedule_is_refused_until_some_have_started():
    timed = TimedSchedule(_constant(100.0))
    for k in range(MAX_SCHEDULES):
        timed.add(10.0 + k, _constant(200.0 + k))
    version = timed.version
    with pytest.raises(TooManySchedules, match="waiting to start"):
        timed.add(50.0, _constant(1.0))
    assert timed.version == version and len(timed.ids()) == MAX_SCHEDULES + 1
    timed.prune(12.0)  # three have started: two are superseded
    timed.add(50.0, _constant(1.0))
    assert timed.at(60.0)[0, 0] == 1.0


@pytest.mark.parametrize("start", [5.0 + MAX_LEAD + 1e-6, 1e308, float("inf"), float("nan")])
def test_a_start_past_the_lead_is_refused_and_leaves_the_store_as_it_was(start):
    timed = TimedSchedule(_constant(100.0))
    version = timed.version
    with pytest.raises(StartTooLate, match="closer to its start"):
        timed.add(start, _constant(200.0), now=5.0)
    assert timed.version == version and timed.ids() == [0]
    timed.add(5.0 + MAX_LEAD, _constant(200.0), now=5.0)  # the lead itself is allowed
    timed.add(2.0, _constant(300.0), now=5.0)  # so is a past start
    assert timed.ids() == [0, 2, 1]


def test_the_wire_form_rebuilds_the_same_store():
    timed = TimedSchedule(S.from_dict({"kind": "sinusoid", "offset": [600, 500],
                                       "amplitude": [100, 0], "omega": 2.0}, m=2))
    timed.add(0.4, S.from_dict({"kind": "ramp", "start": 300.0, "end": 900.0, "t0": 0.0,
                                "t1": 1.0}, m=2))
    timed.add(1.1, S.from_dict({"kind": "constant", "K": [700.0, 800.0]}, m=2))
    copy = TimedSchedule.from_wire(timed.to_wire(), 2, timed.version)
    times = np.linspace(0.0, 2.0, 41)
    assert np.array_equal(copy.at_many(times), timed.at_many(times))
    assert copy.ids() == timed.ids() and copy.version == timed.version
    assert copy.add(5.0, _constant(100.0, 2)) == timed.count + 1


@pytest.mark.parametrize(("items", "message"), [
    ([], "entries"),
    ("nope", "entries"),
    ([{"start": 0.0, "id": 1, "schedule": {"kind": "constant", "K": 1.0}}], "id 0"),
    ([{"start": 0.0, "id": 0, "schedule": {"kind": "constant", "K": 1.0}}] * 2, "unique"),
    ([{"start": 0.5, "id": 0, "schedule": {"kind": "constant", "K": 1.0}}], "start 0"),
    ([{"start": "0", "id": 0, "schedule": {"kind": "constant", "K": 1.0}}], "start"),
    ([{"start": 0.0, "id": True, "schedule": {"kind": "constant", "K": 1.0}}], "id"),
    ([{"start": 0.0, "id": 0}], "map of start"),
    ([{"start": 0.0, "id": 0, "schedule": {"kind": "wobble"}}], "unknown schedule kind"),
])
def test_a_bad_wire_form_is_refused_with_a_reason(items, message):
    with pytest.raises(ScheduleError, match=message):
        TimedSchedule.from_wire(items, 1, 0)
