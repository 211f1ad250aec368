"""Schedules checked over a span: the paper's pass, a bad one says which entry and why, and a
receiver bounds the instants it samples."""

import pytest

from vicmpc.common.errors import ScheduleError
from vicmpc.common.schedule_validation import MAX_SAMPLES, _check_times, validate
from vicmpc.common.schedules import from_dict


def test_paper_schedules_are_valid():
    validate(from_dict({"kind": "sinusoid", "offset": [100, 200, 200, 50, 50, 50],
                        "amplitude": [75, 0, 0, 0, 0, 0], "omega": 2.0}, m=6), 0, 30)
    validate(from_dict({"kind": "sinusoid", "offset": 12.0, "amplitude": 10.0,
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
        validate(from_dict(data, m=2), *span)


def test_a_receiver_bounds_the_instants_a_fast_sinusoid_asks_for():
    """24 samples per period of 1e9 rad/s ask for the cap; ``max_samples`` bounds the work."""
    fast = from_dict({"kind": "sinusoid", "offset": [600.0] * 6, "amplitude": [300.0] * 6,
                      "omega": 1e9}, m=6)
    assert len(_check_times(fast, 0.0, 1.0, 16)) == MAX_SAMPLES
    assert len(_check_times(fast, 0.0, 1.0, 16, max_samples=16)) == 16
    validate(fast, 0.0, 1.0, min_samples=16, max_samples=16)
