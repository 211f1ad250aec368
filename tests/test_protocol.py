"""The wire protocol: golden layout, encode/decode round trip, validation reasons."""

import json
from pathlib import Path

import msgpack
import numpy as np
import pytest

from vicmpc.common import protocol as P

GOLDEN = Path(__file__).parent / "data" / "protocol_golden.json"


def test_layout_matches_the_golden_file():
    """A change of the wire layout must be deliberate: bump SCHEMA and the golden file."""
    assert P.layout() == json.loads(GOLDEN.read_text())


def _gains(**overrides):
    fields = {"t0": 1.0, "dt": 0.04, "N": 3, "m": 2, "v": np.ones((3, 2)),
              "xi": np.full((3, 2), 0.7), "found": True, "status": "ok", "solver": "reference",
              "wall_s": 0.01, "iterations": 5, "cost": 0.1, "state_seq": 7}
    fields.update(overrides)
    return P.encode("gains", seq=1, t=1.0, sender="mpc-1", **fields)


def test_round_trip_keeps_values():
    msg = P.decode("gains", _gains(), {"m": 2})
    assert msg["sender"] == "mpc-1" and msg["seq"] == 1 and msg["state_seq"] == 7
    assert np.array_equal(msg["xi"], np.full((3, 2), 0.7))
    raw = msgpack.unpackb(_gains(), raw=False)  # plain msgpack: what a third party sees
    assert raw["schema"] == P.SCHEMA and isinstance(raw["v"], bytes)
    assert np.frombuffer(raw["v"], "<f8").tolist() == [1.0] * 6  # float64 LE, row-major


def test_arrays_as_nested_lists_are_accepted():
    body = msgpack.unpackb(_gains(), raw=False)
    body["v"], body["xi"] = [[1.0, 2.0]] * 3, [[0.5, 0.5]] * 3
    msg = P.decode("gains", msgpack.packb(body), {"m": 2})
    assert msg["v"].tolist() == [[1.0, 2.0]] * 3


def test_a_bin_array_of_the_wrong_size_is_rejected():
    body = msgpack.unpackb(_gains(), raw=False)
    body["v"] = body["v"][:-8]
    with pytest.raises(P.ProtocolError) as info:
        P.decode("gains", msgpack.packb(body, use_bin_type=True), {"m": 2})
    assert info.value.reason == "shape" and "40 bytes" in str(info.value)


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"\xc1\xc1", "malformed"),
        (msgpack.packb([1, 2, 3]), "malformed"),
        (msgpack.packb({"schema": 1, "seq": 1, "t": 0.0, "sender": "x"}), "schema"),
        (_gains(v=np.ones((3, 3))), "shape"),
        (_gains(v=np.full((3, 2), np.inf)), "non_finite"),
        (_gains(v=-np.ones((3, 2))), "invalid"),
        (_gains(cost=float("nan")), "non_finite"),
        (_gains(found="yes"), "type"),
        (_gains(N=10_000), "invalid"),
        (b"\x00" * (P.MAX_PAYLOAD + 1), "too_large"),
    ],
)
def test_bad_payloads_are_rejected_with_a_reason(payload, reason):
    with pytest.raises(P.ProtocolError) as info:
        P.decode("gains", payload, {"m": 2})
    assert info.value.reason == reason


def test_missing_and_unknown_fields():
    body = msgpack.unpackb(_gains(), raw=False)
    del body["xi"]
    with pytest.raises(P.ProtocolError, match="missing"):
        P.decode("gains", msgpack.packb(body), {"m": 2})
    body = msgpack.unpackb(_gains(), raw=False)
    body["extra"] = 1
    with pytest.raises(P.ProtocolError, match="unknown fields"):
        P.decode("gains", msgpack.packb(body), {"m": 2})


@pytest.mark.parametrize("seq", [1, 127, 128, 255, 256, 65_536, 2**33])
def test_a_payload_is_msgpack_of_the_plain_map_byte_for_byte(seq):
    """The encoder packs arrays from their own memory and keys made once: the bytes must be
    msgpack's of the plain map (arrays as float64 LE row-major bin, numpy scalars as Python's)
    whatever the array's dtype, strides or size, the scalar's type or the field's name."""
    rng = np.random.default_rng(seq)
    matrix = rng.normal(size=(6, 6))
    fields = {"m": 6, "Lambda": matrix, "H": matrix.T, "x_err": rng.normal(size=7)[::2],
              "xd_err": np.arange(4, dtype=np.float32), "K_d": np.arange(36).reshape(6, 6),
              "q": np.ones(3, dtype=">f8"), "big": np.zeros(600), "zero_d": np.array(2.5),
              "gain_source": "plan", "solve": False, "fault": None, "storage": np.float64(0.5),
              "kref_count": np.int64(300), "cost": -1.5, "neg": -2**40, "flag": np.bool_(True),
              "lst": [1, 2.0, np.float32(3.0)], "schedule": {"a": np.arange(2.0)},
              "µ" * 40: "long key, not in the schema"}
    plain = {"schema": P.SCHEMA, "seq": seq, "t": 0.25, "sender": "loop-1"}
    for name, value in fields.items():
        if isinstance(value, np.ndarray):
            plain[name] = np.asarray(value, dtype="<f8").tobytes(order="C")
        elif isinstance(value, np.generic):
            plain[name] = value.item()
        elif name == "lst":
            plain[name] = [1, 2.0, 3.0]
        elif name == "schedule":
            plain[name] = {"a": [0.0, 1.0]}
        else:
            plain[name] = value
    expected = msgpack.packb(plain, use_bin_type=True)
    assert P.encode("state", seq=seq, t=0.25, sender="loop-1", **fields) == expected
    groups = ({k: fields[k] for k in list(fields)[:5]}, {k: fields[k] for k in list(fields)[5:]})
    encoder = P.Encoder()
    for _ in range(2):  # the packer kept between calls
        assert encoder.encode("state", seq, 0.25, "loop-1", *groups) == expected


def test_the_encoder_refuses_header_names_as_fields():
    with pytest.raises(P.ProtocolError, match="header"):
        P.Encoder().encode("state", 1, 0.0, "l", {"schema": 2})


def test_state_lambda_must_be_spd():
    m, n = 2, 3
    fields = dict(m=m, n=n, q=np.zeros(n), qd=np.zeros(n), x_err=np.zeros(m),
                  xd_err=np.zeros(m), Lambda=np.array([[1.0, 2.0], [2.0, 1.0]]),
                  F_ext_hat=np.zeros(m), K_d=np.eye(m), D_d=np.eye(m), K_ref=np.eye(m),
                  H=np.eye(m), v=np.full(m, np.nan), xi=np.ones(m), v_ref=np.ones(m),
                  tau=np.zeros(n), ee_position=np.zeros(3), gain_source="plan",
                  watchdog="plan", strategy="mpc", solve=False, kref_count=0,
                  plant="mujoco", fault="", kref_version=3)
    with pytest.raises(P.ProtocolError) as info:
        P.decode("state", P.encode("state", seq=1, t=0.0, sender="l", **fields))
    assert info.value.reason == "not_spd"
    fields["Lambda"] = np.eye(m)
    msg = P.decode("state", P.encode("state", seq=1, t=0.0, sender="l", **fields))
    assert msg["F_ext"] is None and np.isnan(msg["v"]).all()  # optional, NaN allowed in v


def test_sequence_guard_rejects_replays_per_sender():
    guard = P.SequenceGuard()
    guard.check({"sender": "a", "seq": 1})
    guard.check({"sender": "b", "seq": 1})
    guard.check({"sender": "a", "seq": 2})
    for seq in (2, 1):
        with pytest.raises(P.ProtocolError) as info:
            guard.check({"sender": "a", "seq": seq})
        assert info.value.reason == "replay"



def test_sequence_guard_remembers_the_most_recent_senders_only():
    guard = P.SequenceGuard()
    guard.check({"sender": "loop", "seq": 5})
    for i in range(P.MAX_SENDERS - 1):  # the loop stays the least recent one still held
        guard.check({"sender": f"forged-{i}", "seq": 1})
    guard.check({"sender": "loop", "seq": 6})  # seen again: now the most recent
    for i in range(P.MAX_SENDERS, 10 * P.MAX_SENDERS):
        guard.check({"sender": f"forged-{i}", "seq": 1})
        if i == 2 * P.MAX_SENDERS - 3:  # 254 newer senders: the loop is still held
            with pytest.raises(P.ProtocolError):
                guard.check({"sender": "loop", "seq": 6})
    assert len(guard.last) == P.MAX_SENDERS
    assert "forged-0" not in guard.last and f"forged-{10 * P.MAX_SENDERS - 1}" in guard.last
    guard.check({"sender": "loop", "seq": 1})  # forgotten after 256 newer senders

def test_keys():
    assert P.key("fr3", "state") == "vicmpc/fr3/state"
    assert P.key("left", "cmd/start") == "vicmpc/left/cmd/start"


def test_decode_kref_validates_the_schedule_and_the_sequence():
    guard = P.SequenceGuard()
    good = P.encode("kref", seq=1, t=0.0, sender="cli", start=2.0,
                    schedule={"kind": "constant", "K": [600.0, 600.0]})
    start, schedule = P.decode_kref(good, 2, guard)
    assert start == 2.0 and schedule.kind == "constant"
    with pytest.raises(P.ProtocolError) as info:
        P.decode_kref(good, 2, guard)
    assert info.value.reason == "replay"
    for seq, bad in enumerate(({"kind": "constant", "K": [600.0, -1.0]},
                               {"kind": "constant", "K": [1.0, 1.0, 1.0]},
                               {"kind": "wobble"}), start=2):
        payload = P.encode("kref", seq=seq, t=0.0, sender="cli", start=0.0, schedule=bad)
        with pytest.raises(P.ProtocolError) as info:
            P.decode_kref(payload, 2, guard)
        assert info.value.reason == "schedule"
