"""What the loop tells an MPC: the MPC settings and its K_ref schedules (``cmd/settings``).

The loop runs the scenario and owns K_ref (:mod:`.kref`); an MPC builds eq. 12–13 from this
reply alone — T, N, the period, w, η, ξ_ref, ε, the bounds, m and the schedules at the store's
version — instead of building a scenario of its own. The reply is the ``settings`` message of
:mod:`.protocol` (its header's ``sender`` is the loop's); :func:`settings_fields` writes it and
:func:`read_settings` validates and reads it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from . import protocol as P
from .errors import ProblemError, ScheduleError
from .kref import TimedSchedule
from .mpc import MpcSettings
from .ocp import OcpBounds
from .schedules import Schedule


@dataclass(frozen=True)
class LoopSettings:
    """A loop's answer, read.

    Attributes:
        sender: the loop that answered (the sender of its ``state`` samples).
        version: of its schedule store (the ``kref_version`` of its state samples).
        scenario: the scenario the loop runs.
        m: task dimension.
        mpc: the optimiser settings (``solver`` and ``max_wall_s`` are the MPC's own: the
            defaults here).
        kref: the loop's schedules, rebuilt.
        wire: (start, id) → (wire form, schedule) of each entry, for the next reply to reuse.
    """

    sender: str
    version: int
    scenario: str
    m: int
    mpc: MpcSettings
    kref: TimedSchedule
    wire: dict[tuple[float, int], tuple[dict, Schedule]]

    def problem_key(self) -> tuple:
        """Equal for two replies exactly when the problems they give differ only in K_ref (a
        solver built for one, and its warm start, serve the other)."""
        s = self.mpc
        return (self.m, s.N, s.T, s.period, tuple(np.ravel(s.w)), s.eta,
                tuple(np.ravel(s.xi_ref)), tuple(np.ravel(s.eps)),
                tuple(sorted(asdict(s.bounds).items())), s.cold_after_failures)


def settings_fields(scenario: str, m: int, settings: MpcSettings, version: int,
                    schedules: list[dict[str, Any]]) -> dict[str, Any]:
    """The fields of a ``settings`` reply (for :func:`vicmpc.common.protocol.encode`);
    ``schedules`` is the store's wire form (:meth:`~vicmpc.common.kref.TimedSchedule.to_wire`).
    """
    return {
        "version": version, "scenario": scenario, "m": m, "N": settings.N, "T": settings.T,
        "period": settings.period, "w": np.asarray(settings.w, dtype=float),
        "eta": settings.eta, "xi_ref": np.broadcast_to(np.asarray(settings.xi_ref, float), (m,)),
        "eps": np.asarray(settings.eps, dtype=float).reshape(2, m),
        "bounds": asdict(settings.bounds), "cold_after_failures": settings.cold_after_failures,
        "schedules": schedules,
    }


def read_settings(payload: bytes, previous: LoopSettings | None = None) -> LoopSettings:
    """A validated ``settings`` reply: the layout (:func:`~vicmpc.common.protocol.decode`),
    positive T, period and η, the bounds, and every schedule (rebuilt, and checked as a
    ``kref`` sample is, unless ``previous`` holds it already: the same start, id and wire form).

    Raises:
        ProtocolError: the reasons of :func:`~vicmpc.common.protocol.decode`, ``settings``
            (values an MPC cannot use) or ``schedule``.
    """
    msg = P.decode("settings", payload)
    for name in ("T", "period", "eta"):
        if not msg[name] > 0:
            raise P.ProtocolError("settings", f"{name} must be > 0, got {msg[name]}")
    bounds = msg["bounds"]
    if not all(isinstance(v, int | float) and not isinstance(v, bool) and np.isfinite(v)
               for v in bounds.values()):
        raise P.ProtocolError("settings", "bounds must map names to finite numbers")
    try:
        mpc = MpcSettings(T=msg["T"], N=msg["N"], period=msg["period"], w=msg["w"],
                          eta=msg["eta"], xi_ref=msg["xi_ref"], eps=msg["eps"].ravel(),
                          bounds=OcpBounds(**bounds),
                          cold_after_failures=msg["cold_after_failures"])
    except (ProblemError, TypeError) as exc:
        raise P.ProtocolError("settings", f"bounds: {exc}") from None
    known = previous.wire if previous is not None else {}
    try:
        kref = TimedSchedule.from_wire(msg["schedules"], msg["m"], msg["version"], known)
    except (ScheduleError, ValueError) as exc:
        raise P.ProtocolError("schedule", str(exc)) from None
    held = {id(schedule) for _, schedule in known.values()}
    for _, _, schedule in kref.entries():
        if id(schedule) not in held:
            P.check_schedule(schedule)
    forms = {(float(item["start"]), item["id"]): item["schedule"] for item in msg["schedules"]}
    wire = {(start, ident): (forms[start, ident], schedule)
            for start, ident, schedule in kref.entries()}
    return LoopSettings(sender=msg["sender"], version=msg["version"],
                        scenario=msg["scenario"], m=msg["m"], mpc=mpc, kref=kref, wire=wire)
