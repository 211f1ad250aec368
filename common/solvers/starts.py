"""Where the fast backend's starts begin (:mod:`.interior`): its settings, the order of the
starts of one solve (:func:`runs`) and each start's first iterate (:func:`starting_point`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..horizon import Horizon
from ..solution import Solution, initial_guess, plan_shift, shift_rows
from .interior_loop import Iterate

#: Starts from the references, each (μ_0, objective curvature), tried while no start of a
#: solve has found a plan: the rescue starts of ``fast``, and of ``fast-multistart`` where
#: its own starts have not run them.
REFERENCE_STARTS = ((1e-3, 10.0), (1e-2, 1.0), (1e-1, 100.0))


@dataclass(frozen=True)
class InteriorSettings:
    """Settings of :class:`.interior.InteriorPointSolver`.

    Attributes:
        tol: convergence tolerance on the scaled KKT conditions (the box is [−1, 1]).
        max_iter: iteration cap of a start from the references.
        max_iter_warm: iteration cap of a warm start (a warm start that far from converging
            is usually stuck; the cold starts follow).
        cold_starts: the starts from the references, each (initial barrier parameter μ_0,
            objective curvature: the objective is scaled so that its median curvature is
            this). The problem is not convex and each start's central path may end in
            another local optimum: a cold solve runs every one, a warm solve the first
            ``cold_starts_when_warm`` after its warm start (the first alone if none and the
            warm start is not found), and the lowest cost found is kept. The first start
            also sets the warm start's scaling.
        cold_starts_when_warm: how many cold starts a warm solve runs after its warm start.
        recentred_warm: (μ_0, objective curvature) of a second start from the shifted
            previous plan, right after the warm start, without the previous multipliers
            (they start at μ_0 / distance to the bounds); None: no such start. A larger μ_0
            lets the iterate leave the previous plan's basin.
        rescue_starts: starts from the references, each (μ_0, objective curvature), that
            run only while no start of the solve has found a plan: they change no plan that
            is found without them.
        improve_within: once a plan is found, a further start begins, and runs, only until
            this share of ``max_wall_s`` has passed since the solve began (a start cut
            there is dropped); the starts before a plan is found have all of it.
        mu_warm: initial barrier parameter from a shifted previous plan.
        bound_push: how far a starting point is moved inside its bounds, relative: by
            ``bound_push`` × min(max(1, |lower bound|), upper − lower bound).
        max_corrections: second-order corrections per iteration.
        warm_duals: warm-start the bound multipliers too (shifted like the plan), not only
            the terminal multipliers.
    """

    tol: float = 1e-8
    max_iter: int = 200
    max_iter_warm: int = 50
    cold_starts: tuple[tuple[float, float], ...] = ((1e-1, 10.0),)
    cold_starts_when_warm: int = 0
    recentred_warm: tuple[float, float] | None = None
    rescue_starts: tuple[tuple[float, float], ...] = REFERENCE_STARTS
    improve_within: float = 0.5
    mu_warm: float = 1e-6
    bound_push: float = 1e-2
    max_corrections: int = 4
    warm_duals: bool = True


#: The ``fast-multistart`` backend: a cold solve from the references at (μ_0, curvature) =
#: (1e-3, 100) and (1e-1, 100); a warm one from its warm start (at curvature 100), the plan
#: re-centred at (1, 100) and the first cold start; starting points 10× as far inside the
#: bounds as ``fast``'s; its rescue starts are the :data:`REFERENCE_STARTS` not yet run. Chosen
#: against FATROP on the bench's families and on held-out closed loops (N = 16, 40, 75); the
#: same plans on every machine unless a start is cut at ``improve_within``.
MULTISTART = InteriorSettings(
    cold_starts=((1e-3, 100.0), (1e-1, 100.0)), cold_starts_when_warm=1,
    recentred_warm=(1.0, 100.0), bound_push=1e-1)


def runs(settings: InteriorSettings, warm: Solution | None) -> list[tuple]:
    """The starts of one solve, in order, each (plan to start from or None for the
    references, with the previous solve's multipliers, μ_0, objective curvature,
    iteration cap, whether it runs only while no plan is found). The rescue starts are
    last: a plan found stops the solve before them."""
    cold = settings.cold_starts
    runs = []
    rescue_cold = False  # a warm solve's cold starts are a rescue unless asked for
    if warm is not None:
        runs.append((warm, True, *cold[0], settings.max_iter_warm, False))
        if settings.recentred_warm is not None:
            runs.append((warm, False, *settings.recentred_warm, settings.max_iter, False))
        cold = cold[: max(1, settings.cold_starts_when_warm)]
        rescue_cold = settings.cold_starts_when_warm == 0
    runs += [(None, False, mu, curvature, settings.max_iter, rescue_cold)
             for mu, curvature in cold]
    tried = {(run[2], run[3]) for run in runs if run[0] is None}
    runs += [(None, False, mu, curvature, settings.max_iter, True)
             for mu, curvature in settings.rescue_starts if (mu, curvature) not in tried]
    return runs


def starting_point(settings: InteriorSettings, horizon: Horizon, problem,
                   warm: Solution | None, previous: Iterate | None,
                   mu_cold: float) -> tuple[Iterate, float]:
    """The shifted plan (or the references) strictly inside the bounds; the previous
    solve's multipliers shifted alike, else μ / distance; and the initial μ
    (``mu_cold`` without the previous solve's multipliers)."""
    mu = settings.mu_warm if previous is not None else mu_cold
    push = settings.bound_push
    v0, xi0 = initial_guess(horizon, warm)
    x = np.hstack([v0 / horizon.v_ref, xi0])
    w = np.concatenate([x.ravel(), problem.kernel.terminal_residual(x)])
    lower, upper = problem.lower, problem.upper
    margin = push * np.minimum(np.maximum(1.0, np.abs(lower)), upper - lower)
    w = np.clip(w, lower + margin, upper - margin)
    zl, zu = mu / (w - lower), mu / (upper - w)
    if previous is None:
        return Iterate(w=w, y=np.zeros(problem.eps.size), zl=zl, zu=zu), mu
    y = previous.y.copy()
    if settings.warm_duals:
        shift = plan_shift(horizon, warm)

        def shifted(z):
            return np.concatenate([shift_rows(problem.plan(z), shift).ravel(),
                                   problem.slack(z)])

        zl = np.maximum(shifted(previous.zl), 1e-3 * zl)
        zu = np.maximum(shifted(previous.zu), 1e-3 * zu)
    return Iterate(w=w, y=y, zl=zl, zu=zu), mu

