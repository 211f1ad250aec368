"""A trace as an MCAP recording that Foxglove and Rerun open (``vicmpc export``, ``record``).

``trace.npz`` stays the source of truth; the MCAP file is a view of it. Every message is
protobuf with its schema in the file (a ``FileDescriptorSet``), which both viewers decode:
``/tf`` is a ``foxglove.FrameTransform`` world → flange computed from q by the model; every
per-tick quantity is a channel ``/<name>`` of message ``vicmpc.<name>`` with one field per
component (``x … rz``, ``j1 … jn``, ``<row>_<column>``, ``slot_x …``); ``/gain_source``,
``/safety`` and ``/solve`` (at each t_j) follow. Log time = loop time [ns]; the channel
metadata holds the ``units`` (JSON, field → unit) and a ``description``; the file's metadata
record ``vicmpc`` the run's settings. The channel table is in docs/recordings.md.
"""

from __future__ import annotations

import heapq
import json
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from vicmpc.common.dynamics import FULL_TASK, SLIDE_X_TASK, TaskDynamics
from vicmpc.common.errors import VicmpcError
from vicmpc.common.loopcore import SOURCES
from vicmpc.common.passivity import PASSIVITY_UNITS
from vicmpc.common.robot import load_robot
from vicmpc.common.safety import REFLEXES

#: what ``pip install`` needs for MCAP output
EXTRA = "vicmpc[mcap]"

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
_MODELS = {7: "fr3", 1: "mass1d"}


def _libraries():
    """mcap's writer, foxglove's messages and protobuf, or a clear error naming the extra."""
    try:
        import foxglove.messages as fox
        from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
        from mcap.writer import Writer
    except ImportError as exc:
        raise VicmpcError(f"MCAP output needs the optional extra: pip install '{EXTRA}' "
                          f"({exc.name} is missing)") from exc
    return Writer, fox, (descriptor_pb2, descriptor_pool, message_factory)


def require() -> None:
    """Raise VicmpcError now, before a recording starts, if the extra is not installed."""
    _libraries()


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
class _Stream:
    """One channel: its message type, units and a function yielding each message's fields."""

    name: str
    fields: list[tuple[str, str]]  #: (field name, protobuf scalar type: double, int64, …)
    metadata: dict[str, str]
    times: np.ndarray  #: log times [ns] (S,)
    rows: Callable[[], Iterator[dict]]


def _quantity_stream(key: str, array: np.ndarray, times: np.ndarray, task: Components,
                     joints: Components) -> _Stream:
    names, units = _fields(key, task, joints)
    flat = array.reshape(len(times), -1)
    if flat.shape[1] != len(names):
        raise VicmpcError(f"trace array {key} has shape {array.shape}: expected "
                          f"{len(names)} components per tick ({', '.join(names[:6])}…)")
    return _Stream(key, [(n, "double") for n in names],
                   {"units": json.dumps(units), "description": QUANTITIES[key][2]}, times,
                   _row_dicts(names, flat))


def _row_dicts(names: list[str], flat: np.ndarray) -> Callable[[], Iterator[dict]]:
    """A function yielding each row of ``flat`` (S, len(names)) as {name: value}."""
    def rows() -> Iterator[dict]:
        for row in flat.tolist():
            yield dict(zip(names, row, strict=True))

    return rows


def _unknown_stream(key: str, array: np.ndarray, times: np.ndarray) -> _Stream:
    """A per-tick array the unit table does not know: exported, its unit marked unknown."""
    flat = array.reshape(len(times), -1)
    names = ["value"] if array.ndim == 1 else [f"c{k}" for k in range(flat.shape[1])]
    return _Stream(key, [(n, "double") for n in names],
                   {"units": json.dumps({n: "unknown" for n in names}),
                    "description": f"trace array {key} (not in the exporter's unit table)"},
                   times, _row_dicts(names, flat))


#: The per-tick code arrays: their names, and what the stream's description says.
_CODES = {"gain_source": (SOURCES, "where the gains came from: "),
          "safety": (REFLEXES, "the latched safety stop (none when empty): ")}


def _code_stream(key: str, codes: np.ndarray, times: np.ndarray) -> _Stream:
    names, what = _CODES[key]

    def rows() -> Iterator[dict]:
        for index in codes.tolist():
            yield {"index": index, "name": names[index]}

    return _Stream(key, [("index", "int32"), ("name", "string")],
                   {"units": json.dumps({"index": "1", "name": ""}),
                    "description": what + ", ".join(names)},
                   times, rows)


_SOLVE_FIELDS = (("t_j", "double", "solve_t", "s"), ("wall_s", "double", "solve_wall_s", "s"),
                 ("found", "bool", "solve_found", ""), ("cost", "double", "solve_cost", "1"),
                 ("iterations", "int64", "solve_iterations", "1"),
                 ("status", "string", "solve_status", ""))


def _solve_stream(trace: dict) -> _Stream:
    present = [f for f in _SOLVE_FIELDS if f[2] in trace]
    columns = [trace[f[2]].tolist() for f in present]

    def rows() -> Iterator[dict]:
        for values in zip(*columns, strict=True):
            yield {f[0]: v for f, v in zip(present, values, strict=True)}

    return _Stream("solve", [(f[0], f[1]) for f in present],
                   {"units": json.dumps({f[0]: f[3] for f in present}),
                    "description": "one MPC solve, logged at its sample time t_j"},
                   _log_times(trace["solve_t"]), rows)


def _log_times(t: np.ndarray) -> np.ndarray:
    """Loop times [s] as MCAP log times [ns]."""
    return np.array([_ns(x) for x in t.tolist()], dtype=np.int64)


def streams(trace: dict, info: dict) -> list[_Stream]:
    """The channels of a trace besides /tf, in a fixed order."""
    times = _log_times(trace["t"])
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
    return "lin" if _MODELS.get(n) == "mass1d" else "ang"


def _message_classes(all_streams: list[_Stream], protobuf) -> tuple[dict[str, type], bytes]:
    """Protobuf classes ``vicmpc.<name>`` built at run time and their FileDescriptorSet."""
    pb2, pool_module, factory = protobuf
    proto = pb2.FileDescriptorProto(name="vicmpc/trace.proto", package="vicmpc",
                                    syntax="proto3")
    types = pb2.FieldDescriptorProto
    for stream in all_streams:
        message = proto.message_type.add(name=stream.name)
        for number, (field, kind) in enumerate(stream.fields, start=1):
            message.field.add(name=field, number=number, label=types.LABEL_OPTIONAL,
                              type=getattr(types, f"TYPE_{kind.upper()}"))
    pool = pool_module.DescriptorPool()
    pool.Add(proto)
    classes = {s.name: factory.GetMessageClass(pool.FindMessageTypeByName(f"vicmpc.{s.name}"))
               for s in all_streams}
    return classes, pb2.FileDescriptorSet(file=[proto]).SerializeToString()


def _model_for(trace: dict) -> TaskDynamics:
    n = trace["q"].shape[1]
    if n not in _MODELS:
        raise VicmpcError(f"cannot tell the robot of a trace with {n} joints: export knows "
                          + ", ".join(f"{name} ({k} joints)" for k, name in _MODELS.items()))
    # the pose needs only the model's end-effector frame; the 1-D task fits every robot
    return TaskDynamics(load_robot(_MODELS[n]), SLIDE_X_TASK)


def _transforms(dynamics: TaskDynamics, trace: dict, times: np.ndarray,
                fox) -> Iterator[bytes]:
    """foxglove.FrameTransform world → flange from q, one per tick."""
    for ns, q in zip(times.tolist(), trace["q"], strict=True):
        p, R = dynamics.pose(q)
        quat = pin.Quaternion(R)
        yield fox.FrameTransform(
            timestamp=fox.Timestamp(sec=ns // 10**9, nsec=ns % 10**9),
            parent_frame_id="world", child_frame_id="flange",
            translation=fox.Vector3(x=p[0], y=p[1], z=p[2]),
            rotation=fox.Quaternion(x=quat.x, y=quat.y, z=quat.z, w=quat.w),
        ).encode()


def write_mcap(trace: dict, info: dict, path: Path) -> dict:
    """Write ``trace`` (arrays of :mod:`vicmpc.common.trace`) as MCAP to ``path``.

    Args:
        trace: the trace arrays.
        info: the run's settings (``metrics.json``'s ``info``; may be empty).
        path: the .mcap file to write (replaced if it exists).

    Returns:
        ``{"out", "channels", "messages"}``: the path, topic → message count, and the total.
    """
    Writer, fox, protobuf = _libraries()
    all_streams = streams(trace, info)
    classes, descriptors = _message_classes(all_streams, protobuf)
    tick_times = _log_times(trace["t"])
    dynamics = _model_for(trace)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as stream:
        writer = Writer(stream)
        writer.start(profile="", library="vicmpc")
        tf = fox.FrameTransform.get_schema()
        sources = [(writer.register_channel(
            "/tf", "protobuf", writer.register_schema(tf.name, tf.encoding, tf.data),
            {"description": "flange pose in the world frame, computed from q by the model"}),
            "/tf", tick_times, _transforms(dynamics, trace, tick_times, fox))]
        for s in all_streams:
            schema = writer.register_schema(f"vicmpc.{s.name}", "protobuf", descriptors)
            sources.append((writer.register_channel(f"/{s.name}", "protobuf", schema, s.metadata),
                            f"/{s.name}", s.times, _encoded(classes[s.name], s.rows())))
        counts = {topic: 0 for _, topic, _, _ in sources}
        for channel, topic, log_time, data in _merged(sources):
            writer.add_message(channel, log_time=log_time, data=data, publish_time=log_time,
                               sequence=counts[topic])
            counts[topic] += 1
        writer.add_metadata("vicmpc", {k: json.dumps(v, default=str) for k, v in info.items()})
        writer.finish()
    return {"out": str(path), "channels": counts, "messages": sum(counts.values())}


def _encoded(cls: type, rows: Iterator[dict]) -> Iterator[bytes]:
    for row in rows:
        yield cls(**row).SerializeToString()


def _merged(sources) -> Iterator[tuple[int, str, int, bytes]]:
    """All messages in log-time order (ties: in channel order)."""
    def tagged(order, channel, topic, times, data):
        for t, d in zip(times.tolist(), data, strict=True):
            yield t, order, channel, topic, d

    merged = heapq.merge(*(tagged(k, *s) for k, s in enumerate(sources)))
    for t, _, channel, topic, data in merged:
        yield channel, topic, t, data
