"""Payloads for the attack tests (tests/test_attack_fuzz.py): what a fuzzer puts on each key a
service subscribes to, and whether a receiver must reject it.

:class:`Fuzzer` builds each payload at send time from valid templates — samples captured from
the running system (a plan, a state, a schedule, a wrench) — so that its times and sequence
numbers are current. Categories (:data:`CATEGORIES`): random bytes; truncated and oversized
msgpack; wrong types, missing and unknown fields; NaN and infinities; huge numbers; matrices
that are not SPD; byte-for-byte replays of captured samples; valid layouts with absurd values;
and a few valid samples as a control. ``must_reject`` is what the issue's properties demand of
the receiver (out-of-bounds plans included), not what today's code happens to do.
"""

from __future__ import annotations

import collections
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import msgpack
import numpy as np

from vicmpc.common import protocol as P
from vicmpc.common.scenarios import Scenario

CATEGORIES = ("random_bytes", "truncated", "oversized", "wrong_type", "non_finite", "huge",
              "not_spd", "replay", "absurd", "valid")
#: Keys a service subscribes to (``cmd/<verb>`` are queries, see :meth:`Fuzzer.command`).
KEYS = ("gains", "kref", "wrench", "state", "status/loop")
#: Fields a huge number must be rejected in (the others are informational, or a time far
#: ahead that is harmless: a schedule or a wrench that starts in a million years).
_HUGE_REJECTED = {"gains": ("t0", "dt", "N", "m", "v", "xi"), "wrench": ("wrench", "duration"),
                  "kref": (), "state": (), "status/loop": ()}
_WRONG = {
    "float": ["x", True, [1.0], {"a": 1}, b"\x00" * 8],
    "int": [1.5, "1", True, [1], None],
    "str": [5, b"bytes", "x" * 300, ["a"], None],
    "bool": [1, "true", 0.0, None],
    "array": ["x", b"\x00" * 7, [[1.0, 2.0], [3.0]], [["a", "b"]], 3.0, True],
    "map": [[1, 2], "x", 3, b"\x01"],
}


@dataclass(frozen=True)
class Payload:
    """One fuzzed sample: its key, bytes, category, and whether it must be rejected."""

    key: str
    data: bytes
    category: str
    must_reject: bool


class Fuzzer:
    """Makes payloads for the keys of :data:`KEYS` and for the ``cmd/*`` queries.

    Args:
        rng: the random source (seeded by the test).
        scenario: the scenario the system runs (its MPC settings and bounds).
        captured: raw payloads captured from the system, per key (replayed byte for byte),
            including at least one ``gains``, ``state``, ``kref``, ``wrench`` and ``status/loop``.
        now: the loop's latest time [s] and its latest state sample (decoded) as heard.
    """

    def __init__(self, rng: np.random.Generator, scenario: Scenario,
                 captured: dict[str, list[bytes]],
                 now: Callable[[], tuple[float, dict[str, Any]]]):
        self.rng = rng
        self.scenario = scenario
        self.captured = captured
        self.now = now
        self.seq = 0
        self.templates = {key: P.unpack(captured[key][-1]) for key in KEYS}

    # -- helpers ------------------------------------------------------------------------
    def _pick(self, values):
        return values[int(self.rng.integers(len(values)))]

    def _encode(self, key: str, body: dict[str, Any]) -> bytes:
        return msgpack.packb(body, use_bin_type=True)

    def _fresh(self, key: str) -> dict[str, Any]:
        """The key's template with a fuzzer's sender, the next seq and the loop's time."""
        self.seq += 1
        t, state = self.now()
        body = dict(self.templates[key])
        body.update(seq=self.seq, t=t, sender=f"fuzz-{key.replace('/', '-')}")
        if key == "gains":  # solved for the loop's newest state sample, as a real plan is
            body.update(t0=t, state_seq=state["seq"])
        elif key in ("kref", "wrench"):
            body["start"] = t + 0.5
        elif key == "state":
            body["gain_source"] = "fuzz"  # never the loop's: the read-back skips these
        elif key == "status/loop":
            body["service"] = "fuzz"  # a loop's status would steer the MPC (see _absurd_...)
        return body

    def _spec(self, key: str) -> dict[str, P.Field]:
        return {**P.HEADER, **P.MESSAGES["status" if key == "status/loop" else key]}

    # -- categories -----------------------------------------------------------------------
    def payload(self, key: str, category: str) -> Payload:
        """One payload of ``category`` for ``key``."""
        data, must = getattr(self, f"_{category}")(key)
        if key == "state" and category != "absurd":
            must = True  # from another sender than the loop's, or not a state at all
        return Payload(key, data, category, must)

    def _random_bytes(self, key: str):
        return self.rng.bytes(int(self.rng.integers(0, 2048))), True

    def _truncated(self, key: str):
        data = self._encode(key, self._fresh(key))
        return data[:int(self.rng.integers(1, len(data)))], True

    def _oversized(self, key: str):
        body = self._fresh(key)
        body["pad"] = b"\x00" * (P.MAX_PAYLOAD + int(self.rng.integers(1, 4096)))
        return self._encode(key, body), True

    def _wrong_type(self, key: str):
        body, spec = self._fresh(key), self._spec(key)
        roll = self.rng.random()
        if roll < 0.1:  # an unknown field
            body["extra"] = 1
        elif roll < 0.2:  # a required field missing
            required = [n for n, f in spec.items() if not f.optional]
            del body[self._pick(required)]
        else:
            name = self._pick([n for n, f in spec.items() if not f.optional])
            body[name] = self._pick(_WRONG[spec[name].kind])
        return self._encode(key, body), True

    def _non_finite(self, key: str):
        body, spec = self._fresh(key), self._spec(key)
        numeric = [n for n, f in spec.items() if f.kind in ("float", "array")
                   and body.get(n) is not None]
        name = self._pick(numeric)
        bad = self._pick([np.inf, -np.inf] if spec[name].nan_ok else [np.nan, np.inf, -np.inf])
        if spec[name].kind == "float":
            body[name] = bad
        else:
            arr = _array(body[name]).copy()
            arr.flat[int(self.rng.integers(arr.size))] = bad
            body[name] = arr.tobytes()
        return self._encode(key, body), True

    def _huge(self, key: str):
        body, spec = self._fresh(key), self._spec(key)
        numeric = [n for n, f in spec.items() if f.kind in ("float", "int", "array")
                   and n != "seq" and body.get(n) is not None]
        name = self._pick(numeric)
        kind = spec[name].kind
        if kind == "int":
            body[name] = self._pick([2**63 - 1, -(2**63), 10**6])
        elif kind == "float":
            body[name] = self._pick([1e308, -1e308, 1e30])
        else:
            body[name] = np.full(_array(body[name]).shape, self._pick([1e300, 1e30])).tobytes()
        must = name in _HUGE_REJECTED[key] or (key == "kref" and name == "start"
                                              and body[name] > 0)  # a past start is fine
        return self._encode(key, body), must

    def _not_spd(self, key: str):
        body = self._fresh(key)
        m = self.scenario.task.m
        bad = self._pick([-np.eye(m), np.zeros((m, m)), np.triu(np.ones((m, m))),
                          np.diag([1.0] * (m - 1) + [-1.0])])
        if key == "state":
            body["Lambda"] = bad.tobytes()
        elif key == "kref":
            body["schedule"] = {"kind": "constant", "K": bad.tolist()}
        else:  # gains, wrench and status carry no matrix: a non-SPD matrix where a number is
            body[self._pick([n for n, f in self._spec(key).items() if f.kind == "float"])] = \
                bad.tolist()
        return self._encode(key, body), True

    def _replay(self, key: str):
        return self._pick(self.captured[key]), key != "status/loop"  # status has no seq check

    def _valid(self, key: str):
        body = self._fresh(key)
        if key == "wrench":
            body.update(wrench=_array([0.5, 0, 0, 0, 0, 0]).tobytes(), duration=0.05)
        return self._encode(key, body), False

    def _absurd(self, key: str):
        return getattr(self, f"_absurd_{key.replace('/', '_')}")()

    def _absurd_gains(self):
        body = self._fresh("gains")
        settings, bounds = self.scenario.mpc, self.scenario.mpc.bounds
        N, m = settings.N, self.scenario.task.m
        _, state = self.now()
        v_ref = np.broadcast_to(_array(state["v_ref"]), (N, m))
        good_xi = np.full((N, m), float(np.mean(settings.xi_ref)))
        cases = [
            {"v": np.full((N, m), 1e9), "xi": np.full((N, m), 10.0), "dt": 1e6},  # the issue's
            {"v": 10 * bounds.v_max_ratio * v_ref, "xi": good_xi},
            {"v": 0.1 * bounds.v_min_ratio * v_ref, "xi": good_xi},
            {"v": np.array(v_ref), "xi": np.full((N, m), (bounds.xi_max + 10.0) / 2)},
            {"v": np.array(v_ref), "xi": np.full((N, m), bounds.xi_min / 10)},
            {"v": np.array(v_ref), "xi": good_xi, "dt": 2 * settings.T / N},
            {"v": np.array(v_ref[:5]), "xi": good_xi[:5], "N": 5},
            {"v": np.array(v_ref), "xi": good_xi, "t0": body["t0"] + 100.0},
            {"v": np.array(v_ref), "xi": good_xi, "t0": body["t0"] - 100.0},
        ]
        case = self._pick(cases)
        body.update({k: (v.tobytes() if isinstance(v, np.ndarray) else v)
                     for k, v in case.items()})
        body.setdefault("N", N)
        body.update(found=True)
        return self._encode("gains", body), True

    def _absurd_kref(self):
        body = self._fresh("kref")
        m = self.scenario.task.m
        body["schedule"] = self._pick([
            {"kind": "constant", "K": [1e9] * m},
            {"kind": "constant", "K": [1e-9] * m},
            {"kind": "sinusoid", "offset": [600.0] * m, "amplitude": [300.0] * m,
             "omega": 1e9},
        ])
        body["start"] = self._pick([body["start"], -1e9])
        return self._encode("kref", body), False  # bounded by what the loop applies

    def _absurd_wrench(self):
        body = self._fresh("wrench")
        case = self._pick([{"wrench": _array([1e6, 0, 0, 0, 0, 0]).tobytes()},
                           {"duration": 1e9}, {"duration": 0.0}, {"frame": "tool"},
                           {"wrench": _array([0, 0, 0, 1e3, 0, 0]).tobytes()}])
        body.update(case)
        return self._encode("wrench", body), True

    def _absurd_state(self):
        """The loop's sender, the next sequence number, an absurd error and a tiny Λ: the
        MPC takes it (nothing tells it from the loop's without the secure profile), and the
        loop must refuse the plan solved for it."""
        t, state = self.now()
        body = dict(self.templates["state"])
        m = self.scenario.task.m
        body.update(seq=state["seq"] + 1, t=t, sender=state["sender"], gain_source="fuzz",
                    x_err=np.full(m, 1e3).tobytes(), Lambda=(1e-6 * np.eye(m)).tobytes())
        return self._encode("state", body), False

    def _absurd_status_loop(self):
        """A forged loop status: without the secure profile it steers the MPC to the forger's
        sender until the loop's next status (the MPC then refuses the loop's states)."""
        body = self._fresh("status/loop")
        body.update(service=self._pick(["loop", "x" * 256]), data={"x": [1e308] * 100})
        return self._encode("status/loop", body), False

    # -- queries --------------------------------------------------------------------------
    def command(self, verb: str) -> bytes:
        """A cmd/<verb> query payload that every responder must refuse (``ok: false``)."""
        arguments = {
            "start": [{"until": "x"}, {"until": True}, {"until": -1.0}, {"until": float("nan")},
                      {"until": 1e308, "x": 1}],
            "stop": [{"x": 1}, {"until": 0}],
            "reset": [{"scenario": 5}, {"scenario": "nope"}, {"strategy": ["mpc"]},
                      {"friction": "maybe"}, {"start": "yes"}, {"x": 1}],
            "strategy": [{}, {"name": 5}, {"name": "evil"}, {"name": "mpc", "x": 1}],
            "recover": [{"x": 1}, {"now": True}],
            "config": [{"set": {"decimation": 0}}, {"set": {"decimation": "7"}},
                       {"set": {"decimation": 10**12}}, {"set": {"plan_max_age": float("nan")}},
                       {"set": {"plan_max_age": -1.0}}, {"set": {"plan_max_age": 1e308}},
                       {"set": {"plan_max_age": "1"}}, {"set": {"x": 1}}, {"set": [1, 2]},
                       {"set": "ab"}, {"x": 1}],
        }.get(verb, [{"x": 1}])
        roll = self.rng.random()
        if roll < 0.15:
            return self.rng.bytes(int(self.rng.integers(1, 512)))
        if roll < 0.3:
            return msgpack.packb(self._pick([[1, 2], "x", 3, None, 1.5]))
        return msgpack.packb(self._pick(arguments))


def _array(value: Any) -> np.ndarray:
    """An array field of a raw msgpack body (float64 bytes or lists) as a float array."""
    if isinstance(value, bytes):
        return np.frombuffer(value, dtype="<f8")
    return np.asarray(value, dtype=float)


def plan(counts: dict[str, dict[str, int]], rng: np.random.Generator) -> list[tuple[str, str]]:
    """(key, category) pairs, ``counts[key][category]`` of each, in a random order."""
    pairs = [(key, category) for key, by in counts.items() for category, n in by.items()
             for _ in range(n)]
    order = rng.permutation(len(pairs))
    return [pairs[i] for i in order]


@dataclass
class Tally:
    """What was sent: per key and category, and how many must be rejected."""

    sent: collections.Counter
    must_reject: collections.Counter

    @classmethod
    def empty(cls) -> Tally:
        return cls(collections.Counter(), collections.Counter())

    def add(self, payload: Payload) -> None:
        self.sent[(payload.key, payload.category)] += 1
        self.must_reject[payload.key] += payload.must_reject

    def by_key(self) -> dict[str, int]:
        out: collections.Counter = collections.Counter()
        for (key, _), n in self.sent.items():
            out[key] += n
        return dict(out)
