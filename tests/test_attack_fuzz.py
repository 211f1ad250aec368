"""The fuzzer against the running services (tests/support/fuzzing.py makes the payloads).

``vicmpc up --clock realtime`` brings up the loop, the MPC and the supervisor as three
processes on a loopback port of their own. While the loop follows the MPC's plans, more than
10 000 payloads — random bytes, truncated and oversized msgpack, wrong types, NaN and huge
numbers, matrices that are not SPD, replays of captured samples, valid layouts with absurd
values — go to every key a service subscribes to (``gains``, ``kref``, ``wrench``, ``state``,
``status/loop``) and to every ``cmd/*`` queryable. A read-back of every state sample the loop
publishes checks what it applied against its bounds.

Drops: the loop reads ``kref`` and ``wrench`` from rings of 64 samples, the MPC ``status/loop``
from a ring of 4, and in real time the MPC keeps only the newest ``state``; what a ring drops
is counted nowhere. The loop's ``gains`` subscriber is a callback (every sample is examined),
and the sender paces the rest below what the readers take, so the test counts what was sent
against what the services counted and reports the difference as dropped. The MPC's state
rejections are counted exactly in a second phase, with the loop stopped (no state of its own
to supersede the fuzzer's).
"""

import collections
import json
import time

import msgpack
import numpy as np
import pytest
import zenoh

from vicmpc.common import protocol as P
from vicmpc.common.scenarios import make_scenario
from vicmpc.common.schedules import evaluate, to_dict

from .support.fuzzing import Fuzzer, Tally, plan
from .support.limits import limit_violations
from .support.system import System, ended
from .support.zenoh_io import StateWatch

pytestmark = pytest.mark.integration

SCENARIO = make_scenario("paper-fr3-contact")
#: Payloads per key and category (phase 1, while the loop runs).
COUNTS = {
    "gains": {"random_bytes": 300, "truncated": 300, "oversized": 40, "wrong_type": 800,
              "non_finite": 450, "huge": 450, "not_spd": 100, "replay": 300, "absurd": 1000,
              "valid": 60},
    "kref": {"random_bytes": 150, "truncated": 150, "oversized": 20, "wrong_type": 400,
             "non_finite": 150, "huge": 100, "not_spd": 200, "replay": 100, "absurd": 100,
             "valid": 30},
    "wrench": {"random_bytes": 150, "truncated": 150, "oversized": 20, "wrong_type": 400,
               "non_finite": 200, "huge": 150, "not_spd": 50, "replay": 100, "absurd": 150,
               "valid": 30},
    "state": {"random_bytes": 200, "truncated": 200, "oversized": 20, "wrong_type": 500,
              "non_finite": 300, "huge": 200, "not_spd": 200, "replay": 150, "absurd": 200,
              "valid": 30},
    "status/loop": {"random_bytes": 100, "truncated": 100, "oversized": 10, "wrong_type": 150,
                    "non_finite": 50, "huge": 30, "not_spd": 20, "replay": 20, "absurd": 20},
}
#: Queries per verb (phase 1); every one must be refused.
QUERIES = {"start": 150, "stop": 150, "strategy": 150, "recover": 150, "reset": 60,
           "config": 60}
#: Seconds phase 1 takes (the pace keeps the loop's rings from overflowing).
PHASE_1_S = 12.0
#: State payloads in phase 2, and the seconds between them.
PHASE_2, PHASE_2_GAP_S = 400, 0.004


def _capture(session: zenoh.Session, system: System, seconds: float) -> dict[str, list[bytes]]:
    """Real samples of every key, as the fuzzer's templates and replays: the services' own, and
    a schedule and a wrench sent by the CLI (sent again, up to five times, while this
    session's subscribers have not seen them: the CLI confirms what the loop took, not what
    every other subscriber did)."""
    ring = zenoh.handlers.RingChannel
    subs = {key: session.declare_subscriber(P.key("fr3", key), ring(256))
            for key in ("gains", "state", "status/loop", "kref", "wrench")}
    K0 = np.diag(evaluate(SCENARIO.schedule, 0.0))
    sends = {
        "kref": ("kref", "set", "--diag", *map(str, K0), "--in", "0.2", *system.zenoh_flags()),
        "wrench": ("force", "apply", "--wrench", "1", "0", "0", "0", "0", "0", "--duration",
                   "0.05", "--in", "0.1", *system.zenoh_flags()),
    }
    captured: dict[str, list[bytes]] = {}
    for _ in range(5):
        for key, command in sends.items():
            if not captured.get(key):
                system.cli(*command)
        time.sleep(seconds)
        for key, sub in subs.items():
            while (sample := sub.try_recv()) is not None:
                captured.setdefault(key, []).append(sample.payload.to_bytes())
        if all(captured.get(key) for key in subs):
            break
    for sub in subs.values():
        sub.undeclare()
    assert all(captured.get(key) for key in subs), {k: len(v) for k, v in captured.items()}
    return captured


def _send(session: zenoh.Session, fuzzer: Fuzzer, pairs, seconds: float, tally: Tally,
          queries: list) -> None:
    """Every (key, category) of ``pairs``, evenly over ``seconds``; ``cmd/<verb>`` pairs are
    queries (their reply handlers are appended to ``queries``)."""
    start = time.monotonic()
    for i, (key, category) in enumerate(pairs):
        delay = start + i * seconds / len(pairs) - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        if key.startswith("cmd/"):
            queries.append((key, session.get(
                P.key("fr3", key), payload=fuzzer.command(key[4:]), timeout=5.0,
                target=zenoh.QueryTarget.ALL, consolidation=zenoh.ConsolidationMode.NONE)))
            continue
        payload = fuzzer.payload(key, category)
        session.put(P.key("fr3", key), payload.data,
                    congestion_control=zenoh.CongestionControl.BLOCK)
        tally.add(payload)


def _replies(queries) -> dict[str, collections.Counter]:
    """Per verb: refusals and acceptances by the loop and by the MPC, and queries unanswered
    by the loop."""
    out: dict[str, collections.Counter] = {}
    for key, handler in queries:
        counts = out.setdefault(key, collections.Counter())
        by_loop = False
        for reply in handler:
            if reply.ok is None:
                continue
            answer = msgpack.unpackb(reply.ok.payload.to_bytes(), raw=False)
            who = "mpc" if answer.get("service") == "mpc" else "loop"
            by_loop |= who == "loop"
            counts[f"{who}_{'accepted' if answer.get('ok') else 'refused'}"] += 1
        counts["loop_unanswered"] += not by_loop
    return out


def _status(system: System) -> dict:
    """The status of the loop and of the MPC (both: a sample of each heard)."""
    return system.wait_for(lambda s: {"loop", "mpc"} <= set(s["status"]), 20,
                           "the loop's and the MPC's status")


def _delta(after: dict, before: dict, prefix: str) -> dict[str, int]:
    return {k: after.get(k, 0) - before.get(k, 0) for k in set(after) | set(before)
            if k.startswith(prefix) and after.get(k, 0) != before.get(k, 0)}


def _restore(system: System, watch: StateWatch) -> float:
    """The scenario's schedule from now on; the seconds until the loop follows a plan again."""
    started = time.monotonic()
    for _ in range(5):  # the fuzzer's last schedules fill the store until they start (0.5 s)
        done = system.cli("kref", "set", "--schedule", json.dumps(to_dict(SCENARIO.schedule)),
                          "--in", "0", *system.zenoh_flags(), check=False)
        if done.returncode == 0:
            break
        assert "too_many" in done.stderr, done.stderr
        time.sleep(0.6)
    assert done.returncode == 0, done.stderr
    watch.wait(lambda row: row[3] == "plan" and row[0] > started + 1.0, 60,
               "the loop following plans after the attack")
    return time.monotonic() - started


def test_fuzzing_every_key_while_the_loop_and_the_mpc_run(tmp_path):
    rng = np.random.default_rng(20261214)
    system = System(tmp_path, "realtime")
    system.up()
    try:
        session = system.session()
        watch = StateWatch(session)
        watch.wait(lambda row: row[3] == "plan", 90, "the loop following a plan")
        captured = _capture(session, system, 1.0)
        fuzzer = Fuzzer(rng, SCENARIO, captured, watch.now)
        before = _status(system)
        attack_start = time.monotonic()
        tally, queries = Tally.empty(), []
        pairs = plan({**COUNTS, **{f"cmd/{v}": {"query": n} for v, n in QUERIES.items()}}, rng)
        _send(session, fuzzer, pairs, PHASE_1_S, tally, queries)
        time.sleep(1.0)  # a status period and the rings drained
        middle = _status(system)
        phase_2 = Tally.empty()
        list(session.get(P.key("fr3", "cmd/stop"), timeout=5.0))
        time.sleep(0.3)
        _send(session, fuzzer, plan({"state": {c: PHASE_2 // 5 for c in (
            "random_bytes", "wrong_type", "non_finite", "not_spd", "replay")}}, rng),
            PHASE_2 * PHASE_2_GAP_S, phase_2, [])
        list(session.get(P.key("fr3", "cmd/start"), timeout=5.0))
        time.sleep(1.0)
        after = _status(system)
        resume_s = _restore(system, watch)
        applied = watch.arrays(SCENARIO.task.m, SCENARIO.robot.n, since=attack_start)
        replies = _replies(queries)
        final = _status(system)
        alive = {name: not ended(pid) for name, pid in system.pids().items()}
        watch.close()
        session.close()
    finally:
        system.down()
    loop0, loop1, loop2 = (s["status"]["loop"] for s in (before, middle, after))
    mpc0, mpc1, mpc2 = (s["status"]["mpc"] for s in (before, middle, after))
    sent = tally.by_key()
    rejected = {"gains": _delta(loop1["rejections"], loop0["rejections"], "gains:"),
                "kref": _delta(loop1["rejections"], loop0["rejections"], "kref:"),
                "wrench": _delta(loop1["rejections"], loop0["rejections"], "wrench:"),
                "state": _delta(mpc1["rejections"], mpc0["rejections"], "state:"),
                "status/loop": _delta(mpc1["rejections"], mpc0["rejections"], "status:"),
                "kref (MPC)": _delta(mpc1["rejections"], mpc0["rejections"], "kref:"),
                "cmd (loop)": _delta(loop1["rejections"], loop0["rejections"], "cmd/"),
                "cmd (MPC)": _delta(mpc1["rejections"], mpc0["rejections"], "cmd/")}
    accepted = _delta(loop1["accepted"], loop0["accepted"], "")
    state_2 = sum(_delta(mpc2["rejections"], mpc1["rejections"], "state:").values())
    print(f"\nfuzz: {sum(sent.values())} samples and {len(queries)} queries in phase 1 "
          f"({PHASE_1_S} s), {sum(phase_2.by_key().values())} states in phase 2\n"
          f" sent {dict(sorted(tally.sent.items()))}\n must reject {dict(tally.must_reject)}\n"
          f" rejected {json.dumps(rejected, indent=1)}\n accepted by the loop {accepted}\n"
          f" replies {json.dumps(replies, indent=1)}\n phase 2: {state_2} state rejections "
          f"of {sum(phase_2.by_key().values())}\n read back {len(applied['t'])} state samples "
          f"(seq {applied['seq'][0]}..{applied['seq'][-1]})\n"
          f" misses {loop1['misses'] - loop0['misses']} of "
          f"{loop1['ticks'] - loop0['ticks']} ticks; plans again {resume_s:.1f} s after the "
          f"schedule was restored; alive {alive}")
    violations = limit_violations(applied, SCENARIO)
    print(f" limit violations {violations}")
    assert all(alive.values()) and all(final["alive"].values()), final["alive"]
    assert final["status"]["loop"]["running"] and final["status"]["loop"]["fault"] is None
    assert {k: n for k, n in violations.items() if k != "v_after_jump"} == dict.fromkeys(
        set(violations) - {"v_after_jump"}, 0)
    assert len(applied["t"]) > 0.5 * 1000 * PHASE_1_S  # the read-back heard the loop
    assert sum(rejected["gains"].values()) >= tally.must_reject["gains"]  # a callback: no drops
    for key in ("kref", "wrench"):  # rings: what was neither rejected nor accepted was dropped
        dropped = max(0, sent[key] - sum(rejected[key].values()) - accepted.get(key, 0))
        assert dropped <= 0.02 * sent[key], (key, dropped)
        assert sum(rejected[key].values()) >= tally.must_reject[key] - dropped, key
    assert sum(rejected["state"].values()) > 0 and sum(rejected["status/loop"].values()) > 0
    assert state_2 >= 0.5 * phase_2.must_reject["state"]  # the MPC saw most while idle
    for key, counts in replies.items():
        assert counts["loop_accepted"] == 0 and counts["mpc_accepted"] == 0, (key, counts)
        assert counts["loop_unanswered"] <= 0.1 * QUERIES[key[4:]], (key, counts)
        assert rejected["cmd (loop)"].get(f"{key}:refused", 0) >= counts["loop_refused"]

