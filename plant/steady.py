"""Equilibria of the plant: Newton polish of a settled state so that a run starts without a transient."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import root

from voltswarm.errors import RunError

F64 = NDArray[np.float64]

RHO = 1e-12
"""Acceptance of `polish`: relative error in the unknowns that the final residual may correspond to."""
_FD_STEP = 1e-7  # forward-difference step of the Jacobian, in scaled unknowns


def polish(f: Callable[[F64], F64], x0: F64, unknowns: NDArray[np.int64], typical: F64, rho: float = RHO) -> F64:
    """Solve f(x)[unknowns] = 0 over x[unknowns], starting from x0 (other entries held).

    Variables are scaled by max(|x0|, typical), typical > 0 a magnitude of each state (e.g. from the
    ratings) for states that happen to be near zero, so that watts and radians weigh alike; the residual
    of each state is scaled the same way (units 1/s). The solution is accepted when every scaled
    residual r_i is at most rho·Σ_j |J_ij|, J the scaled Jacobian at the solution (forward differences):
    the residual that an error of rho relative in the unknowns can leave in that equation. The bound
    scales with each equation's own terms, so it holds alike for a fast coupling current (Σ|J_ij| ~ 1e5 /s)
    and a slow angle (~1 /s) and for any number of IIDGs; rho = 1e-12 sits between the solver's step
    tolerance (1e-13) and the start-up drift the plant promises (1e-9 relative in 1 s).
    Raises RunError (exit 3) when no equilibrium is found near x0, e.g. when the operating point is beyond
    what the IIDGs can carry.
    """
    if not np.all(np.isfinite(x0)):
        raise RunError("plant", "no steady operating point found: the state diverged while settling (the island is "
                           "unstable at these set points); check that the droop gains are sane")
    scale = np.maximum(np.abs(x0[unknowns]), typical[unknowns])
    base = x0.copy()

    def resid(z: F64) -> F64:
        x = base.copy()
        x[unknowns] = z * scale
        out: F64 = f(x)[unknowns] / scale
        return out

    # diag = 1: the variables are scaled here; MINPACK's own scaling by the Jacobian's column norms stalled
    # it on states that were already nearly settled
    sol = root(resid, x0[unknowns] / scale, method="hybr", options={"xtol": 1e-13, "diag": np.ones(unknowns.size)})
    x = base.copy()
    x[unknowns] = sol.x * scale
    if unknowns.size == 0:
        return x
    r = resid(sol.x)
    bound = rho * _row_sums(resid, sol.x, r)
    if not np.all(np.abs(r) <= bound):
        worst = float(np.max(np.abs(r) / np.maximum(bound, np.finfo(np.float64).tiny)))
        why = " ".join(sol.message.split())
        raise RunError("plant",
            f"no steady operating point found: the residual is {worst:.3g} times the accepted one (relative error "
            f"{rho:g} in the state) after {sol.nfev} evaluations ({why}); check that the IIDGs can "
            "carry the loads and that the droop gains are sane"
        )
    return x


def _row_sums(resid: Callable[[F64], F64], z: F64, r: F64) -> F64:
    """Σ_j |∂r_i/∂z_j| at z, by forward differences."""
    out = np.zeros_like(r)
    for k in range(z.size):
        zk = z.copy()
        zk[k] += _FD_STEP
        out += np.abs(resid(zk) - r)
    out /= _FD_STEP
    return out
