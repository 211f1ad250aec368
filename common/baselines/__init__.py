"""Baseline gain strategies beside the paper's: ``filtered`` (franka_ros's gain filter),
``tank`` (Ferraguti et al. 2013's energy tank), ``condition`` (Kronander & Billard 2016's
stability condition). Each implements :class:`..strategies.Strategy` and can start from the
gains applied when it is switched in.
"""

from __future__ import annotations

from ..strategies import Gains, Strategy
from .condition import ConditionStrategy
from .filtered import FilteredStrategy
from .tank import TankSettings, TankStrategy

BASELINES = ("filtered", "tank", "condition")


def make_baseline(name: str, scenario, current: Gains | None = None) -> Strategy:
    """A baseline by name for a scenario (:class:`..scenarios.Scenario`), starting from the
    ``current`` gains when given."""
    dt = scenario.robot.dt
    if name == "filtered":
        return FilteredStrategy(scenario.naive_damping, dt, initial=current)
    if name == "tank":
        return TankStrategy(scenario.naive_damping, TankSettings(), initial=current)
    if name == "condition":
        return ConditionStrategy(scenario.mpc.xi_ref, dt, initial=current)
    raise ValueError(f"{name!r} is not one of {BASELINES}")


__all__ = ["BASELINES", "ConditionStrategy", "FilteredStrategy", "TankSettings", "TankStrategy",
           "make_baseline"]
