"""The values the Franka plant reports: its state, its faults, its cycle count.

Free of pylibfranka, so that they can be built and tested without the extra ``vicmpc[franka]``;
:mod:`vicmpc.common.franka` fills them from the robot.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from types import ModuleType

import numpy as np

from .errors import VicmpcError
from .plant import PlantState
from .robot import FR3_TORQUE_RATE_LIMIT

#: libfranka's torque-rate target (``kMaxTorqueRate`` = limit − ``kLimitEps``) in [Nm/s]: one
#: epsilon inside the robot's own check, so a command at the limit cannot trip it by rounding.
FRANKA_TORQUE_RATE = FR3_TORQUE_RATE_LIMIT - 1e-3

#: The rate [Nm/s] our guard lets a command move from the ``tau_J_d`` of the state it answers:
#: half of libfranka's. After a late answer the robot's rate check may difference the next
#: command against another reference than that ``tau_J_d`` (see the README's Real robot); the
#: half left over is room for that.
GUARD_TORQUE_RATE = 0.5 * FRANKA_TORQUE_RATE

#: The FCI's control period in [s].
FRANKA_DT = 1e-3


class FrankaError(VicmpcError):
    """The robot cannot be used as asked (no pylibfranka, unreachable, no realtime kernel)."""


def load_pylibfranka() -> ModuleType:
    """The ``pylibfranka`` module, or a :class:`FrankaError` naming the extra to install."""
    try:
        import pylibfranka
    except ImportError as exc:
        raise FrankaError(
            "the Franka plant needs pylibfranka: install the extra with "
            "`pip install 'vicmpc[franka]'` (wheels for CPython 3.10-3.12 on x86-64 Linux)"
        ) from exc
    return pylibfranka


@dataclass(frozen=True)
class FrankaFault:
    """Why the robot stopped a motion.

    Attributes:
        errors: libfranka's error names, e.g. ``("communication_constraints_violation",)``.
        kind: the exception class, ``"ControlException"`` or ``"NetworkException"`` (or the
            class of a refused recovery).
        message: libfranka's message.
        t: plant time of the last state before the fault in [s].
    """

    errors: tuple[str, ...]
    kind: str
    message: str
    t: float

    def describe(self) -> str:
        """One line for a log or a status field."""
        names = ", ".join(self.errors) if self.errors else "no error flags"
        return f"{self.kind}: {names} ({self.message})"


@dataclass(frozen=True)
class FrankaState(PlantState):
    """A :class:`PlantState` with what only the real robot reports.

    ``tau`` is the total torque in vicmpc's convention: the command sent plus our g(q).

    Attributes:
        tau_J_d: the commanded torque the robot holds, gravity excluded, in [Nm] (7,).
        tau_J: measured link-side joint torques in [Nm] (7,).
        tau_ext: the robot's filtered external joint torque estimate in [Nm] (7,).
        F_ext_robot: the robot's external wrench estimate at the end-effector, base frame,
            sign flipped to vicmpc's F_ext (the wrench on the robot), [N, Nm] (6,); None while
            the robot reports zero.
        robot_time: the robot's clock in [s].
        success_rate: the robot's share of the last 100 commands that arrived in time.
        fault: why the motion stopped, None while it runs.
    """

    tau_J_d: np.ndarray
    tau_J: np.ndarray
    tau_ext: np.ndarray
    F_ext_robot: np.ndarray | None
    robot_time: float
    success_rate: float
    fault: FrankaFault | None


@dataclass(frozen=True)
class CollisionThresholds:
    """The robot's contact/collision thresholds (``set_collision_behavior``).

    Above ``upper`` the robot stops with a collision reflex. Defaults: libfranka's examples.

    Attributes:
        torque_lower: joint torque contact thresholds in [Nm] (7,).
        torque_upper: joint torque collision thresholds in [Nm] (7,).
        force_lower: Cartesian wrench contact thresholds in [N, Nm] (6,).
        force_upper: Cartesian wrench collision thresholds in [N, Nm] (6,).
    """

    torque_lower: tuple[float, ...] = (20.0, 20.0, 18.0, 18.0, 16.0, 14.0, 12.0)
    torque_upper: tuple[float, ...] = (20.0, 20.0, 18.0, 18.0, 16.0, 14.0, 12.0)
    force_lower: tuple[float, ...] = (20.0, 20.0, 20.0, 25.0, 25.0, 25.0)
    force_upper: tuple[float, ...] = (20.0, 20.0, 20.0, 25.0, 25.0, 25.0)


def names_in(message: str) -> tuple[str, ...]:
    """The error names libfranka lists in a reflex message (``[...]``)."""
    listed = re.search(r"\[(.*?)\]", message)
    return tuple(re.findall(r'"(\w+)"', listed.group(1))) if listed else ()


@dataclass
class CycleCount:
    """Control cycles counted on the robot's clock: a late cycle is a missed 1 ms period.

    The robot's own figure is :attr:`FrankaState.success_rate`.
    """

    cycles: int = 0  #: states received under torque control
    late: int = 0  #: robot periods that passed without a command of ours
    longest_gap: float = 0.0  #: longest robot time between two states in [s]
    #: the robot's lowest success rate over a full window of 100 commands (1.0 before one)
    lowest_rate: float = 1.0
    _last: float | None = None
    _in_motion: int = 0

    def add(self, robot_time: float, success_rate: float = 1.0) -> None:
        """Count the state stamped ``robot_time`` [s], with the robot's success rate."""
        self.cycles += 1
        self._in_motion += 1
        if self._in_motion > 100:  # the robot's window holds this motion's commands only
            self.lowest_rate = min(self.lowest_rate, success_rate)
        if self._last is not None:
            gap = robot_time - self._last
            self.late += max(0, round(gap / FRANKA_DT) - 1)
            self.longest_gap = max(self.longest_gap, gap)
        self._last = robot_time

    def restart(self) -> None:
        """A new motion: the next state starts a new run of cycles."""
        self._last = None
        self._in_motion = 0
