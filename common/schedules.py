"""Reference-stiffness schedules K_ref(t) as data.

A schedule is a small frozen dataclass with a ``kind``; :func:`evaluate` is the one function
that turns any schedule into the m×m matrix K_ref(t), everywhere (loop, MPC, supervisor).
Schedules serialise to plain dicts (:func:`to_dict` / :func:`from_dict`) so they can travel in
msgpack or JSON. Every matrix-valued field accepts a full m×m matrix, an m-vector (a diagonal)
or a scalar (a multiple of the identity) when ``m`` is known.

Kinds (t in [s], stiffness in [N/m] for translations and [Nm/rad] for rotations):

- ``constant``: K.
- ``sinusoid``: offset + amplitude ⊙ sin(omega ⊙ t + phase), entry-wise (omega in [rad/s]);
  a scalar omega or phase applies to every entry.
- ``steps``: values[k] from times[k] on (values[0] before times[0]).
- ``ramp``: start until t0, linear to end at t1, end afterwards.
- ``table``: piecewise-linear through (times[k], values[k]), held constant outside.

Checking a schedule over a time span (finite, symmetric, positive definite) is
:mod:`.schedule_validation`'s job.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import ScheduleError
from .inputs import number, numeric_array


def as_matrix(value: Any, m: int, what: str = "value") -> np.ndarray:
    """A scalar, an m-vector (diagonal) or an m×m matrix as an m×m float array."""
    arr = np.array(value, dtype=float)
    if arr.ndim == 0:
        return arr * np.eye(m)
    if arr.shape == (m,):
        return np.diag(arr)
    if arr.shape == (m, m):
        return arr
    raise ScheduleError(
        f"{what} has shape {arr.shape}: give a scalar, a {m}-vector (diagonal) or a {m}×{m} matrix"
    )


def _matrix_field(value: Any, m: int | None, what: str) -> np.ndarray:
    arr = np.array(value, dtype=float)
    if m is None:
        if arr.ndim != 2 or arr.shape[0] != arr.shape[1]:
            raise ScheduleError(f"{what}: give an m×m matrix, or pass m for vectors/scalars")
        m = arr.shape[0]
    return as_matrix(arr, m, what)


def _stack(values: Any, m: int | None, what: str) -> np.ndarray:
    if len(values) == 0:
        raise ScheduleError(f"{what} is empty: give at least one matrix")
    first = _matrix_field(values[0], m, f"{what}[0]")
    size = first.shape[0]
    return np.stack([_matrix_field(v, size, f"{what}[{k}]") for k, v in enumerate(values)])


def _times(times: Any, count: int, what: str) -> np.ndarray:
    t = np.array(times, dtype=float).ravel()
    if t.size != count:
        raise ScheduleError(f"{what}: {t.size} times for {count} values; give one time per value")
    if not np.all(np.isfinite(t)):
        raise ScheduleError(f"{what}: times must be finite")
    if np.any(np.diff(t) <= 0):
        raise ScheduleError(f"{what}: times must increase strictly, got {t.tolist()}")
    return t


@dataclass(frozen=True)
class Constant:
    K: np.ndarray
    kind = "constant"

    def __post_init__(self):
        object.__setattr__(self, "K", _matrix_field(self.K, None, "constant.K"))


@dataclass(frozen=True)
class Sinusoid:
    offset: np.ndarray
    amplitude: np.ndarray
    omega: np.ndarray
    phase: np.ndarray
    kind = "sinusoid"

    def __post_init__(self):
        offset = _matrix_field(self.offset, None, "sinusoid.offset")
        m = offset.shape[0]
        object.__setattr__(self, "offset", offset)
        for name in ("amplitude", "omega", "phase"):
            value = getattr(self, name)
            arr = np.array(value, dtype=float)
            if arr.ndim == 0 and name != "amplitude":
                arr = np.full((m, m), float(arr))
            object.__setattr__(self, name, as_matrix(arr, m, f"sinusoid.{name}"))
        # ``argument``: (ω, φ) where every entry has the same (the usual case), else None:
        # then one sine per instant, the same one each entry's would be
        uniform = bool(np.all(self.omega == self.omega.flat[0]) and
                       np.all(self.phase == self.phase.flat[0]))
        object.__setattr__(self, "argument", (float(self.omega.flat[0]),
                                               float(self.phase.flat[0])) if uniform else None)


@dataclass(frozen=True)
class Steps:
    times: np.ndarray
    values: np.ndarray
    kind = "steps"

    def __post_init__(self):
        values = _stack(self.values, None, "steps.values")
        object.__setattr__(self, "values", values)
        object.__setattr__(self, "times", _times(self.times, len(values), "steps"))


@dataclass(frozen=True)
class Table:
    times: np.ndarray
    values: np.ndarray
    kind = "table"

    def __post_init__(self):
        values = _stack(self.values, None, "table.values")
        object.__setattr__(self, "values", values)
        object.__setattr__(self, "times", _times(self.times, len(values), "table"))


@dataclass(frozen=True)
class Ramp:
    start: np.ndarray
    end: np.ndarray
    t0: float
    t1: float
    kind = "ramp"

    def __post_init__(self):
        start = _matrix_field(self.start, None, "ramp.start")
        object.__setattr__(self, "start", start)
        object.__setattr__(self, "end", as_matrix(self.end, start.shape[0], "ramp.end"))
        if not (np.isfinite(self.t0) and np.isfinite(self.t1) and self.t1 > self.t0):
            raise ScheduleError(f"ramp: need finite t0 < t1, got t0={self.t0}, t1={self.t1}")


Schedule = Constant | Sinusoid | Steps | Table | Ramp

_KINDS = {cls.kind: cls for cls in (Constant, Sinusoid, Steps, Table, Ramp)}


def dimension(schedule: Schedule) -> int:
    """Task dimension m of a schedule."""
    match schedule:
        case Constant(K=K):
            return K.shape[0]
        case Sinusoid(offset=offset):
            return offset.shape[0]
        case Steps(values=values) | Table(values=values):
            return values.shape[1]
        case Ramp(start=start):
            return start.shape[0]
    raise ScheduleError(f"not a schedule: {schedule!r}")


def evaluate(schedule: Schedule, t: float) -> np.ndarray:
    """K_ref(t), an m×m array (a new array; callers may modify it)."""
    match schedule:
        case Constant(K=K):
            return K.copy()
        case Sinusoid(offset=o, amplitude=a, omega=w, phase=ph):
            if schedule.argument is not None:
                w, ph = schedule.argument
            return o + a * np.sin(w * t + ph)
        case Steps(times=times, values=values):
            k = int(np.searchsorted(times, t, side="right")) - 1
            return values[max(k, 0)].copy()
        case Table(times=times, values=values):
            if t <= times[0]:
                return values[0].copy()
            if t >= times[-1]:
                return values[-1].copy()
            k = int(np.searchsorted(times, t, side="right")) - 1
            s = (t - times[k]) / (times[k + 1] - times[k])
            return (1.0 - s) * values[k] + s * values[k + 1]
        case Ramp(start=start, end=end, t0=t0, t1=t1):
            s = min(max((t - t0) / (t1 - t0), 0.0), 1.0)
            return (1.0 - s) * start + s * end
    raise ScheduleError(f"not a schedule: {schedule!r}")


def evaluate_many(schedule: Schedule, times: np.ndarray) -> np.ndarray:
    """K_ref at each of ``times``, shape (len(times), m, m): :func:`evaluate` at each, with a
    constant or a sinusoid evaluated for all its instants at once."""
    times = np.ravel(np.asarray(times, dtype=float))
    match schedule:
        case Constant(K=K):
            return np.broadcast_to(K, (len(times), *K.shape)).copy()
        case Sinusoid(offset=o, amplitude=a, omega=w, phase=ph):
            return o + a * np.sin(w * times[:, None, None] + ph)
    return np.stack([evaluate(schedule, float(t)) for t in times])


def to_dict(schedule: Schedule) -> dict[str, Any]:
    """Plain-dict form with ``kind`` and lists (msgpack/JSON friendly)."""
    out: dict[str, Any] = {"kind": schedule.kind}
    for name in schedule.__dataclass_fields__:
        value = getattr(schedule, name)
        out[name] = value.tolist() if isinstance(value, np.ndarray) else float(value)
    return out


def from_dict(data: dict[str, Any], m: int | None = None) -> Schedule:
    """Build a schedule from its dict form; ``m`` lets vectors and scalars stand for matrices.

    Raises:
        ScheduleError: unknown kind, missing or unknown fields, bad shapes.
    """
    if not isinstance(data, dict) or "kind" not in data:
        raise ScheduleError("a schedule is a mapping with a 'kind': " + ", ".join(_KINDS))
    kind = data["kind"]
    if not isinstance(kind, str) or kind not in _KINDS:
        raise ScheduleError(f"unknown schedule kind {kind!r}: use one of {', '.join(_KINDS)}")
    cls = _KINDS[kind]
    fields = list(cls.__dataclass_fields__)
    given = {k: v for k, v in data.items() if k != "kind"}
    unknown = sorted(set(given) - set(fields))
    if unknown:
        raise ScheduleError(f"{kind}: unknown fields {unknown}; expected {fields}")
    defaults = {"sinusoid": {"phase": 0.0}}.get(kind, {})
    missing = [f for f in fields if f not in given and f not in defaults]
    if missing:
        raise ScheduleError(f"{kind}: missing fields {missing}")
    args = {name: _numbers(kind, name, value) for name, value in {**defaults, **given}.items()}
    if m is not None:
        matrix_fields = {
            "constant": ["K"],
            "sinusoid": ["offset", "amplitude", "omega", "phase"],
            "ramp": ["start", "end"],
        }.get(kind, [])
        for name in matrix_fields:
            if name in ("omega", "phase") and np.ndim(args[name]) == 0:
                args[name] = np.full((m, m), float(args[name]))  # a scalar means every entry
            else:
                args[name] = as_matrix(args[name], m, f"{kind}.{name}")
        if kind in ("steps", "table"):
            args["values"] = [as_matrix(v, m, f"{kind}.values[{k}]")
                              for k, v in enumerate(args["values"])]
    try:
        return cls(**args)
    except (TypeError, ValueError) as exc:
        if isinstance(exc, ScheduleError):
            raise
        raise ScheduleError(f"{kind}: {exc}") from exc


def _numbers(kind: str, name: str, value: Any) -> Any:
    """A field's value with its numbers checked: t0 and t1 are numbers, times a list of them,
    values a list of matrices, every other field a matrix (a number, a vector or rows)."""
    what = f"{kind}.{name}"
    if name in ("t0", "t1"):
        return number(value, what, ScheduleError)
    if name == "values":
        if not isinstance(value, list) or not value:
            raise ScheduleError(f"{what} must be a non-empty list of matrices")
        return [numeric_array(v, f"{what}[{k}]", 2, ScheduleError) for k, v in enumerate(value)]
    return numeric_array(value, what, 1 if name == "times" else 2, ScheduleError)
