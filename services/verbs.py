"""What each ``cmd/<verb>`` query may carry, checked before a service acts on it.

A query's arguments arrive as a msgpack map from anyone who can reach the queryable. Each verb
takes only the arguments listed in :data:`ARGUMENTS`, each of its type and range; an unknown
argument, a wrong type (``true`` where a number is meant, ``"7"`` for an integer) or a value out
of range refuses the whole query. Without this, ``stop {"until": 0}`` stopped the loop, a
``reset`` with any unknown argument reset the MPC, and ``config`` took ``plan_max_age: NaN``
(never stale). A verb not listed here is left to its handler.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from vicmpc.common.loopcore import STRATEGIES
from vicmpc.common.scenarios import SCENARIOS

#: Largest --decimation the loop accepts over the network (a state sample every 1000 ticks).
MAX_DECIMATION = 1000
#: Longest plan age settable over the network [s] (a plan spans its horizon T, a second or
#: so; only ``hold_first`` follows one longer).
MAX_PLAN_AGE = 60.0


def _number(low: float, low_open: bool = False,
            high: float = math.inf) -> Callable[[Any], str | None]:
    def check(value: Any) -> str | None:
        if isinstance(value, bool) or not isinstance(value, int | float):
            return "must be a number"
        if not math.isfinite(value) or value < low or (low_open and value == low) \
                or value > high:
            upper = f" and ≤ {high:g}" if math.isfinite(high) else ""
            return f"must be a finite number {'>' if low_open else '≥'} {low:g}{upper}"
        return None
    return check


def _choice(names: tuple[str, ...]) -> Callable[[Any], str | None]:
    def check(value: Any) -> str | None:
        return None if isinstance(value, str) and value in names else \
            f"must be one of {', '.join(names)}"
    return check


def _optional(check: Callable[[Any], str | None]) -> Callable[[Any], str | None]:
    return lambda value: None if value is None else check(value)


def _boolean(value: Any) -> str | None:
    return None if isinstance(value, bool) else "must be true or false"


def _decimation(value: Any) -> str | None:
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= MAX_DECIMATION:
        return f"must be an integer in 1..{MAX_DECIMATION}"
    return None


#: The settings ``config {"set": {...}}`` may change, and their checks.
SETTINGS: dict[str, Callable[[Any], str | None]] = {
    "decimation": _decimation,
    "plan_max_age": _number(0.0, low_open=True, high=MAX_PLAN_AGE),  # seconds
}


def _settings(value: Any) -> str | None:
    if not isinstance(value, dict):
        return "must be a map of settings"
    for name, setting in value.items():
        if name not in SETTINGS:
            return f"cannot set {name!r}: settable are {', '.join(SETTINGS)}"
        problem = SETTINGS[name](setting)
        if problem:
            return f"{name} {problem}"
    return None


#: Per verb, its arguments and their checks (each returns a problem, or None).
ARGUMENTS: dict[str, dict[str, Callable[[Any], str | None]]] = {
    "start": {"until": _optional(_number(0.0))},  # loop time [s]
    "stop": {},
    "reset": {"scenario": _choice(SCENARIOS), "strategy": _choice(STRATEGIES),
              "friction": _optional(_boolean), "start": _boolean},
    "strategy": {"name": _choice(STRATEGIES)},
    "recover": {},
    "config": {"set": _settings},
}
#: Arguments a verb cannot do without.
REQUIRED = {"strategy": ("name",)}


def check_arguments(verb: str, args: dict[str, Any]) -> dict[str, Any]:
    """``args`` if ``verb`` may take them.

    Raises:
        ValueError: naming the argument and what to give instead.
    """
    allowed = ARGUMENTS.get(verb)
    if allowed is None:
        return args
    unknown = sorted(map(str, set(args) - set(allowed)))
    if unknown:
        takes = ", ".join(allowed) or "no arguments"
        raise ValueError(f"{verb} takes {takes}; unknown: {', '.join(unknown)}")
    missing = [name for name in REQUIRED.get(verb, ()) if name not in args]
    if missing:
        raise ValueError(f"{verb} needs {', '.join(missing)}")
    for name, value in args.items():
        problem = allowed[name](value)
        if problem:
            raise ValueError(f"{verb}: {name} {problem}")
    return args
