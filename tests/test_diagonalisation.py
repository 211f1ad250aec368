"""Double diagonalisation (eq. 6, 8, 9) and continuous slots."""

import numpy as np
import pytest

from vicmpc.common.diagonalisation import (
    ModeTracker,
    damping,
    double_diagonalise,
    order_by_axes,
    stiffness,
)
from vicmpc.common.errors import GainError


def _spd(rng, m, scale=1.0):
    A = rng.normal(size=(m, m))
    return scale * (A @ A.T + m * np.eye(m))


def test_eq6_reproduces_lambda_and_k(rng):
    Lambda, K = _spd(rng, 6), _spd(rng, 6, 100.0)
    modes = double_diagonalise(Lambda, K)
    assert np.allclose(modes.H @ modes.H.T, Lambda)
    assert np.allclose(stiffness(modes.H, modes.v), K)


def test_eq9_damping_gives_ratio_xi_per_mode(rng):
    Lambda, K = _spd(rng, 3), _spd(rng, 3, 50.0)
    modes = double_diagonalise(Lambda, K)
    xi = np.array([0.2, 0.7, 1.3])
    D = damping(modes.H, modes.v, xi)
    H_inv = np.linalg.inv(modes.H)
    modal_D = H_inv @ D @ H_inv.T  # 2 diag(ξ√v)
    assert np.allclose(modal_D, np.diag(2 * xi * np.sqrt(modes.v)))


def test_non_spd_is_rejected(rng):
    with pytest.raises(GainError, match="not positive definite"):
        double_diagonalise(_spd(rng, 3), -np.eye(3))
    with pytest.raises(GainError, match="singularity"):
        double_diagonalise(np.diag([1.0, 0.0, 1.0]), np.eye(3))


def test_first_order_follows_task_axes():
    Lambda = np.diag([3.0, 2.0, 1.0])
    K = np.diag([300.0, 20.0, 50.0])  # eigh order would be y, z, x
    modes = order_by_axes(double_diagonalise(Lambda, K))
    assert np.allclose(modes.v, [100.0, 10.0, 50.0])
    assert np.allclose(np.abs(modes.H), np.sqrt(Lambda))


def test_slots_stay_attached_when_eigenvalues_cross():
    """v_x = K_x/Λ_x oscillates through v_y: eigh's order swaps, the slots do not."""
    Lambda = np.diag([3.0, 2.5, 1.0])
    tracker = ModeTracker()
    eigh_orders = set()
    for t in np.linspace(0, 2 * np.pi, 400):
        K = np.diag([200 + 150 * np.sin(t), 200.0, 60.0])
        modes = tracker.update(Lambda, K)
        sorted_modes = double_diagonalise(Lambda, K)
        x_position = int(np.argmax(np.abs(np.linalg.inv(sorted_modes.H).T[0])))
        eigh_orders.add(x_position)
        assert np.allclose(modes.v, np.diag(K) / np.diag(Lambda))
        assert np.allclose(stiffness(modes.H, modes.v), K)
    assert len(eigh_orders) >= 2  # eigh really moved the x mode


def test_coupled_near_crossing_keeps_gains_continuous(rng):
    """With coupling the crossing is avoided; the tracked basis and K(v) stay continuous."""
    A = np.eye(3) + 0.05 * rng.normal(size=(3, 3))
    Lambda = A @ np.diag([3.0, 3.0, 1.0]) @ A.T
    tracker = ModeTracker()
    previous = None
    for t in np.linspace(0, 2 * np.pi, 2000):
        K = np.diag([200 + 150 * np.sin(t), 200.0, 60.0])
        modes = tracker.update(Lambda, K)
        if previous is not None:
            assert np.abs(modes.H - previous.H).max() < 0.1
            assert np.abs(modes.v - previous.v).max() < 2.0
        previous = modes


def test_tracker_seeded_with_a_basis_continues_it(rng):
    Lambda, K = _spd(rng, 4), _spd(rng, 4, 10.0)
    first = ModeTracker().update(Lambda, K)
    permuted = first.H[:, [2, 0, 3, 1]] * np.array([1, -1, 1, -1])
    again = ModeTracker(permuted).update(Lambda, K)
    assert np.allclose(again.H, permuted)
    assert np.allclose(again.v, first.v[[2, 0, 3, 1]])


def test_a_stack_is_tracked_exactly_as_one_step_at_a_time(rng):
    """update_many (prepare's batched path) gives update's numbers bit for bit, through
    eigenvalue crossings, seeded or not, and refuses a non-SPD step."""
    A = np.eye(3) + 0.05 * rng.normal(size=(3, 3))
    Lambda = A @ np.diag([3.0, 2.5, 1.0]) @ A.T
    K = np.stack([np.diag([200 + 150 * np.sin(t), 200.0, 60.0])
                  for t in np.linspace(0, 2 * np.pi, 120)])
    for seed in (None, ModeTracker().update(Lambda, K[0]).H[:, [1, 2, 0]]):
        one, many = ModeTracker(seed), ModeTracker(seed)
        steps = [one.update(Lambda, k) for k in K]
        H, v = many.update_many(Lambda, K)
        assert np.array_equal(H, np.stack([s.H for s in steps]))
        assert np.array_equal(v, np.stack([s.v for s in steps]))
        assert np.array_equal(many.H, one.H)  # and it continues from the same basis
    K[5] = -np.eye(3)
    with pytest.raises(GainError, match="not positive definite"):
        ModeTracker().update_many(Lambda, K)
