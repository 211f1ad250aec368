"""The loop's tick, and its safety stop (:mod:`vicmpc.common.safety`).

A tick is a period under the strategy's gains, watched by the reflexes (on the sim clock, an
MPC strategy's tick at a sample instant first asks for its plan and waits for it); a reflex,
or any error inside a tick, latches the safety stop, whose periods command gravity and
joint-space damping only, through the torque guard (saturated, rate-limited: no jump), until
``cmd/recover``.

A mixin of :class:`~.main.LoopService`. While stopped the loop keeps its period and keeps
publishing: state samples say ``safety`` (the reason), ``gain_source`` ``safety`` and zero task
gains; status/loop says ``safety``, when it latched and how many stops of each kind there
were. The MPC's plans are not read and no solve is requested. On the real robot a libfranka
reflex is a ``fault`` instead (:mod:`.robot`): the robot stopped itself; ``cmd/recover`` clears
both.
"""

from __future__ import annotations

import contextlib
import sys
import time
from dataclasses import replace

import numpy as np

from vicmpc.common.errors import GainError
from vicmpc.common.loopcore import TickResult
from vicmpc.common.safety import stop_torque
from vicmpc.common.strategies import Gains, MpcStrategy
from vicmpc.common.trace import tick_fields

from .approach import Approach
from .robot_start import restart_core


class Ticks:
    """The tick, the safety stop's periods, latching and clearing (for
    :class:`~.main.LoopService`)."""

    def tick(self) -> None:
        """One period. Never raises: an error anywhere in it latches the safety stop, and a
        period the error cut short is finished stopped (the plant steps once a tick)."""
        k = self.k
        try:
            if self.safety.kind:
                self._stop_tick()
            else:
                self._control_tick()
        except Exception as exc:  # noqa: BLE001 — the loop must outlive any error in a tick
            self._latch("error", f"{type(exc).__name__}: {exc}")
            if self.k == k:
                try:
                    self._stop_tick()
                except Exception as again:  # noqa: BLE001 — e.g. the plant itself failing
                    self.safety.errors[type(again).__name__] += 1

    def _control_tick(self) -> None:
        """A period under the strategy's gains, watched by the reflexes."""
        self._read_inputs()
        plant_state = self.plant_state
        self._prepare(plant_state)
        kind, detail = self.core.reflex(plant_state)
        if kind:
            self._latch(kind, detail)
            self._stop_tick()
            return
        if (self.clock == "sim" and isinstance(self.strategy, MpcStrategy)
                and self.k % self.period_ticks == 0 and not self._solve_request()):
            return  # reset while it waited for its plan: the new run starts at its own tick
        tick = self.core.act(plant_state)
        non_finite = self.core.guard.counters.non_finite
        run = self.safety.torque(non_finite == self._non_finite_seen)
        self._non_finite_seen = non_finite
        if run:  # this tick sent the last finite command (the guard's); the next ones stop
            self._latch("non_finite_torque", f"{run} ticks in a row")
        wrench = self.wrench_board.at(plant_state.t)
        if self.k % self.decimation == 0:
            self._publish_control_state(tick, wrench)
        self.step_plant(tick.tau, wrench)

    def _solve_request(self) -> bool:
        """Sim clock: publish this tick's state as a solve request and wait for its plan;
        False where a ``cmd/reset`` answered meanwhile ended the run this tick belongs to."""
        core, t = self.core, self.plant_state.t
        fields = {"t": t, "x_err": core.state.x_err, "xd_err": core.state.xd_err,
                  "K_d": np.zeros((self.m, self.m)), "D_d": np.zeros((self.m, self.m)),
                  "K_ref": core.K_ref, "tau": self.plant_state.tau, "q": self.plant_state.q,
                  "qd": self.plant_state.qd, "F_ext_hat": core.F_ext_hat,
                  "v": np.full(self.m, np.nan), "xi": np.full(self.m, np.nan),
                  "v_ref": core.modes.v, "ee_position": core.state.position}
        self._put_state(fields, solve=True)
        deadline = time.monotonic() + self.args.sim_wait
        while time.monotonic() < deadline and not self.shutdown:
            self.inbox.drain()
            plan = self._timely(self.inbox.take())
            if plan is None:
                self._handle_commands()
                if self.core is not core:  # reset: a new plant, core and inbox
                    return False
                self.inbox.wait(0.001)
                continue
            self._apply_plan(plan)
            if plan is not None and abs(plan.t0 - t) < 1e-9:
                return True
        self.sim_timeouts += 1
        return True

    def _prepare(self, plant_state) -> None:
        """The core's task state and modes; a K_ref schedule that is not SPD here is dropped
        (counted) and the one before it used (a second failure raises).

        Raises:
            GainError: at a singular configuration, or with a K_ref not SPD here after the drop.
        """
        try:
            self.core.prepare(plant_state)
        except GainError:
            ident = self.kref.id_at(plant_state.t)
            dropped = ident != 0 and self.kref.drop(ident)
            if not dropped:
                raise
            self._reject("kref", "not_spd_at_runtime")
            self.core.prepare(plant_state)

    def _latch(self, kind: str, detail: str) -> None:
        """Latch a stop of ``kind`` (:data:`~vicmpc.common.safety.REFLEXES`) at this tick."""
        if self.safety.latch(kind, detail, self.plant_state.t):
            print(f"vicmpc-loop: safety stop at t = {self.plant_state.t:.3f} s: "
                  f"{self.safety.reason}", file=sys.stderr, flush=True)
            self._publish_status()

    def _stop_tick(self) -> None:
        """One period stopped: the stop law's torque, guarded, and a state sample."""
        self._read_inputs(plans=False)
        plant_state, core = self.plant_state, self.core
        try:  # the task state for the sample, and M and g for the stop law
            state = core.task_dynamics(plant_state)
            gravity, M = state.gravity, state.M
        except Exception:  # noqa: BLE001 — stopped already: M and g straight from the model
            state = None
            terms = core.dynamics.terms(plant_state.q, plant_state.qd)
            gravity, M = terms.gravity, terms.M
        target = stop_torque(gravity, M, plant_state.qd, self.scenario.safety.stop_damping)
        tau = self._guarded(target)
        if state is not None:
            with contextlib.suppress(Exception):  # a K_ref not SPD now: the last modes stand in
                core.reference_modes(plant_state.t)
        wrench = self.wrench_board.at(plant_state.t)
        if state is not None and core.modes is not None and self.k % self.decimation == 0:
            m = self.m
            gains = Gains(np.zeros((m, m)), np.zeros((m, m)), np.full(m, np.nan),
                          np.full(m, np.nan), "safety")
            tick = TickResult(tau, gains, core.K_ref, core.modes.v, core.F_ext_hat)
            self._publish_state(tick_fields(core, plant_state, tick, wrench), solve=False)
        self.step_plant(tau, wrench)

    def _guarded(self, target: np.ndarray) -> np.ndarray:
        """``target`` [Nm] through the loop's torque guard, from the last command sent (a
        non-finite target — a non-finite measured state — holds the last command)."""
        core = self.core
        tau = core.guard(target if np.isfinite(target).all() else core.guard.last)
        if core.kernel is not None:  # the compiled guard continues from this command too
            core.kernel.tau_last[:] = tau
        return tau

    def clear_safety(self) -> str:
        """Unlatch the stop (``cmd/recover``); returns the reason it had ("" if none).

        The reference starts again at the measured pose and blends into the scenario's
        (the robot's start, :class:`~.robot.Approach`): after a stop the arm is off its
        reference, and full stiffness towards it at once would snap it back. The torque guard
        continues from the stop's last command, the observer starts again and the strategy
        starts afresh (an MPC strategy holds K_ref until its next plan).
        """
        if not self.safety.kind:
            return ""
        plant_state, core = self.plant_state, self.core
        approach = Approach(self.scenario.reference)
        approach.anchor(plant_state.t, *core.dynamics.pose(plant_state.q))
        core.scenario = replace(core.scenario, reference=approach)
        restart_core(core, core.guard.last)
        self.strategy = self._make_strategy(self.strategy_name)
        core.switch(self.strategy)  # attached (a baseline reads the core), booked as a switch
        self._non_finite_seen = core.guard.counters.non_finite
        return self.safety.clear()

    def _safety_status(self) -> dict:
        """What the stop adds to status/loop."""
        s = self.safety
        return {"safety": s.reason, "safety_t": s.t, "safety_stops": dict(s.counts),
                "safety_errors": dict(s.errors)}

