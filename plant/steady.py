"""Equilibria of the plant: Newton polish of a settled state so that a run starts without a transient."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import root

F64 = NDArray[np.float64]


def polish(f: Callable[[F64], F64], x0: F64, unknowns: NDArray[np.int64], tol: float = 1e-9) -> F64:
    """Solve f(x)[unknowns] = 0 over x[unknowns], starting from x0 (other entries held).

    Variables are scaled by their magnitude so that watts and radians weigh alike; the residual of each
    state is scaled the same way. Raises RuntimeError when no equilibrium is found near x0, e.g. when
    the operating point is beyond what the IIDGs can carry.
    """
    scale = np.maximum(np.abs(x0[unknowns]), 1.0)
    base = x0.copy()

    def resid(z: F64) -> F64:
        x = base.copy()
        x[unknowns] = z * scale
        out: F64 = f(x)[unknowns] / scale
        return out

    sol = root(resid, x0[unknowns] / scale, method="hybr", options={"xtol": 1e-13})
    x = base.copy()
    x[unknowns] = sol.x * scale
    worst = float(np.max(np.abs(resid(sol.x)))) if unknowns.size else 0.0
    if not np.all(np.isfinite(x)) or worst > tol:
        raise RuntimeError(
            f"no steady operating point found (scaled residual {worst:.3g} after {sol.nfev} evaluations: "
            f"{sol.message}); check that the IIDGs can carry the loads and that the droop gains are sane"
        )
    return x
