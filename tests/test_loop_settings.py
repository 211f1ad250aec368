"""The loop's settings reply (common/loop_settings.py): what an MPC builds its problem from."""

import msgpack
import numpy as np
import pytest

from vicmpc.common import protocol as P
from vicmpc.common.kref import TimedSchedule
from vicmpc.common.loop_settings import read_settings, settings_fields
from vicmpc.common.mpc import build_problem
from vicmpc.common.scenarios import make_scenario
from vicmpc.common.schedules import from_dict


def _store(scenario):
    store = TimedSchedule(scenario.schedule)
    store.add(0.3, from_dict({"kind": "constant", "K": [900.0] * 3 + [120.0] * 3}, m=6))
    return store


def _reply(scenario, store, sender="loop-7", **overrides) -> bytes:
    fields = settings_fields(scenario.name, scenario.task.m, scenario.mpc, store.version,
                             store.to_wire())
    fields.update(overrides)
    return P.encode("settings", seq=1, t=0.2, sender=sender, **fields)


def test_the_reply_gives_the_loop_s_problem_exactly():
    scenario = make_scenario("paper-fr3-contact")
    store = _store(scenario)
    settings = read_settings(_reply(scenario, store))
    assert (settings.sender, settings.version, settings.scenario, settings.m) == (
        "loop-7", store.version, scenario.name, 6)
    assert settings.mpc.bounds == scenario.mpc.bounds
    assert settings.kref.ids() == store.ids()
    rng = np.random.default_rng(3)
    z = rng.normal(size=12) * 1e-3
    args = (0.25, z[:6], z[6:], np.eye(6) * 3.0, np.zeros(6))
    theirs = build_problem(settings.mpc, *args, settings.kref)
    ours = build_problem(scenario.mpc, *args, store)
    for name in ("K_ref", "w", "xi_ref", "eps", "z0"):
        assert np.array_equal(getattr(theirs, name), getattr(ours, name)), name
    assert (theirs.T, theirs.eta, theirs.bounds) == (ours.T, ours.eta, ours.bounds)
    assert theirs.K_ref[-1][0, 0] == 900.0  # the commanded schedule is in the horizon


def test_problem_key_tells_a_new_problem_from_a_new_k_ref():
    c, b = make_scenario("paper-fr3-contact"), make_scenario("paper-fr3")
    store = _store(c)
    first = read_settings(_reply(c, store))
    store.add(2.0, from_dict({"kind": "constant", "K": 500.0}, m=6))
    again = read_settings(_reply(c, store))
    assert again.version != first.version and again.problem_key() == first.problem_key()
    other = read_settings(_reply(b, TimedSchedule(b.schedule)))
    assert other.problem_key() != first.problem_key()  # N = 26, not 30


def test_a_reply_reuses_the_schedules_held_already_and_builds_only_new_ones():
    scenario = make_scenario("paper-fr3-contact")
    store = _store(scenario)
    first = read_settings(_reply(scenario, store))
    added = store.add(4.0, from_dict({"kind": "constant", "K": 650.0}, m=6))
    second = read_settings(_reply(scenario, store), first)
    old, new = dict(((s, i), k) for s, i, k in first.kref.entries()), second.kref.entries()
    assert all(k is old[s, i] for s, i, k in new if i != added)  # the same objects
    assert second.kref.at(5.0)[0, 0] == 650.0
    # the same start and id with another content (a loop reset in between): built anew
    store.reset(scenario.schedule)
    store.add(0.3, from_dict({"kind": "constant", "K": 300.0}, m=6))
    third = read_settings(_reply(scenario, store), second)
    assert third.kref.at(1.0)[0, 0] == 300.0
    bad = _reply(scenario, store, schedules=[
        {"start": 0.0, "id": 0, "schedule": {"kind": "constant", "K": [-1.0] * 6}}])
    with pytest.raises(P.ProtocolError, match="not positive definite"):
        read_settings(bad, third)  # id 0 again, but not what was held: checked


@pytest.mark.parametrize(("overrides", "reason"), [
    ({"T": 0.0}, "settings"),
    ({"eta": -1.0}, "settings"),
    ({"bounds": {"v_min_ratio": 2.0, "v_max_ratio": 100.0, "xi_min": 0.01, "xi_max": 3.0}},
     "settings"),
    ({"bounds": {"v_min_ratio": "0.01"}}, "settings"),
    ({"bounds": {"wobble": 1.0}}, "settings"),
    ({"w": np.ones(5)}, "shape"),
    ({"eps": np.ones(10)}, "shape"),
    ({"N": 0}, "invalid"),
    ({"schedules": "all of them"}, "type"),
    ({"schedules": [{"start": 0.0, "id": 0, "schedule": {"kind": "constant", "K": -1.0}}]},
     "schedule"),
    ({"schedules": [{"start": 0.0, "id": 4, "schedule": {"kind": "constant", "K": 1.0}}]},
     "schedule"),
    ({"schedules": [{"start": 0.0, "id": 0, "schedule": {"kind": "constant", "K": 1.0}}] * 65},
     "type"),
])
def test_a_reply_an_mpc_cannot_use_is_refused_with_a_reason(overrides, reason):
    scenario = make_scenario("paper-fr3-contact")
    with pytest.raises(P.ProtocolError) as info:
        read_settings(_reply(scenario, TimedSchedule(scenario.schedule), **overrides))
    assert info.value.reason == reason


def test_a_third_party_reads_the_reply_with_plain_msgpack():
    scenario = make_scenario("paper-1dof")
    raw = msgpack.unpackb(_reply(scenario, TimedSchedule(scenario.schedule)), raw=False)
    assert raw["schema"] == P.SCHEMA and raw["sender"] == "loop-7" and raw["N"] == 100
    assert raw["schedules"][0]["schedule"]["kind"] == "sinusoid"
    assert np.frombuffer(raw["eps"], "<f8").tolist() == [1e-3, 1e-3]
