"""Checking a K_ref schedule over a time span: finite, symmetric and positive definite.

:func:`validate` checks a schedule (:mod:`.schedules`) everywhere on the span it samples, with
a message naming the entry and the instant that fail.
"""

from __future__ import annotations

import numpy as np

from .errors import ScheduleError
from .schedules import Ramp, Schedule, Sinusoid, Steps, Table, evaluate_many

#: Most instants :func:`validate` samples a span at (each costs an eigen-decomposition).
MAX_SAMPLES = 200_000


def _check_times(schedule: Schedule, t_start: float, t_end: float,
                 min_samples: int = 200, max_samples: int = MAX_SAMPLES) -> np.ndarray:
    """Instants that cover the span: breakpoints and a grid of at least ``min_samples`` points,
    fine enough for the fastest sinusoid (24 samples per period), of at most ``max_samples``."""
    times = [t_start, t_end]
    step = (t_end - t_start) / min_samples if t_end > t_start else 1.0
    match schedule:
        case Sinusoid(omega=w):
            w_max = float(np.max(np.abs(w)))
            if w_max > 0:
                step = min(step, 2 * np.pi / w_max / 24.0)
        case Steps(times=br) | Table(times=br):
            times += [t for t in br.tolist() if t_start <= t <= t_end]
        case Ramp(t0=t0, t1=t1):
            times += [t for t in (t0, t1) if t_start <= t <= t_end]
    count = min(int(np.ceil((t_end - t_start) / step)) + 1, max_samples) \
        if t_end > t_start else 1
    grid = np.linspace(t_start, t_end, max(count, 2))
    return np.unique(np.concatenate([grid, times]))


#: Instants :func:`validate` checks at once (bounded memory on long spans).
_CHUNK = 4096


def validate(schedule: Schedule, t_start: float = 0.0, t_end: float = 0.0,
             min_samples: int = 200, max_samples: int = MAX_SAMPLES) -> None:
    """Check K_ref(t) is finite, symmetric and positive definite on [t_start, t_end].

    The span is sampled at every breakpoint and on a grid of 24 samples per period of the
    fastest sinusoid (at least ``min_samples`` samples, at most ``max_samples``: a receiver
    bounds its work, as a sinusoid of 1e9 rad/s would otherwise ask for the cap). For a
    sinusoid whose offset and amplitude are diagonal the worst case offset − |amplitude| is
    also checked exactly.

    Raises:
        ScheduleError: naming the entry, the instant and what to change.
    """
    if not (np.isfinite(t_start) and np.isfinite(t_end) and t_end >= t_start):
        raise ScheduleError(f"validation span must be finite with t_end ≥ t_start ({t_start}, "
                            f"{t_end})")
    for name in schedule.__dataclass_fields__:
        value = np.asarray(getattr(schedule, name), dtype=float)
        bad = np.argwhere(~np.isfinite(value))
        if bad.size:
            raise ScheduleError(
                f"{schedule.kind}.{name} has a non-finite entry at index {tuple(bad[0])}"
            )
    if isinstance(schedule, Sinusoid):
        o, a = schedule.offset, schedule.amplitude
        diagonal = np.allclose(o, np.diag(np.diag(o))) and np.allclose(a, np.diag(np.diag(a)))
        if diagonal:
            worst = np.diag(o) - np.abs(np.diag(a))
            k = int(np.argmin(worst))
            if worst[k] <= 0:
                raise ScheduleError(
                    f"sinusoid: entry ({k},{k}) reaches {worst[k]:g} ≤ 0 (offset "
                    f"{o[k, k]:g}, amplitude {a[k, k]:g}); K_ref must stay positive definite: "
                    "make |amplitude| smaller than the offset"
                )
    times = _check_times(schedule, t_start, t_end, min_samples, max_samples)
    for lo in range(0, len(times), _CHUNK):
        _check_spd(schedule, times[lo:lo + _CHUNK])


def _check_spd(schedule: Schedule, times: np.ndarray) -> None:
    """Raise at the first of ``times`` where K_ref is not symmetric or not SPD."""
    Ks = evaluate_many(schedule, times)
    asym = np.abs(Ks - np.swapaxes(Ks, 1, 2))
    scale = np.maximum(1.0, np.abs(Ks).max(axis=(1, 2)))
    asymmetric = asym.max(axis=(1, 2)) > 1e-9 * scale
    indefinite = np.linalg.eigvalsh(Ks)[:, 0] <= 0
    bad = np.flatnonzero(asymmetric | indefinite)
    if not bad.size:
        return
    first, K, t = int(bad[0]), Ks[bad[0]], float(times[bad[0]])
    if asymmetric[first]:
        i, j = np.unravel_index(int(np.argmax(asym[first])), K.shape)
        raise ScheduleError(
            f"{schedule.kind}: K_ref({t:g}) is not symmetric: entry ({i},{j}) = {K[i, j]:g} "
            f"but ({j},{i}) = {K[j, i]:g}; give symmetric matrices"
        )
    eigvals, eigvecs = np.linalg.eigh(K)
    k = int(np.argmax(np.abs(eigvecs[:, 0])))
    raise ScheduleError(
        f"{schedule.kind}: K_ref({t:g}) is not positive definite: smallest eigenvalue "
        f"{eigvals[0]:g}, mostly along entry ({k},{k}) = {K[k, k]:g}; raise that "
        "stiffness or reduce the off-diagonal coupling"
    )
