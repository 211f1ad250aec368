"""The control tick's state sample from the kernel's arrays (services/loop/sampler.py): byte
for byte the generic encoder's, through pushes, a new K_ref schedule, a strategy switch, a
safety stop and its recovery, a reset; and refused where the kernel does not hold a value."""

from dataclasses import replace

import msgpack
import numpy as np
import pytest

from vicmpc.common import tick
from vicmpc.common.schedules import Constant
from vicmpc.services.loop.sampler import KERNEL_ARRAYS, STAGED
from vicmpc.services.loop.samples import LOOP_FIELDS

from .support.loop import in_process_loop

pytestmark = pytest.mark.skipif(not tick.available(), reason="no C compiler for the tick kernel")


class _Sent:
    """Stands in for the state publisher: keeps what the loop puts."""

    def __init__(self):
        self.payloads: list[bytes] = []

    def put(self, payload: bytes) -> None:
        self.payloads.append(payload)


def _events(loop, k: int) -> None:
    """What happens to both loops at tick k."""
    t = loop.plant_state.t
    if k == 150:
        loop.wrench_board.wrenches.append((t, 0.2, np.array([12.0, -4.0, 6.0, 0.3, 0.0, 0.1])))
    elif k == 300:
        loop.kref.add(t, Constant(np.diag([500.0, 500.0, 500.0, 40.0, 40.0, 40.0])), now=t)
    elif k == 450:
        assert loop._command("strategy", {"name": "tank"})["ok"]
    elif k == 600:
        loop._latch("joint_velocity", "a stop for the test")
    elif k == 650:
        assert loop._command("recover", {})["ok"]
    elif k == 800:
        assert loop._command("reset", {"scenario": "paper-fr3", "strategy": "naive",
                                       "start": True})["ok"]


def test_the_sampler_s_samples_are_the_generic_encoder_s_byte_for_byte():
    with in_process_loop() as fast, in_process_loop() as generic:
        sent = {}
        for loop in (fast, generic):
            loop.sender = "loop-test"
            loop.state_pub = sent[id(loop)] = _Sent()
        packed = []
        for k in range(1000):
            if k == 800:  # before the reset makes a new sampler
                packed.append(fast.sampler.packed)
            generic.sampler = None  # every sample through tick_fields and the Encoder
            for loop in (fast, generic):
                _events(loop, k)
            fast.sampler.sender = "loop-test"
            fast.tick()
            generic.tick()
        a, b = sent[id(fast)].payloads, sent[id(generic)].payloads
        assert len(a) == len(b) == 1000
        assert [k for k, (x, y) in enumerate(zip(a, b, strict=True)) if x != y] == []
        assert not fast.sampler.refused
        # the sampler packed every control tick but the first of each run (learnt from its
        # generic sample); the stop's 50 ticks are generic
        assert packed == [599 + 150] and fast.sampler.packed == 199
        assert fast._samples_status() == {"packer": "kernel", "from_kernel": 199}
        assert generic._samples_status() == {"packer": "generic", "from_kernel": 0}
        assert fast.safety.counts == generic.safety.counts == {"joint_velocity": 1}
        assert fast.scenario.name == "paper-fr3"


def test_a_layout_whose_kernel_field_is_not_the_kernel_s_is_refused():
    with in_process_loop() as loop:
        loop.state_pub = _Sent()
        loop.tick()  # learnt from the first control tick
        sampler = loop.sampler
        assert sampler.ready
        loop_fields, fields = loop._encoded
        assert set(KERNEL_ARRAYS) <= set(loop_fields) | set(fields)
        values = {**loop_fields, **fields}
        scalars = tuple(values[name] for name in LOOP_FIELDS)
        arrays = tuple(values[name] for name in STAGED)
        seq, t = loop.seq + 1, loop.plant_state.t
        assert sampler.encode(seq, t, scalars, arrays) is not None
        # the loop's scalars one short or one msgpack refuses, an array of another size or
        # dtype: not packed
        for odd_scalars, odd_arrays in (
                (scalars[:-1], arrays), ((*scalars[:-1], object()), arrays),
                (scalars, (*arrays[:2], np.zeros(3), arrays[3])),
                (scalars, (*arrays[:3], arrays[3].astype(np.float32)))):
            assert sampler.encode(seq, t, odd_scalars, odd_arrays) is None
        assert msgpack.unpackb(sampler.encode(seq, t, scalars, arrays)) == \
            msgpack.unpackb(loop.encoder.encode("state", seq, t, loop.sender, loop_fields, fields))
        # a control tick's sample that does not fit goes the generic way and is learnt from
        core = loop.core
        core.prepare(loop.plant_state)  # a tick's work up to its sample, as the tick does it
        done = core.act(loop.plant_state)
        odd = replace(done, gains=done.gains._replace(v=np.zeros(3)))
        before = sampler.packed
        loop._publish_control_state(odd, np.zeros(6))
        assert sampler.packed == before and sampler.ready and not sampler.refused
        assert msgpack.unpackb(loop._outgoing[0])["v"] == np.zeros(3).tobytes()
        assert sampler.encode(seq, t, scalars, arrays) is None  # v is 6 again
        # a layout that does not make the generic payload again is refused
        loop_fields, fields = loop._encoded
        payload = loop._outgoing[0]
        assert sampler.learn((loop_fields, fields), payload, loop.seq, loop.plant_state.t)
        flipped = payload[:-1] + bytes([payload[-1] ^ 1])
        assert not sampler.learn((loop_fields, fields), flipped, loop.seq, loop.plant_state.t)
        assert sampler.refused and not sampler.ready
        sampler.refused = False
        # a value that is not what the kernel holds: the layout is refused
        fields["x_err"] = fields["x_err"] + 1e-12
        assert not sampler.learn((loop_fields, fields), payload, loop.seq, loop.plant_state.t)
        assert sampler.refused and not sampler.ready  # the layout it had is dropped too
        loop.tick()  # packed by the generic encoder, and not learnt again
        assert not sampler.ready
        assert loop._samples_status() == {"packer": "refused", "from_kernel": 2}  # this test's
