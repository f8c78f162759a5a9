"""The gain design of the paper's protocol: P from the algebraic Riccati equation (30).

The agent model (20) is the double integrator A = [[0, 1], [0, 0]], B = [[0], [1]] acting on
x = [x1, x2] (x1 = ΔQ/α in pu, x2 its rate in pu/s). With R = 1 the ARE

    P A + Aᵀ P − P B Bᵀ P + M = 0                                                 (30)

has a closed form for diagonal M = diag(q1, q2): Bᵀ P = [√q1, √(q2 + 2√q1)]. Conversely any
K = [k1, k2] with k1 > 0 and k2² > 2·k1 is the LQR gain of M = diag(k1², k2² − 2·k1)
(docs/notes/adaptive-law.md §1).

Default design K = [60, 12], i.e. M = diag(3600, 24): a graph mode of gain c = ρλ has the closed-loop
polynomial s² + c·k2·s + c·k1, whose slow root tends to −k1/k2 = −5 s⁻¹ as ρ grows, so the swarm
settles in about 3.3/(k1/k2) ≈ 0.7 s. The paper's obvious choice M = I gives K = [1, √3], whose slow
root is −0.58 s⁻¹: nothing settles faster than about 6 s whatever ρ does.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

A: NDArray[np.float64] = np.array([[0.0, 1.0], [0.0, 0.0]])
B: NDArray[np.float64] = np.array([[0.0], [1.0]])
DEFAULT_GAIN: tuple[float, float] = (60.0, 12.0)
"""K = BᵀP = [k1 (s⁻²), k2 (s⁻¹)] of M = diag(3600, 24); see the module docstring for why."""


def _check_M(M: ArrayLike) -> NDArray[np.float64]:
    m = np.asarray(M, dtype=float)
    if m.shape != (2, 2):
        raise ValueError(f"M must be a 2x2 matrix (the state is [x1, x2]); got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        raise ValueError(f"M must be finite; got {m.tolist()}")
    if not np.allclose(m, m.T, rtol=1e-12, atol=1e-12):
        raise ValueError(f"M must be symmetric; got {m.tolist()}")
    if np.min(np.linalg.eigvalsh(m)) <= 0.0:
        raise ValueError(f"M must be positive definite (eq. 30); eigenvalues {np.linalg.eigvalsh(m)}")
    return m


def solve_are(M: ArrayLike) -> NDArray[np.float64]:
    """P > 0 solving eq. (30) for the double integrator and the positive definite 2x2 M."""
    from scipy.linalg import solve_continuous_are  # here: an agent process never designs a gain (scipy slows a start)

    m = _check_M(M)
    P = solve_continuous_are(A, B, m, np.eye(1))
    return np.asarray(0.5 * (P + P.T), dtype=float)


def are_residual(P: ArrayLike, M: ArrayLike) -> NDArray[np.float64]:
    """Left-hand side of eq. (30), P A + Aᵀ P − P B Bᵀ P + M (zero at the solution)."""
    p = np.asarray(P, dtype=float)
    return np.asarray(p @ A + A.T @ p - p @ B @ B.T @ p + np.asarray(M, dtype=float), dtype=float)


def gain_from_M(M: ArrayLike) -> NDArray[np.float64]:
    """K = BᵀP, shape (2,): [k1 in s⁻², k2 in s⁻¹], for the ARE solution P of M."""
    return np.asarray((B.T @ solve_are(M)).ravel(), dtype=float)


def M_from_gain(k1: float, k2: float) -> NDArray[np.float64]:
    """The diagonal M = diag(k1², k2² − 2·k1) whose ARE gives K = [k1, k2].

    Raises ValueError unless k1 > 0 and k2² > 2·k1 (otherwise no M > 0 has this gain).
    """
    if not (np.isfinite(k1) and np.isfinite(k2)) or k1 <= 0.0 or k2 <= 0.0:
        raise ValueError(f"gain K = [{k1}, {k2}] must have k1 > 0 and k2 > 0")
    if k2 * k2 <= 2.0 * k1:
        raise ValueError(
            f"gain K = [{k1}, {k2}] is not an LQR gain of the double integrator: it needs "
            f"k2² > 2·k1 (here {k2 * k2:g} ≤ {2.0 * k1:g}); "
            f"raise k2 above {np.sqrt(2.0 * k1):.6g} or lower k1"
        )
    return np.diag([k1 * k1, k2 * k2 - 2.0 * k1])
