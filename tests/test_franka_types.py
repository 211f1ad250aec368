"""What the Franka plant reports, without a robot: cycle counts, fault names, the extra."""

import sys

import pytest

from vicmpc.common.franka_types import CycleCount, FrankaError, load_pylibfranka, names_in


def test_cycle_count_on_the_robot_clock():
    count = CycleCount()
    for t in (0.010, 0.011, 0.012, 0.015, 0.016):  # 2 periods lost before 0.015
        count.add(t)
    assert (count.cycles, count.late) == (5, 2)
    assert count.longest_gap == pytest.approx(0.003)
    count.restart()
    count.add(9.0)  # a new motion: the pause since the last is not a late cycle
    assert (count.cycles, count.late) == (6, 2)


def test_the_lowest_success_rate_counts_full_windows_of_one_motion():
    count = CycleCount()
    rates = [1.0] * 50 + [0.5] + [1.0] * 49 + [0.97] + [0.99] * 10  # a ramp-up, then a window
    for k, rate in enumerate(rates):
        count.add(k * 1e-3, rate)
    assert count.lowest_rate == 0.97
    count.restart()
    count.add(9.0, 0.0)  # a new motion's first states: the robot's window is filling again
    assert count.lowest_rate == 0.97


def test_error_names_from_a_reflex_message():
    message = ('libfranka: Move command aborted: motion aborted by reflex! '
               '["communication_constraints_violation", "controller_torque_discontinuity"]')
    assert names_in(message) == ("communication_constraints_violation",
                                 "controller_torque_discontinuity")
    assert names_in("libfranka: Connection to FCI refused.") == ()


def test_missing_pylibfranka_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "pylibfranka", None)
    with pytest.raises(FrankaError, match=r"vicmpc\[franka\]"):
        load_pylibfranka()
