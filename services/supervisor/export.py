"""A trace as an MCAP recording that Foxglove and Rerun open (``vicmpc export``, ``record``).

``trace.npz`` stays the source of truth; the MCAP file is a view of it. Every message is
protobuf with its schema in the file (a ``FileDescriptorSet``), which both viewers decode:
``/tf`` is a ``foxglove.FrameTransform`` world → flange computed from q by the model, and the
trace's arrays are the channels of :mod:`.export_channels`. Log time = loop time [ns]; the
file's metadata record ``vicmpc`` the run's settings. The channel table is in
docs/recordings.md.
"""

from __future__ import annotations

import heapq
import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pinocchio as pin

from vicmpc.common.dynamics import SLIDE_X_TASK, TaskDynamics
from vicmpc.common.errors import VicmpcError
from vicmpc.common.robot import load_robot

from .export_channels import MODELS, Stream, log_times, streams

#: what ``pip install`` needs for MCAP output
EXTRA = "vicmpc[mcap]"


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


def _message_classes(all_streams: list[Stream], protobuf) -> tuple[dict[str, type], bytes]:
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
    if n not in MODELS:
        raise VicmpcError(f"cannot tell the robot of a trace with {n} joints: export knows "
                          + ", ".join(f"{name} ({k} joints)" for k, name in MODELS.items()))
    # the pose needs only the model's end-effector frame; the 1-D task fits every robot
    return TaskDynamics(load_robot(MODELS[n]), SLIDE_X_TASK)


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
    tick_times = log_times(trace["t"])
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
