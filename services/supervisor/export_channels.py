"""The channels a trace becomes in an MCAP recording (:mod:`.export`): names, fields, units.

Every per-tick quantity is a channel ``/<name>`` of message ``vicmpc.<name>`` with one field per
component (``x … rz``, ``j1 … jn``, ``<row>_<column>``, ``slot_x …``); ``/gain_source``,
``/safety`` and ``/solve`` (at each t_j) follow. Log time = loop time [ns]; the channel
metadata holds the ``units`` (JSON, field → unit) and a ``description``. The channel table is
in docs/recordings.md.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from vicmpc.common.dynamics import FULL_TASK, SLIDE_X_TASK
from vicmpc.common.errors import VicmpcError
from vicmpc.common.loopcore import SOURCES
from vicmpc.common.passivity import PASSIVITY_UNITS
from vicmpc.common.safety import REFLEXES

#: per-tick quantities: (component kind, unit template, description). In a template {d} is
#: the displacement unit and {f} the force unit of a component (m and N for translations and
#: slides, rad and Nm for rotations and hinges); a matrix entry takes {f} from its row and
#: {d} from its column.
QUANTITIES: dict[str, tuple[str, str, str]] = {
    "x_err": ("task", "{d}", "task error x̃ (rotations: log of R_refᵀR, reference frame)"),
    "xd_err": ("task", "{d}/s", "task error rate"),
    "K_d": ("matrix", "{f}/{d}", "applied stiffness K_d"),
    "D_d": ("matrix", "{f} s/{d}", "applied damping D_d"),
    "K_ref": ("matrix", "{f}/{d}", "reference stiffness K_ref(t)"),
    "tau": ("joint", "{f}", "commanded joint torque after the guards"),
    "q": ("joint", "{d}", "joint positions"),
    "qd": ("joint", "{d}/s", "joint velocities"),
    "F_ext": ("task", "{f}", "applied wrench in task coordinates (emulator oracle)"),
    "F_ext_hat": ("task", "{f}", "momentum-observer estimate of F_ext, task coordinates"),
    "wrench": ("wrench", "{f}", "applied wrench [f; τ] at the flange, world frame (oracle)"),
    "v": ("slot", "1/s^2", "applied transformed stiffness eigenvalues (NaN if unused)"),
    "xi": ("slot", "1", "applied damping ratios (NaN if unused)"),
    "v_ref": ("slot", "1/s^2", "reference transformed stiffness eigenvalues"),
    "ee_position": ("position", "{d}", "flange position, world frame"),
    **{name: ("scalar", unit, text) for name, (unit, text) in PASSIVITY_UNITS.items()},
}
_UNITS = {"lin": {"d": "m", "f": "N"}, "ang": {"d": "rad", "f": "Nm"}}
#: the robot model of a trace, by its joint count
MODELS = {7: "fr3", 1: "mass1d"}


@dataclass(frozen=True)
class Components:
    """The named components of one quantity and the kind (lin/ang) that sets their units."""

    names: list[str]
    kinds: list[str]


def _axes(info: dict, m: int) -> Components:
    """The task coordinates' names: the run's, else those of the FR3's or the slide's task."""
    names = info.get("axis_names")
    if not names:
        known = {6: FULL_TASK, 1: SLIDE_X_TASK}
        names = known[m].axis_names() if m in known else [f"a{k}" for k in range(m)]
    return Components(list(names), ["ang" if n.startswith("r") else "lin" for n in names])


def _components(kind: str, task: Components,
                joints: Components) -> tuple[Components, Components | None]:
    """Row components and, for a matrix, column components."""
    if kind == "matrix":
        return task, task
    if kind == "joint":
        return joints, None
    if kind == "wrench":
        return Components(["fx", "fy", "fz", "tx", "ty", "tz"], ["lin"] * 3 + ["ang"] * 3), None
    if kind == "position":
        return Components(["x", "y", "z"], ["lin"] * 3), None
    if kind == "slot":
        return Components([f"slot_{n}" for n in task.names], task.kinds), None
    if kind == "scalar":
        return Components(["value"], ["lin"]), None
    return task, None


def _fields(key: str, task: Components,
            joints: Components) -> tuple[list[str], dict[str, str]]:
    """Field names (row-major for matrices) and their units."""
    kind, template, _ = QUANTITIES[key]
    rows, cols = _components(kind, task, joints)
    if cols is None:
        units = {n: template.format(**_UNITS[k]) for n, k in zip(rows.names, rows.kinds,
                                                                  strict=True)}
        return rows.names, units
    units = {}
    for rn, rk in zip(rows.names, rows.kinds, strict=True):
        for cn, ck in zip(cols.names, cols.kinds, strict=True):
            units[f"{rn}_{cn}"] = template.format(f=_UNITS[rk]["f"], d=_UNITS[ck]["d"])
    return list(units), units


def _ns(t: float) -> int:
    return int(round(t * 1e9))


@dataclass
class Stream:
    """One channel: its message type, units and a function yielding each message's fields."""

    name: str
    fields: list[tuple[str, str]]  #: (field name, protobuf scalar type: double, int64, …)
    metadata: dict[str, str]
    times: np.ndarray  #: log times [ns] (S,)
    rows: Callable[[], Iterator[dict]]


def _quantity_stream(key: str, array: np.ndarray, times: np.ndarray, task: Components,
                     joints: Components) -> Stream:
    names, units = _fields(key, task, joints)
    flat = array.reshape(len(times), -1)
    if flat.shape[1] != len(names):
        raise VicmpcError(f"trace array {key} has shape {array.shape}: expected "
                          f"{len(names)} components per tick ({', '.join(names[:6])}…)")
    return Stream(key, [(n, "double") for n in names],
                  {"units": json.dumps(units), "description": QUANTITIES[key][2]}, times,
                  _row_dicts(names, flat))


def _row_dicts(names: list[str], flat: np.ndarray) -> Callable[[], Iterator[dict]]:
    """A function yielding each row of ``flat`` (S, len(names)) as {name: value}."""
    def rows() -> Iterator[dict]:
        for row in flat.tolist():
            yield dict(zip(names, row, strict=True))

    return rows


def _unknown_stream(key: str, array: np.ndarray, times: np.ndarray) -> Stream:
    """A per-tick array the unit table does not know: exported, its unit marked unknown."""
    flat = array.reshape(len(times), -1)
    names = ["value"] if array.ndim == 1 else [f"c{k}" for k in range(flat.shape[1])]
    return Stream(key, [(n, "double") for n in names],
                  {"units": json.dumps({n: "unknown" for n in names}),
                   "description": f"trace array {key} (not in the exporter's unit table)"},
                  times, _row_dicts(names, flat))


#: The per-tick code arrays: their names, and what the stream's description says.
_CODES = {"gain_source": (SOURCES, "where the gains came from: "),
          "safety": (REFLEXES, "the latched safety stop (none when empty): ")}


def _code_stream(key: str, codes: np.ndarray, times: np.ndarray) -> Stream:
    names, what = _CODES[key]

    def rows() -> Iterator[dict]:
        for index in codes.tolist():
            yield {"index": index, "name": names[index]}

    return Stream(key, [("index", "int32"), ("name", "string")],
                  {"units": json.dumps({"index": "1", "name": ""}),
                   "description": what + ", ".join(names)},
                  times, rows)


_SOLVE_FIELDS = (("t_j", "double", "solve_t", "s"), ("wall_s", "double", "solve_wall_s", "s"),
                 ("found", "bool", "solve_found", ""), ("cost", "double", "solve_cost", "1"),
                 ("iterations", "int64", "solve_iterations", "1"),
                 ("status", "string", "solve_status", ""))


def _solve_stream(trace: dict) -> Stream:
    present = [f for f in _SOLVE_FIELDS if f[2] in trace]
    columns = [trace[f[2]].tolist() for f in present]

    def rows() -> Iterator[dict]:
        for values in zip(*columns, strict=True):
            yield {f[0]: v for f, v in zip(present, values, strict=True)}

    return Stream("solve", [(f[0], f[1]) for f in present],
                  {"units": json.dumps({f[0]: f[3] for f in present}),
                   "description": "one MPC solve, logged at its sample time t_j"},
                  log_times(trace["solve_t"]), rows)


def log_times(t: np.ndarray) -> np.ndarray:
    """Loop times [s] as MCAP log times [ns]."""
    return np.array([_ns(x) for x in t.tolist()], dtype=np.int64)


def streams(trace: dict, info: dict) -> list[Stream]:
    """The channels of a trace besides /tf, in a fixed order."""
    times = log_times(trace["t"])
    n = trace["q"].shape[1]
    task = _axes(info, trace["x_err"].shape[1])
    joints = Components([f"j{k + 1}" for k in range(n)], [_joint_kind(n)] * n)
    out = [_quantity_stream(k, trace[k], times, task, joints) for k in QUANTITIES if k in trace]
    out += [_unknown_stream(k, trace[k], times) for k in sorted(trace)
            if k not in QUANTITIES and k != "t" and k not in _CODES and not k.startswith("solve")
            and trace[k].dtype.kind == "f" and len(trace[k]) == len(times)]
    out += [_code_stream(k, trace[k].astype(int), times) for k in _CODES if k in trace]
    out.append(_solve_stream(trace))
    return out


def _joint_kind(n: int) -> str:
    """lin for the slide of the 1-DoF model, ang for the FR3's hinges."""
    return "lin" if MODELS.get(n) == "mass1d" else "ang"
