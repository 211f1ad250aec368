"""Reference-stiffness schedules: evaluation, serialisation, validation."""

import json

import numpy as np
import pytest

from vicmpc.common import schedules as S
from vicmpc.common.errors import ScheduleError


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
    S.validate(again, 0.0, 2.0)
    assert S.dimension(again) == 2


def test_paper_schedules_are_valid():
    S.validate(S.from_dict({"kind": "sinusoid", "offset": [100, 200, 200, 50, 50, 50],
                            "amplitude": [75, 0, 0, 0, 0, 0], "omega": 2.0}, m=6), 0, 30)
    S.validate(S.from_dict({"kind": "sinusoid", "offset": 12.0, "amplitude": 10.0,
                            "omega": 1.0}, m=1), 0, 60)


@pytest.mark.parametrize(
    ("data", "span", "message"),
    [
        ({"kind": "sinusoid", "offset": [10, 20], "amplitude": [15, 0], "omega": 1.0},
         (0, 10), r"entry \(0,0\) reaches -5"),
        ({"kind": "constant", "K": [[1.0, 2.0], [0.0, 1.0]]}, (0, 1), "not symmetric"),
        ({"kind": "constant", "K": [[1.0, 3.0], [3.0, 1.0]]}, (0, 1), "not positive definite"),
        ({"kind": "table", "times": [0, 1, 2], "values": [10, 20, -5]}, (0, 3),
         "not positive definite"),
        ({"kind": "constant", "K": [float("nan"), 1.0]}, (0, 1), "non-finite entry"),
        # off-diagonal sinusoid: SPD only part of the time, found by sampling
        ({"kind": "sinusoid", "offset": [[10, 0], [0, 10]], "amplitude": [[0, 12], [12, 0]],
          "omega": 3.0}, (0, 2), "not positive definite"),
    ],
)
def test_invalid_schedules_say_which_entry_and_why(data, span, message):
    with pytest.raises(ScheduleError, match=message):
        S.validate(S.from_dict(data, m=2), *span)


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


def test_a_receiver_bounds_the_instants_a_fast_sinusoid_asks_for():
    """24 samples per period of 1e9 rad/s ask for the cap; ``max_samples`` bounds the work."""
    fast = S.from_dict({"kind": "sinusoid", "offset": [600.0] * 6, "amplitude": [300.0] * 6,
                        "omega": 1e9}, m=6)
    assert len(S._check_times(fast, 0.0, 1.0, 16)) == S.MAX_SAMPLES
    assert len(S._check_times(fast, 0.0, 1.0, 16, max_samples=16)) == 16
    S.validate(fast, 0.0, 1.0, min_samples=16, max_samples=16)
