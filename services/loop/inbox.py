"""Plans received by the loop: queued on zenoh's thread, checked by the loop between ticks.

The optimiser may publish a plan every millisecond; decoding and validating one costs about a
hundred microseconds of interpreter time. Done in zenoh's callback, that time fell inside the
ticks it overlapped (the tick waited for the interpreter). :class:`PlanInbox` is the ``gains``
subscriber's callback but only queues the payload and its arrival time; the loop checks what
is queued (:meth:`PlanInbox.drain`) in its slack — while it waits for its next deadline, or for
the robot's next packet, or (sim clock) before it takes a plan — and keeps the newest valid
plan (for an instant it holds a plan for, only a plan from the same sender replaces it). A
tick only takes it (one reference) and checks its age again. Rejections are counted by
reason here; the loop merges them into its own.

What a plan must be (:class:`vicmpc.common.safety.PlanLimits`): the layout, shapes and
finiteness of the protocol, a strictly increasing sequence per sender, an age within the plan
age, solved for a state sample this loop sent (``state_seq`` and t_j as sent, else
``unknown_state``), and one the optimiser could have returned for the loop's settings — its
bounds recomputed as the optimiser computes them, from the Λ and H of that sample and the
loop's K_ref schedule over the plan's horizon.

The box of the first element is the sample's own v_ref (what the tick sent: eq. 6 of the
same Λ and K_ref(t_j)), checked on arrival at no cost. The boxes of the later elements take
eq. 6 over the whole horizon: they are recomputed once per plan, between ticks, before the
tick where its second element is first to apply (:attr:`~vicmpc.common.strategies.Plan.verify`,
called early by :meth:`~vicmpc.common.strategies.MpcStrategy.prepare`), or by :meth:`drain`
for the plan it keeps where the next tick is past that plan's first element already (a
cheaper plan for an instant passed, or one that waited in a backlog). While the optimiser
keeps up, nearly every plan is superseded within its first element and never recomputed.
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable

import numpy as np

from vicmpc.common import protocol as P
from vicmpc.common.errors import VicmpcError
from vicmpc.common.horizon import reference_modes
from vicmpc.common.mpc import MpcSettings, horizon_times
from vicmpc.common.safety import PlanLimits
from vicmpc.common.strategies import Plan, element_index, refusal

#: State samples remembered for the state→gains latency and the plan checks.
SENT_SLOTS = 4096
#: Plans queued for checking at most; one arriving at a full queue is counted
#: (``gains:queue_full``) and dropped (a flood costs the loop no memory, and no tick).
QUEUE = 64


class PlanInbox:
    """The newest valid plan, and what was refused on the way (:meth:`configure` first).

    Args:
        latency: where the state→gains latency [s] is added (``add``): of each state
            sample's first valid plan (a lower-cost one for the same sample may follow).
    """

    def __init__(self, latency):
        self.latency = latency
        self.rejections: collections.Counter = collections.Counter()
        self.counts: collections.Counter = collections.Counter()
        self.m = 0
        self.settings: MpcSettings | None = None
        self.limits: PlanLimits | None = None
        self.reference: Callable[[np.ndarray], np.ndarray] | None = None
        # per slot: (seq, t [s], perf_counter when sent [s], Λ, H, v_ref) of a state sample
        self._sent: list[tuple | None] = [None] * SENT_SLOTS
        self._guard = P.SequenceGuard()
        self._timed_seq = -1  # the state sample whose first plan was timed last
        self._plan: Plan | None = None
        self._boxes_due = False  # the held plan is new since the last drain
        self._queue: collections.deque[tuple[bytes, float]] = collections.deque()
        self._dropped = 0  # written by zenoh's thread only
        self._dropped_before = 0  # of them, before the last reset
        self._arrived = threading.Event()
        # plans whose v box was recomputed: how many, their total and longest time [s]
        self._checks, self._check_total, self._check_max = 0, 0.0, 0.0
        self.now = 0.0  #: the loop's time [s], written by the loop every tick
        self.max_age = float("inf")  #: a plan older than this [s] since its t_j is stale

    def configure(self, m: int, settings: MpcSettings, limits: PlanLimits,
                  reference: Callable[[np.ndarray], np.ndarray]) -> None:
        """What plans are checked against: task dimension ``m``, the optimiser's settings
        and the loop's limits, and ``reference(times)``: the loop's K_ref at ``times`` [s]
        (len(times), m, m), called on the loop's thread (by :meth:`drain` and a plan's
        ``verify``)."""
        self.m, self.settings, self.limits, self.reference = m, settings, limits, reference

    def sent(self, seq: int, t: float, Lambda: np.ndarray, H: np.ndarray,
             v_ref: np.ndarray) -> None:
        """Note that state sample ``seq`` at loop time ``t`` [s] with Λ, H and v_ref left now
        (the arrays are kept, not copied: the loop makes new ones every tick)."""
        self._sent[seq % SENT_SLOTS] = (seq, t, time.perf_counter(), Lambda, H, v_ref)

    def reset(self) -> None:
        """Forget the held plan, the samples sent, the senders' sequences and the counts (a
        reset starts a run: status/loop counts its own)."""
        self.rejections.clear()
        self.counts.clear()
        self._dropped_before = self._dropped
        self._checks, self._check_total, self._check_max = 0, 0.0, 0.0
        self._plan, self._boxes_due = None, False
        self._queue.clear()
        self._sent = [None] * SENT_SLOTS
        self._guard = P.SequenceGuard()
        self._timed_seq = -1
        self._arrived.clear()

    def __call__(self, sample) -> None:
        """zenoh's callback for a ``gains`` sample: queue it (checked by :meth:`drain`)."""
        if len(self._queue) >= QUEUE:
            self._dropped += 1
        else:
            self._queue.append((sample.payload.to_bytes(), time.perf_counter()))
        self._arrived.set()

    def drain(self, until: float = float("inf")) -> int:
        """Check the queued plans, oldest first, while ``time.perf_counter()`` is before
        ``until`` [s], then (if still before it) the horizon's boxes of the plan kept where
        due (:meth:`_early_boxes`); returns how many were checked."""
        self._arrived.clear()
        checked = 0
        while self._queue and time.perf_counter() < until:
            self._receive(*self._queue.popleft())
            checked += 1
        if self._boxes_due and time.perf_counter() < until:
            self._boxes_due = False
            self._early_boxes()
        return checked

    def _early_boxes(self) -> None:
        """The held plan's horizon boxes where it is past its first element already (a
        cheaper plan for an instant passed, or one that waited in a backlog): computed here,
        in the slack, for the plan kept, not for each one a backlog replaces, nor in the tick
        that takes it."""
        plan = self._plan
        if plan is not None:  # the next tick's time: the drains between ticks precede it
            t = self.now + self.limits.loop_dt
            index = element_index(plan, t)
            if 1 <= index < plan.N:
                plan.verify(index)

    def refused(self) -> collections.Counter:
        """The rejections since the last reset, by ``gains:<reason>`` (status/loop)."""
        dropped = self._dropped - self._dropped_before
        return self.rejections + collections.Counter({"gains:queue_full": dropped})

    def _receive(self, payload: bytes, arrived: float) -> None:
        """Check one plan that arrived at ``arrived`` (perf_counter [s]); keep it if valid."""
        try:
            msg = P.decode("gains", payload, {"m": self.m})
            self._guard.check(msg)
            self.check_age(msg["t0"], self.now)
            if not msg["found"]:
                self.counts["gains_not_found"] += 1
                return
            sent = self._check(msg)
            reason = refusal(msg["t0"], msg["sender"], self._plan)
            if reason is not None:  # the held plan stays (as the strategy's would)
                raise P.ProtocolError(reason, f"plan for t0 = {msg['t0']} from "
                                              f"{msg['sender']!r}: the one held is "
                                              f"{self._plan.sender!r}'s for {self._plan.t0}")
        except P.ProtocolError as exc:
            self.rejections[f"gains:{exc.reason}"] += 1
            return
        if sent[0] != self._timed_seq:
            self._timed_seq = sent[0]
            self.latency.add(arrived - sent[2])
        if self._plan is not None:  # never followed: a newer instant's, or a cheaper one
            same = self._plan.t0 == msg["t0"]
            self.counts["gains_same_instant" if same else "gains_superseded"] += 1
        self._plan = Plan(t0=msg["t0"], dt=msg["dt"], v=msg["v"], xi=msg["xi"],
                          verify=self._later_elements(msg, sent), sender=msg["sender"])
        self._boxes_due = True

    def _check(self, msg: dict) -> tuple:
        """The sent sample a found plan was solved for, once the plan is one the optimiser
        could have returned for it (raises ProtocolError otherwise)."""
        sent = self._sent[msg["state_seq"] % SENT_SLOTS]
        if sent is None or sent[0] != msg["state_seq"] or sent[1] != msg["t0"]:
            raise P.ProtocolError("unknown_state", f"plan for state {msg['state_seq']} at "
                                                   f"t0 = {msg['t0']}: not a sample this loop "
                                                   "sent")
        self.limits.check_plan(msg["N"], msg["dt"], msg["v"], msg["xi"])
        self.limits.check_box(msg["v"][:1], sent[5][None])
        return sent

    def _later_elements(self, msg: dict, sent: tuple) -> Callable[[int], str | None]:
        """The plan's ``verify``: element i ≥ 1 against its box, the horizon's boxes computed
        at the first call for such an element (in a tick)."""
        v, t0, Lambda, H = msg["v"], msg["t0"], sent[3], sent[4]
        boxes: list[np.ndarray | str] = []

        def verify(index: int) -> str | None:
            if index == 0:
                return None  # checked on arrival
            if not boxes:
                boxes.append(self._horizon_v_ref(t0, Lambda, H))
            if isinstance(boxes[0], str):
                return boxes[0]
            try:
                self.limits.check_box(v[index:index + 1], boxes[0][index:index + 1])
            except P.ProtocolError as exc:
                return exc.reason
            return None
        return verify

    def _horizon_v_ref(self, t0: float, Lambda: np.ndarray, H: np.ndarray) -> np.ndarray | str:
        """v_ref (N, m) of eq. 6 over a plan's horizon as the optimiser bounded it, or
        ``"reference"`` where the loop's K_ref there is not positive definite."""
        start = time.perf_counter()
        try:
            K_ref = self.reference(horizon_times(self.settings, t0))
            return reference_modes(Lambda, K_ref, H)[1][:-1]
        except (VicmpcError, ValueError, np.linalg.LinAlgError):
            return "reference"
        finally:
            seconds = time.perf_counter() - start
            self._checks += 1
            self._check_total += seconds
            self._check_max = max(self._check_max, seconds)

    def check_cost(self) -> dict:
        """The plans' horizon boxes computed since the last reset: count, mean and max time
        [µs] (status/loop)."""
        count = self._checks
        return {"count": count, "mean": 1e6 * self._check_total / count if count else None,
                "max": 1e6 * self._check_max}

    def check_age(self, t0: float, now: float) -> None:
        """Raise unless a plan solved for t0 may be followed at loop time ``now``."""
        if t0 > now + 1e-6:
            raise P.ProtocolError("future", f"plan for t0 = {t0} at t = {now}")
        if now - t0 > self.max_age:
            raise P.ProtocolError("stale", f"plan from t0 = {t0} at t = {now}")

    def take(self) -> Plan | None:
        """The newest checked plan not taken yet, or None (what is queued stays queued)."""
        plan, self._plan = self._plan, None
        return plan

    def wait(self, timeout: float) -> bool:
        """Wait up to ``timeout`` seconds for a plan to arrive; whether one is queued."""
        return self._arrived.wait(timeout) or bool(self._queue)
