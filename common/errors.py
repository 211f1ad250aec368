"""Exception hierarchy. Every message says what was wrong and what to do about it."""

from __future__ import annotations


class VicmpcError(Exception):
    """Base class of every error raised by vicmpc."""


class ModelError(VicmpcError):
    """A robot model file is missing or inconsistent."""


class ScheduleError(VicmpcError, ValueError):
    """A reference-stiffness schedule is malformed, not finite, not symmetric or not SPD."""


class ProblemError(VicmpcError, ValueError):
    """An optimal control problem has wrong shapes or invalid values."""


class GainError(VicmpcError, ValueError):
    """Gains (stiffness, damping, eigenvalues) are invalid and must not reach the robot."""


class ScenarioError(VicmpcError, ValueError):
    """An unknown scenario or strategy name, or inconsistent scenario options."""
