"""The loop's ``cmd/*`` queryables: start, stop, reset, strategy, recover, config.

A mixin of :class:`~.main.LoopService`: each verb acts on the service's own state between
ticks, and every reply carries the loop's configuration (:meth:`Commands._config`).
"""

from __future__ import annotations

from vicmpc.common.loopcore import STRATEGIES
from vicmpc.common.scenarios import SCENARIOS

from ..transport import command_arguments, reply
from ..verbs import check_arguments


class Commands:
    """``cmd/<verb>`` handling for the loop service (answers are ``{"ok", "message", ...}``)."""

    def _handle_commands(self) -> None:
        for verb, queryable in self.commands.items():
            query = queryable.try_recv()
            if query is None:
                continue
            try:
                answer = self._command(verb, check_arguments(verb, command_arguments(query)))
            except Exception as exc:  # a bad command must not stop the loop
                answer = {"ok": False, "message": f"{type(exc).__name__}: {exc}"}
            if not answer.get("ok"):
                self._reject(f"cmd/{verb}", "refused")
                # a refusal carries the configuration too: a client tells a loop's answer by it
                answer = {**self._config(), **answer}
            reply(query, answer)

    def _command(self, verb: str, args: dict) -> dict:
        if verb == "start":
            until = args.get("until")
            if until is not None and not (isinstance(until, int | float) and until >= 0):
                return {"ok": False, "message": "until must be a loop time ≥ 0 in seconds"}
            self.stop_at = None if until is None else float(until)
            self.running = True
        elif verb == "stop":
            self.running = False
        elif verb == "reset":
            scenario = args.get("scenario", self.scenario.name)
            strategy = args.get("strategy", self.strategy_name)
            if scenario not in SCENARIOS or strategy not in STRATEGIES:
                return {"ok": False, "message": f"unknown scenario or strategy: {args}"}
            friction = args.get("friction", None)
            self.reset(scenario, strategy, friction)
            self.running = bool(args.get("start", False))
        elif verb == "strategy":
            name = args.get("name")
            if name not in STRATEGIES:
                return {"ok": False, "message": f"strategy must be one of {STRATEGIES}"}
            self.strategy_name = name
            self.strategy = self._make_strategy(name, current=self.core.gains)
            self.core.switch(self.strategy)
        elif verb == "recover":  # a latched safety stop or fault cleared: run again from here
            cleared = self.clear_safety()
            if self.fault is None and not cleared:
                return {"ok": True, "message": "no fault to recover from", **self._config()}
            recovered, self.fault = self.fault or cleared, None
            self.running = True
            return {"ok": True, "message": verb, "recovered": recovered, **self._config()}
        elif verb == "config":
            for name, value in dict(args.get("set", {})).items():
                if name == "decimation":
                    self.decimation = max(1, int(value))
                elif name == "plan_max_age":
                    if isinstance(value, bool) or not (isinstance(value, int | float)
                                                       and 0 < value < float("inf")):
                        return {"ok": False, "message": "plan_max_age is a time > 0 in seconds"}
                    self.max_age = float(value)
                    if hasattr(self.strategy, "max_age"):  # followed plans age out too
                        self.strategy.max_age = self.max_age
                else:
                    return {"ok": False, "message": f"cannot set {name!r}"}
        return {"ok": True, "message": verb, **self._config()}

    def _config(self) -> dict:
        return {
            "scenario": self.scenario.name, "strategy": self.strategy_name,
            "clock": self.clock, "friction": self.friction, "running": self.running,
            "t": self.plant_state.t, "decimation": self.decimation, "plan_max_age": self.max_age,
            "mpc_period": self.scenario.mpc.period, "T": self.scenario.mpc.T,
            "N": self.scenario.mpc.N, "robot": self.robot, "plant": self.plant_name,
            "safety": self.safety.reason, "kref_version": self.kref.version,
            "kref_ids": self.kref.ids(), **self._received("kref"), **self._received("wrench"),
        }

    def _received(self, kind: str) -> dict:
        """How many ``kind`` samples the loop took, and refused by reason (for a sender that
        confirms what it put)."""
        prefix = f"{kind}:"
        return {f"{kind}_accepted": self.accepted[kind],
                f"{kind}_rejected": {k[len(prefix):]: n for k, n in self.rejections.items()
                                     if k.startswith(prefix)}}
