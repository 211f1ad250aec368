"""The recorder's batched state checks accept and refuse exactly what decode does, for the
same reasons."""

import msgpack
import numpy as np
import pytest

from vicmpc.common import protocol as P
from vicmpc.services.supervisor.state_batch import MAX_LAYOUTS, StateBatch

from .support.payloads import state_payload


def _reason(payload: bytes) -> str | None:
    try:
        P.decode("state", payload)
    except P.ProtocolError as exc:
        return exc.reason
    return None


def _same_as_decode(got: dict, payload: bytes) -> None:
    expected = P.decode("state", payload)
    for name, value in expected.items():
        raw = got.get(name)
        if isinstance(value, np.ndarray):
            shape = value.shape
            arr = np.frombuffer(raw, "<f8").reshape(shape) if type(raw) is bytes else raw
            np.testing.assert_array_equal(arr, value, err_msg=name)
        else:
            assert raw == value, name


def test_a_valid_batch_is_what_decode_gives():
    payloads = [state_payload(seq) for seq in range(1, 40)]
    payloads += [state_payload(seq, storage=None, F_ext=None) for seq in range(40, 50)]
    payloads.append(state_payload(50, m=3))  # another scenario: another layout of arrays
    batch = StateBatch()
    got = batch.check(payloads)
    assert len(got) == len(payloads) and not batch.rejections
    assert [g["seq"] for g in got] == list(range(1, 51))
    for sample, payload in zip(got, payloads, strict=True):
        _same_as_decode(sample, payload)


def _bad(mutate) -> bytes:
    body = msgpack.unpackb(state_payload(20), raw=False)
    mutate(body)
    return msgpack.packb(body, use_bin_type=True)


def _asymmetric(body):
    a = np.frombuffer(body["Lambda"], "<f8").reshape(6, 6).copy()
    a[0, 1] += 1.0
    body["Lambda"] = a.tobytes()


BAD = {
    "non-finite array": lambda b: b.update(x_err=np.full(6, np.inf).tobytes()),
    "NaN where not allowed": lambda b: b.update(tau=np.full(7, np.nan).tobytes()),
    "inf where NaN is allowed": lambda b: b.update(xi=np.full(6, np.inf).tobytes()),
    "Λ not symmetric": _asymmetric,
    "Λ not positive definite": lambda b: b.update(Lambda=(-np.eye(6)).tobytes()),
    "an array of the wrong size": lambda b: b.update(q=np.zeros(6).tobytes()),
    "another schema": lambda b: b.update(schema=P.SCHEMA + 1),
    "a string too long": lambda b: b.update(watchdog="x" * 257),
    "a non-finite float": lambda b: b.update(storage=float("nan")),
    "an n out of range": lambda b: b.update(n=0),
    "a missing field": lambda b: b.pop("tau"),
    "an unknown field": lambda b: b.update(extra=1),
}


@pytest.mark.parametrize("name", sorted(BAD))
def test_one_bad_sample_in_a_batch_is_refused_for_decodes_reason(name):
    bad = _bad(BAD[name])
    reason = _reason(bad)
    assert reason is not None
    payloads = [state_payload(seq) for seq in range(1, 20)] + [bad]
    payloads += [state_payload(seq) for seq in range(21, 30)]
    batch = StateBatch()
    got = batch.check(payloads)
    assert [g["seq"] for g in got] == [s for s in range(1, 30) if s != 20]
    assert batch.rejections == {reason: 1}


def test_other_encodings_are_checked_one_by_one():
    body = msgpack.unpackb(state_payload(7), raw=False)
    body["q"] = np.frombuffer(body["q"], "<f8").tolist()  # nested lists are valid too
    listed = msgpack.packb(body, use_bin_type=True)
    batch = StateBatch()
    got = batch.check([state_payload(6), listed, b"\x93garbage"])
    assert [g["seq"] for g in got] == [6, 7]
    np.testing.assert_array_equal(got[1]["q"], body["q"])
    assert batch.rejections == {"malformed": 1}


def test_forged_layouts_do_not_grow_what_is_kept():
    payloads = []
    for seq in range(1, 3 * MAX_LAYOUTS):  # the same fields in as many orders
        body = msgpack.unpackb(state_payload(seq), raw=False)
        keys = list(body)
        keys = keys[seq % len(keys):] + keys[:seq % len(keys)]
        payloads.append(msgpack.packb({k: body[k] for k in keys}, use_bin_type=True))
    batch = StateBatch()
    assert len(batch.check(payloads)) == len(payloads)
    assert len(batch.layouts) <= MAX_LAYOUTS
