"""The recorder's trace: columns built a batch at a time are the trace the ticks give one by
one (:class:`~vicmpc.common.trace.TraceBuilder`)."""

import msgpack
import numpy as np

from vicmpc.common import protocol as P
from vicmpc.common.loopcore import SOURCES
from vicmpc.common.safety import reflex_index
from vicmpc.common.trace import TraceBuilder
from vicmpc.services.supervisor.recorder import RecordedTrace
from vicmpc.services.supervisor.state_batch import StateBatch

from .support.payloads import state_payload


def _one_by_one(payloads: list[bytes]) -> dict[str, np.ndarray]:
    builder = TraceBuilder()
    for payload in payloads:
        msg = P.decode("state", payload)
        msg["F_ext"] = np.zeros(msg["m"]) if msg["F_ext"] is None else msg["F_ext"]
        msg["wrench"] = np.zeros(6) if msg["wrench"] is None else msg["wrench"]
        msg["gain_source"] = SOURCES.index(msg["gain_source"]) \
            if msg["gain_source"] in SOURCES else 0
        msg["safety"] = reflex_index(msg["safety"] or "")
        builder.add_tick(msg)
    builder.add_solve(0.0, 1e-3, True, 1.0, 3, "ok")
    return builder.arrays()


def test_batched_columns_are_the_trace_of_the_ticks():
    payloads = [state_payload(seq) for seq in range(1, 30)]
    payloads += [state_payload(30, F_ext=None, wrench=None, storage=None),
                 state_payload(31, gain_source="unknown", safety="joint_velocity: q1"),
                 state_payload(32, gain_source="hold")]
    body = P.unpack(state_payload(33))
    body["tau"] = np.frombuffer(body["tau"], "<f8").tolist()  # one decoded one by one
    payloads.append(msgpack.packb(body, use_bin_type=True))
    trace = RecordedTrace()
    samples = StateBatch().check(payloads)
    trace.add_ticks(samples[:10])
    trace.add_ticks(samples[10:])
    trace.add_solve(0.0, 1e-3, True, 1.0, 3, "ok")
    got, expected = trace.arrays(), _one_by_one(payloads)
    assert len(trace) == len(payloads)
    assert list(got) == list(expected)
    for name, value in expected.items():
        assert got[name].dtype == value.dtype and got[name].shape == value.shape, name
        np.testing.assert_array_equal(got[name], value, err_msg=name)
    assert got["safety"][30] == reflex_index("joint_velocity") and got["gain_source"][30] == 0
