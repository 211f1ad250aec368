"""vicmpc.common: the method, free of I/O and clocks.

Symbols of Thelenberg & Ott, "On Handling Variable Stiffness Parameters in Compliance Control
via MPC", mapped once to names used everywhere in this package:

=================  ==========================================================================
paper              vicmpc
=================  ==========================================================================
x̃, x̃̇              ``x_err``, ``xd_err``: task-space error and its rate (position; orientation
                   as rotation log of R_refᵀR, see :mod:`vicmpc.common.dynamics`)
Λ, μ, J, J#        ``Lambda``, ``mu``, ``J``, ``J_pinv_dyn`` (eq. 2)
K_d, D_d           ``K``, ``D``: stiffness and damping applied by the impedance law (eq. 3, 14)
K_ref(t)           ``K_ref``: reference stiffness from a schedule (:mod:`.schedules`)
H, v_ref           ``H``, ``v_ref``: double diagonalisation Λ = HHᵀ, K_ref = H diag(v_ref) Hᵀ
v, ξ               ``v``: transformed stiffness eigenvalues; ``xi``: damping ratios (eq. 8, 9)
w, η, ε            ``w``: eigenvalue weights; ``eta``: damping-ratio weight; ``eps``: terminal box
z, y               ``z``: predicted error state [y; ẏ] (eq. 10)
F_ext, F̂_ext       ``F_ext``: wrench on the robot in task coordinates; ``F_ext_hat``: estimate
=================  ==========================================================================
"""
