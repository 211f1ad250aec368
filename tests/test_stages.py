"""One step's CasADi functions: the regime switched at run time equals all three evaluated."""

import casadi as ca
import numpy as np

from vicmpc.common.solvers.stages import stage_functions, switched_stage_functions


def test_switched_stages_equal_the_three_branch_stages_in_every_regime():
    """Choosing each mode's regime at run time gives the same step and derivatives (and the
    same sparsity) as evaluating all three regimes, under-, over- and near-critically
    damped."""
    m = 6
    reference, switched = stage_functions(m), switched_stage_functions(m)
    for a, b in zip(reference, switched, strict=True):
        assert [a.sparsity_out(i) for i in range(a.n_out())] == \
            [b.sparsity_out(i) for i in range(b.n_out())]
    rng = np.random.default_rng(4)
    for xi in (rng.uniform(0.05, 0.9, m), rng.uniform(1.1, 3.0, m),
               1.0 + rng.normal(scale=1e-4, size=m)):
        x = np.r_[rng.uniform(0.05, 3.0, m), xi]
        T = np.eye(m) + 0.1 * rng.normal(size=(m, m))
        p = np.r_[T.ravel(order="F"), rng.normal(size=m), 1.0 / 30.0]
        scale = np.r_[rng.uniform(1.0, 3000.0, m), np.ones(m)]
        args = (rng.normal(size=2 * m), x, p, scale)
        for a, b, extra in ((reference[0], switched[0], ()),
                            (reference[1], switched[1], (rng.normal(size=2 * m),))):
            for u, w in zip(a(*args, *extra), b(*args, *extra), strict=True):
                u, w = np.array(ca.densify(u)), np.array(ca.densify(w))
                assert np.allclose(u, w, rtol=1e-12, atol=1e-12 * np.abs(u).max())
