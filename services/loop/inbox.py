"""Plans received by the loop, decoded and checked on zenoh's thread rather than in a tick.

The optimiser may publish a plan every millisecond; decoding and validating one costs tens of
microseconds, checking it against the loop's settings a few hundred. :class:`PlanInbox` is
the ``gains`` subscriber's callback: it runs on zenoh's thread, which holds the interpreter
while the loop sleeps towards its next deadline, checks everything that does not depend on
the loop's clock and keeps the newest valid plan. A tick only takes it (one reference) and
checks its age again. Rejections are counted by reason here; the loop merges them into its
own.

What a plan must be (:class:`vicmpc.common.safety.PlanLimits`): the layout, shapes and
finiteness of the protocol, a strictly increasing sequence per sender, an age within the plan
age, solved for a state sample this loop sent (``state_seq`` and t_j as sent, else
``unknown_state``), and one the optimiser could have returned for the loop's settings — its
bounds recomputed here as the optimiser computes them, from the Λ and H of that sample and
the loop's K_ref schedule over the plan's horizon.
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable

import numpy as np

from vicmpc.common import protocol as P
from vicmpc.common.errors import VicmpcError
from vicmpc.common.mpc import MpcSettings, horizon_times
from vicmpc.common.ocp import reference_modes
from vicmpc.common.safety import PlanLimits
from vicmpc.common.strategies import Plan

#: State samples remembered for the state→gains latency and the plan checks.
SENT_SLOTS = 4096


class PlanInbox:
    """The newest valid plan, and what was refused on the way (:meth:`configure` first).

    Args:
        latency: where the state→gains latency [s] of each valid plan is added (``add``).
    """

    def __init__(self, latency):
        self.latency = latency
        self.rejections: collections.Counter = collections.Counter()
        self.counts: collections.Counter = collections.Counter()
        self.m = 0
        self.settings: MpcSettings | None = None
        self.limits: PlanLimits | None = None
        self.reference: Callable[[np.ndarray], np.ndarray] | None = None
        # per slot: (seq, t [s], perf_counter when sent [s], Λ, H) of a state sample sent
        self._sent: list[tuple | None] = [None] * SENT_SLOTS
        self._guard = P.SequenceGuard()
        self._plan: Plan | None = None
        self._arrived = threading.Event()
        # plans whose v box was recomputed: how many, their total and longest time [s]
        self._checks, self._check_total, self._check_max = 0, 0.0, 0.0
        self.now = 0.0  #: the loop's time [s], written by the loop every tick
        self.max_age = float("inf")  #: a plan older than this [s] since its t_j is stale

    def configure(self, m: int, settings: MpcSettings, limits: PlanLimits,
                  reference: Callable[[np.ndarray], np.ndarray]) -> None:
        """What plans are checked against: task dimension ``m``, the optimiser's settings
        and the loop's limits, and ``reference(times)``: the loop's K_ref at ``times`` [s]
        (len(times), m, m), safe to call from zenoh's thread."""
        self.m, self.settings, self.limits, self.reference = m, settings, limits, reference

    def sent(self, seq: int, t: float, Lambda: np.ndarray, H: np.ndarray) -> None:
        """Note that state sample ``seq`` at loop time ``t`` [s] with Λ and H left now (the
        arrays are kept, not copied: the loop makes new ones every tick)."""
        self._sent[seq % SENT_SLOTS] = (seq, t, time.perf_counter(), Lambda, H)

    def reset(self) -> None:
        """Forget the held plan, the samples sent and the senders' sequences."""
        self._plan = None
        self._sent = [None] * SENT_SLOTS
        self._guard = P.SequenceGuard()
        self._arrived.clear()

    def __call__(self, sample) -> None:
        """zenoh's callback for a ``gains`` sample."""
        try:
            msg = P.decode("gains", sample.payload.to_bytes(), {"m": self.m})
            self._guard.check(msg)
            self.check_age(msg["t0"], self.now)
            if not msg["found"]:
                self.counts["gains_not_found"] += 1
                return
            sent = self._check(msg)
        except P.ProtocolError as exc:
            self.rejections[f"gains:{exc.reason}"] += 1
            return
        self.latency.add(time.perf_counter() - sent[2])
        if self._plan is not None:
            self.counts["gains_superseded"] += 1
        self._plan = Plan(t0=msg["t0"], dt=msg["dt"], v=msg["v"], xi=msg["xi"])
        self._arrived.set()

    def _check(self, msg: dict) -> tuple:
        """The sent sample a found plan was solved for, once the plan is one the optimiser
        could have returned for it (raises ProtocolError otherwise)."""
        sent = self._sent[msg["state_seq"] % SENT_SLOTS]
        if sent is None or sent[0] != msg["state_seq"] or sent[1] != msg["t0"]:
            raise P.ProtocolError("unknown_state", f"plan for state {msg['state_seq']} at "
                                                   f"t0 = {msg['t0']}: not a sample this loop "
                                                   "sent")
        limits = self.limits
        limits.check_plan(msg["N"], msg["dt"], msg["v"], msg["xi"])
        start = time.perf_counter()
        try:
            K_ref = self.reference(horizon_times(self.settings, msg["t0"]))
            _, v_ref = reference_modes(sent[3], K_ref, sent[4])
        except (VicmpcError, ValueError, np.linalg.LinAlgError) as exc:
            raise P.ProtocolError("reference", f"the loop's K_ref over the plan's horizon: "
                                               f"{exc}") from None
        finally:
            seconds = time.perf_counter() - start
            self._checks += 1
            self._check_total += seconds
            self._check_max = max(self._check_max, seconds)
        limits.check_box(msg["v"], v_ref[:-1])
        return sent

    def check_cost(self) -> dict:
        """The plans' v boxes recomputed so far: count, mean and max time [µs] (status/loop)."""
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
        """The newest plan not taken yet, or None."""
        plan, self._plan = self._plan, None
        if plan is not None:
            self._arrived.clear()
        return plan

    def wait(self, timeout: float) -> bool:
        """Wait up to ``timeout`` seconds for a plan; whether one is there."""
        return self._arrived.wait(timeout)
