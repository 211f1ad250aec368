"""What the loop core gives the tick kernel (:mod:`.tick`): its configuration from the
scenario, and each tick x_ref(t) and K_ref(t) — evaluated by the kernel itself where they are
sinusoids (:class:`.references.SinusoidalPose`, :class:`.schedules.Sinusoid`), given again
whenever the scenario's reference or the store's entry in force is another object."""

from __future__ import annotations

import numpy as np

from .dynamics import PoseReference, TaskDynamics
from .guards import TorqueGuard
from .kref import Entry, TimedSchedule
from .observer import MomentumObserver
from .references import SinusoidalPose
from .scenarios import Scenario
from .schedules import Sinusoid, evaluate
from .tick import TickKernel


def configure(kernel: TickKernel, scenario: Scenario, dynamics: TaskDynamics,
              observer: MomentumObserver, guard: TorqueGuard) -> None:
    """The task's axes, the posture, the observer and guard settings, Pinocchio's terms."""
    k, c, task = kernel, kernel.context, scenario.task
    c.translations = len(task.translation_axes)
    c.orientation = int(task.orientation)
    for i, axis in enumerate(task.translation_axes):
        c.rows[i] = axis
    if scenario.posture is not None:
        c.posture = 1
        c.posture_stiffness = scenario.posture.stiffness
        c.posture_damping = scenario.posture.damping
        k.q_nominal[:] = scenario.posture.q_nominal
    c.dt = observer.dt
    k.observer_gain[:] = observer.gain
    k.tau_max[:] = guard.tau_max
    k.rate_step[0] = guard.rate_max * guard.dt
    k.tau_last[:] = guard.last
    k.A[:] = np.eye(3)  # the orientation map without orientation coordinates
    k.bind_terms(dynamics.arrays(), dynamics.support(), dynamics.data)


class KernelInputs:
    """The time-varying inputs of one kernel: x_ref(t) for ``dynamics``, K_ref(t) for
    ``modes``.

    Args:
        kernel: the loop core's kernel.
    """

    def __init__(self, kernel: TickKernel):
        self.kernel = kernel
        self._reference = None  # the reference the kernel was last given
        self._entry: Entry | None = None  # the store's entry the kernel was last given

    def reference(self, source, t: float) -> PoseReference | None:
        """x_ref(t) of ``source`` (the scenario's reference), or None where the kernel
        evaluates it at t (a sinusoid)."""
        k = self.kernel
        if source is not self._reference:
            self._reference = source
            sinusoid = isinstance(source, SinusoidalPose)
            if sinusoid:
                k.ref_p0[:], k.ref_amplitude[:] = source.position, source.amplitude
                k.ref_omega[:], k.ref_phase[:] = source.omega, source.phase
                k.ref_rate[:], k.ref_curvature[:] = source.rate, source.curvature
                k.ref_rotation[...] = source.rotation
            k.context.sinusoid = int(sinusoid)
        if k.context.sinusoid:
            k.context.t = t
            return None
        return source.at(t)

    def stiffness(self, kref: TimedSchedule, t: float) -> None:
        """K_ref(t) of ``kref`` into the kernel's ``K_ref``, or left to its ``modes`` where the
        schedule in force is a sinusoid."""
        k = self.kernel
        c = k.context
        entry = kref.entry(t)
        start, _, schedule = entry
        if entry is not self._entry:
            self._entry = entry
            sinusoid = isinstance(schedule, Sinusoid)
            if sinusoid:
                k.kref_offset[...], k.kref_amplitude[...] = schedule.offset, schedule.amplitude
                k.kref_omega[...], k.kref_phase[...] = schedule.omega, schedule.phase
                c.kref_uniform = int(schedule.argument is not None)
            c.kref_sinusoid = int(sinusoid)
        if c.kref_sinusoid:
            c.kref_t = t - start
        else:
            k.K_ref[...] = evaluate(schedule, t - start)
