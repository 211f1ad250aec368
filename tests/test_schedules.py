"""Reference-stiffness schedules: evaluation, serialisation."""

import json

import numpy as np
import pytest

from vicmpc.common import schedules as S
from vicmpc.common.errors import ScheduleError
from vicmpc.common.schedule_validation import validate


def test_kinds_evaluate():
    c = S.from_dict({"kind": "constant", "K": [1.0, 2.0]}, m=2)
    assert np.array_equal(S.evaluate(c, 5.0), np.diag([1.0, 2.0]))
    s = S.from_dict({"kind": "sinusoid", "offset": [600, 600], "amplitude": [0, 100],
                     "omega": 1.0}, m=2)
    assert S.evaluate(s, np.pi / 2)[1, 1] == pytest.approx(700.0)
    assert S.evaluate(s, np.pi / 2)[0, 1] == 0.0
    st = S.from_dict({"kind": "steps", "times": [1.0, 2.0], "values": [10.0, 20.0]}, m=1)
    assert [S.evaluate(st, t)[0, 0] for t in (0.0, 1.0, 1.5, 2.5)] == [10, 10, 10, 20]
    r = S.from_dict({"kind": "ramp", "start": 10.0, "end": 30.0, "t0": 1.0, "t1": 3.0}, m=1)
    assert [S.evaluate(r, t)[0, 0] for t in (0.0, 2.0, 4.0)] == [10, 20, 30]
    tb = S.from_dict({"kind": "table", "times": [0, 1, 3], "values": [0.5, 1.5, 3.5]}, m=1)
    assert [S.evaluate(tb, t)[0, 0] for t in (-1, 0.5, 2, 9)] == [0.5, 1.0, 2.5, 3.5]


def test_full_matrices_and_round_trip():
    K = [[600.0, 50.0], [50.0, 300.0]]
    sched = S.from_dict({"kind": "table", "times": [0.0, 1.0], "values": [K, K]})
    again = S.from_dict(json.loads(json.dumps(S.to_dict(sched))))
    assert np.array_equal(S.evaluate(again, 0.3), np.array(K))
    validate(again, 0.0, 2.0)
    assert S.dimension(again) == 2


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"kind": "wobble"}, "unknown schedule kind"),
        ({"K": 1.0}, "mapping with a 'kind'"),
        ({"kind": "constant"}, "missing fields"),
        ({"kind": "constant", "K": 1.0, "extra": 1}, "unknown fields"),
        ({"kind": "constant", "K": [1.0, 2.0, 3.0]}, "shape"),
        ({"kind": "steps", "times": [1.0, 0.5], "values": [1.0, 2.0]}, "increase strictly"),
        ({"kind": "steps", "times": [1.0], "values": [1.0, 2.0]}, "one time per value"),
        ({"kind": "ramp", "start": 1.0, "end": 2.0, "t0": 2.0, "t1": 1.0}, "t0 < t1"),
    ],
)
def test_malformed_schedules(data, message):
    with pytest.raises(ScheduleError, match=message):
        S.from_dict(data, m=2)


@pytest.mark.parametrize("omega, phase", [(2.0, 0.3), (np.diag([1.0, 2.0]) + 1.0, 0.0),
                                          (1.0, np.array([[0.0, 0.1], [0.1, 0.0]]))])
def test_a_sinusoid_is_each_entry_s_sine(omega, phase):
    """K_ref(t) = offset + amplitude ⊙ sin(ω ⊙ t + φ), bit for bit, whether ω and φ are one
    value for every entry (one sine per instant) or differ between entries."""
    schedule = S.Sinusoid(offset=np.diag([300.0, 200.0]), amplitude=np.full((2, 2), 40.0),
                          omega=omega, phase=phase)
    w, ph = np.broadcast_to(omega, (2, 2)), np.broadcast_to(phase, (2, 2))
    for t in np.random.default_rng(4).uniform(0.0, 50.0, 200):
        expected = schedule.offset + schedule.amplitude * np.array(
            [[np.sin(w[i, j] * t + ph[i, j]) for j in range(2)] for i in range(2)])
        assert np.array_equal(S.evaluate(schedule, float(t)), expected)
