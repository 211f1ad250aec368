"""The loop's state samples: encoded (generic, or by the sampler from the kernel's arrays),
held until the plant has its command, then put. A mixin of :class:`~.main.LoopService`."""

from __future__ import annotations

import numpy as np

from vicmpc.common.loopcore import SOURCES, TickResult
from vicmpc.common.trace import tick_fields

#: What a state sample says of the loop (its scalars), in order.
LOOP_FIELDS = ("m", "n", "watchdog", "strategy", "solve", "kref_count", "plant", "fault",
               "kref_version", "safety", "gain_source")


class Samples:
    """The state samples of :class:`~.main.LoopService`."""

    def encode_state(self, fields: dict, solve: bool) -> bytes:
        """The next state sample: this tick's fields (:func:`tick_fields`) and the loop's."""
        self.seq += 1
        core = self.core
        self._offer_settings()
        source = fields.pop("gain_source", None)
        fields.pop("safety", None)  # the stop's reason goes instead
        del fields["t"]
        loop = {**self._loop_fields(solve, SOURCES[source] if source is not None else "n/a"),
                "Lambda": core.state.Lambda, "H": core.modes.H}
        self._encoded = (loop, fields)
        return self.encoder.encode("state", self.seq, self.plant_state.t, self.sender, loop,
                                   fields)

    def _loop_values(self, solve: bool, gain_source: str) -> tuple:
        """What a state sample says of the loop: the values of :data:`LOOP_FIELDS`."""
        m, n = self._dims
        return (m, n, getattr(self.strategy, "state", "n/a"), self.strategy_name, solve,
                self.kref.count, self.plant_name, self.fault or "", self.kref.version,
                self.safety.reason, gain_source)

    def _loop_fields(self, solve: bool, gain_source: str) -> dict:
        """:meth:`_loop_values` by name."""
        return dict(zip(LOOP_FIELDS, self._loop_values(solve, gain_source), strict=True))

    def _publish_control_state(self, tick: TickResult, wrench: np.ndarray) -> None:
        """A control tick's state sample (:meth:`_publish_state`), packed by the sampler in
        the kernel once it has learnt the layout from a generic one (learnt again from any
        control tick's sample that did not fit it)."""
        sampler = self.sampler
        if sampler is not None and sampler.ready and \
                self._publish_sample(*self._sample_inputs(tick, wrench)):
            return
        self._publish_state(tick_fields(self.core, self.plant_state, tick, wrench), solve=False)
        if sampler is not None and not sampler.refused:  # (again) from this sample
            sampler.learn(self._encoded, self._outgoing[0], self.seq, self.plant_state.t)

    def _sample_inputs(self, tick: TickResult, wrench: np.ndarray) -> tuple[tuple, tuple]:
        """What a control tick's sample takes from Python: the loop's scalars and the
        sampler's staged arrays (:data:`.sampler.STAGED`)."""
        self._offer_settings()  # before the sample states the version
        gains = tick.gains
        return (self._loop_values(False, gains.source),
                (self.core.external_wrench(wrench), wrench, gains.v, gains.xi))

    def _publish_sample(self, loop: tuple, arrays: tuple) -> bool:
        """The sampler's sample as the next to put; False if it did not fit."""
        payload = self.sampler.encode(self.seq + 1, self.plant_state.t, loop, arrays)
        if payload is None:
            return False
        self.seq += 1
        core = self.core
        self._outgoing = (payload, self.seq, self.plant_state.t, core.state.Lambda,
                          core.modes.H, core.modes.v)
        return True

    def _publish_state(self, fields: dict, solve: bool) -> None:
        """Encode this tick's state sample; :meth:`step_plant` puts it once the plant has its
        command (the command first, as on the robot)."""
        core = self.core
        self._outgoing = (self.encode_state(fields, solve), self.seq, self.plant_state.t,
                          core.state.Lambda, core.modes.H, core.modes.v)

    def _send_state(self) -> None:
        """Put the encoded state sample, if one waits (noted as sent for its plan's checks)."""
        if self._outgoing is not None:
            payload, seq, t, Lambda, H, v_ref = self._outgoing
            self._outgoing = None
            self.inbox.sent(seq, t, Lambda, H, v_ref)
            self.state_pub.put(payload)

    def _put_state(self, fields: dict, solve: bool) -> None:
        """Encode and put a state sample at once (the sim clock's solve request; the robot's
        sample, held past its command)."""
        Samples._publish_state(self, fields, solve)
        self._send_state()
