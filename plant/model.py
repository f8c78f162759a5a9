"""The IIDG average model (paper eqs. 1–14; Pogaku, Prodanovic, Green 2007) as compiled kernels.

Each IIDG i is modeled in its own dq frame rotating at its droop frequency ω_i = ω_n − m_p·P_i; the
common frame rotates at the frequency of a reference IIDG (the first live one), so δ_ref ≡ 0. Per IIDG
13 states (SI; dq power-invariant, |v| = line-to-line RMS volts, S = v·conj(i)):

    δ     frame angle vs the common frame            rad     δ̇ = ω_i − ω_ref
    P, Q  low-pass filtered powers                    W, var  Ṗ = ω_c(p̃ − P), Q̇ = ω_c(q̃ − Q)
    φ_dq  voltage-loop integrators                    V·s     φ̇ = v_o* − v_o
    γ_dq  current-loop integrators ('pi' loop only)   A·s     γ̇ = i_l* − i_l
    i_ldq LC filter inductor current ('pi' only)      A       L_f di_l/dt = v_i − v_o − (r_f + jωL_f) i_l
    v_odq filter capacitor (terminal) voltage         V       C_f dv_o/dt = i_l − i_o − jωC_f v_o
    i_odq current through the coupling impedance      A       L_c di_o/dt = v_o − v_b − (r_c + jωL_c) i_o

with p̃ = v_od i_od + v_oq i_oq, q̃ = v_oq i_od − v_od i_oq (the paper's eq. 2), droop V_od* = V_n − n_q Q,
V_oq* = 0, the voltage PI loop with feed-forward F (eqs. 11–12), and with the ideal current loop (the
paper's assumption, eqs. 9–10) i_l = i_l* so γ and i_l are unused. v_b is the grid-bus voltage referred
to the IIDG side, from the quasi-static network: v_b,i = e^{−jδ_i} Σ_j zs_ij e^{jδ_j} i_o,j.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba
import numpy as np
from numpy.typing import NDArray

from voltswarm.plant.case import Iidg

F64 = NDArray[np.float64]
FuncT = TypeVar("FuncT", bound=Callable[..., Any])
njit = cast(Callable[[FuncT], FuncT], numba.njit(cache=True, fastmath=False, nogil=True))

NS = 13
DELTA, P, Q, PHID, PHIQ, GAMD, GAMQ, ILD, ILQ, VOD, VOQ, IOD, IOQ = range(NS)
STATE_NAMES = ("delta", "p", "q", "phid", "phiq", "gamd", "gamq", "ild", "ilq", "vod", "voq", "iod", "ioq")

# parameter columns
WN, MP, NQ, WC, KPV, KIV, KPC, KIC, FF, LF, RF, CF, LC, RC, IDEAL = range(15)
NPAR = 15

# measurement columns (per IIDG), see Measurements
M_P, M_Q, M_QDOT, M_PINST, M_QINST, M_VOD, M_VOQ, M_IOD, M_IOQ, M_W, M_VT, M_VBD, M_VBQ = range(13)
NMEAS = 13


def param_matrix(iidgs: tuple[Iidg, ...], w0: float) -> F64:
    """Parameter rows of the kernels; L_c = x_c/ω0 (the coupling reactance is given at f_hz)."""
    out = np.zeros((len(iidgs), NPAR))
    for k, g in enumerate(iidgs):
        out[k] = (g.wn_rad_s, g.mp_rad_s_per_w, g.nq_v_per_var, g.wc_rad_s, g.kpv, g.kiv, g.kpc, g.kic, g.ff,
                  g.lf_h, g.rf_ohm, g.cf_f, g.xc_ohm / w0, g.rc_ohm, 1.0 if g.current_loop == "ideal" else 0.0)
    return out


@njit
def _injections(x: F64, alive: NDArray[np.bool_], work: F64) -> tuple[F64, F64, F64, F64]:
    """cos δ, sin δ and the common-frame output currents (re, im) of every IIDG, in slices of work."""
    n = work.shape[0] // 4
    c = work[0:n]
    s = work[n:2 * n]
    icr = work[2 * n:3 * n]
    ici = work[3 * n:4 * n]
    for j in range(n):
        b = j * NS
        c[j] = np.cos(x[b + DELTA])
        s[j] = np.sin(x[b + DELTA])
        if alive[j]:
            icr[j] = x[b + IOD] * c[j] - x[b + IOQ] * s[j]
            ici[j] = x[b + IOD] * s[j] + x[b + IOQ] * c[j]
        else:
            icr[j] = 0.0
            ici[j] = 0.0
    return c, s, icr, ici


@njit
def _row(zr: F64, zi: F64, k: int, icr: F64, ici: F64) -> tuple[float, float]:
    """Row k of the complex product (zr + j·zi)·(icr + j·ici): (re, im)."""
    vr = 0.0
    vi = 0.0
    for j in range(icr.shape[0]):
        vr += zr[k, j] * icr[j] - zi[k, j] * ici[j]
        vi += zr[k, j] * ici[j] + zi[k, j] * icr[j]
    return vr, vi


@njit
def rhs(x: F64, dx: F64, par: F64, u: F64, zr: F64, zi: F64, alive: NDArray[np.bool_], ref: int,
        work: F64) -> None:
    """dx = f(x, u). u[i] = (V_n, ω_n) set points of IIDG i (V, rad/s); zr + j·zi = zs (Ω)."""
    n = par.shape[0]
    c, s, icr, ici = _injections(x, alive, work[:4 * n])
    wref = u[ref, 1] - par[ref, MP] * x[ref * NS + P]
    for i in range(n):
        b = i * NS
        if not alive[i]:
            for k in range(NS):
                dx[b + k] = 0.0
            continue
        vr, vi = _row(zr, zi, i, icr, ici)
        vbd = vr * c[i] + vi * s[i]
        vbq = -vr * s[i] + vi * c[i]
        vod = x[b + VOD]
        voq = x[b + VOQ]
        iod = x[b + IOD]
        ioq = x[b + IOQ]
        w = u[i, 1] - par[i, MP] * x[b + P]
        wn = par[i, WN]
        pt = vod * iod + voq * ioq
        qt = voq * iod - vod * ioq
        dx[b + DELTA] = w - wref
        dx[b + P] = par[i, WC] * (pt - x[b + P])
        dx[b + Q] = par[i, WC] * (qt - x[b + Q])
        ed = u[i, 0] - par[i, NQ] * x[b + Q] - vod
        eq = -voq
        dx[b + PHID] = ed
        dx[b + PHIQ] = eq
        cf = par[i, CF]
        ild_ref = par[i, FF] * iod - wn * cf * voq + par[i, KPV] * ed + par[i, KIV] * x[b + PHID]
        ilq_ref = par[i, FF] * ioq + wn * cf * vod + par[i, KPV] * eq + par[i, KIV] * x[b + PHIQ]
        if par[i, IDEAL] > 0.5:
            ild = ild_ref
            ilq = ilq_ref
            dx[b + GAMD] = 0.0
            dx[b + GAMQ] = 0.0
            dx[b + ILD] = 0.0
            dx[b + ILQ] = 0.0
        else:
            ild = x[b + ILD]
            ilq = x[b + ILQ]
            lf = par[i, LF]
            dx[b + GAMD] = ild_ref - ild
            dx[b + GAMQ] = ilq_ref - ilq
            vid = -wn * lf * ilq + par[i, KPC] * (ild_ref - ild) + par[i, KIC] * x[b + GAMD]
            viq = wn * lf * ild + par[i, KPC] * (ilq_ref - ilq) + par[i, KIC] * x[b + GAMQ]
            dx[b + ILD] = (vid - vod - par[i, RF] * ild) / lf + w * ilq
            dx[b + ILQ] = (viq - voq - par[i, RF] * ilq) / lf - w * ild
        dx[b + VOD] = w * voq + (ild - iod) / cf
        dx[b + VOQ] = -w * vod + (ilq - ioq) / cf
        lc = par[i, LC]
        dx[b + IOD] = (vod - vbd - par[i, RC] * iod) / lc + w * ioq
        dx[b + IOQ] = (voq - vbq - par[i, RC] * ioq) / lc - w * iod


@njit
def rk4(x: F64, par: F64, u: F64, zr: F64, zi: F64, alive: NDArray[np.bool_], ref: int, h: float,
        nsteps: int, scratch: F64) -> None:
    """Advance x in place by nsteps classical Runge–Kutta steps of h seconds, inputs held."""
    m = x.shape[0]
    k1 = scratch[0:m]
    k2 = scratch[m:2 * m]
    k3 = scratch[2 * m:3 * m]
    k4 = scratch[3 * m:4 * m]
    xt = scratch[4 * m:5 * m]
    work = scratch[5 * m:]
    for _ in range(nsteps):
        rhs(x, k1, par, u, zr, zi, alive, ref, work)
        for k in range(m):
            xt[k] = x[k] + 0.5 * h * k1[k]
        rhs(xt, k2, par, u, zr, zi, alive, ref, work)
        for k in range(m):
            xt[k] = x[k] + 0.5 * h * k2[k]
        rhs(xt, k3, par, u, zr, zi, alive, ref, work)
        for k in range(m):
            xt[k] = x[k] + h * k3[k]
        rhs(xt, k4, par, u, zr, zi, alive, ref, work)
        for k in range(m):
            x[k] += h / 6.0 * (k1[k] + 2.0 * k2[k] + 2.0 * k3[k] + k4[k])


@njit
def measure(x: F64, par: F64, u: F64, zr: F64, zi: F64, zmr: F64, zmi: F64, alive: NDArray[np.bool_],
            ref: int, out: F64, vbus: F64, work: F64, pilot: int) -> float:
    """Local measurements of every IIDG (rows, M_* columns) and bus voltages (pu, common frame, re/im); returns the
    voltage magnitude of bus `pilot` (pu; numba's hypot is libm's, as numpy's: the same bits)."""
    n = par.shape[0]
    c, s, icr, ici = _injections(x, alive, work[:4 * n])
    for i in range(n):
        b = i * NS
        vr, vi = _row(zr, zi, i, icr, ici)
        vod = x[b + VOD]
        voq = x[b + VOQ]
        iod = x[b + IOD] if alive[i] else 0.0
        ioq = x[b + IOQ] if alive[i] else 0.0
        qt = voq * iod - vod * ioq
        out[i, M_P] = x[b + P]
        out[i, M_Q] = x[b + Q]
        out[i, M_QDOT] = par[i, WC] * (qt - x[b + Q]) if alive[i] else 0.0
        out[i, M_PINST] = vod * iod + voq * ioq
        out[i, M_QINST] = qt
        out[i, M_VOD] = vod
        out[i, M_VOQ] = voq
        out[i, M_IOD] = iod
        out[i, M_IOQ] = ioq
        out[i, M_W] = u[i, 1] - par[i, MP] * x[b + P] if alive[i] else 0.0
        out[i, M_VT] = np.sqrt(vod * vod + voq * voq)
        out[i, M_VBD] = vr * c[i] + vi * s[i]
        out[i, M_VBQ] = -vr * s[i] + vi * c[i]
    for k in range(zmr.shape[0]):
        vbus[k, 0], vbus[k, 1] = _row(zmr, zmi, k, icr, ici)
    return float(np.hypot(vbus[pilot, 0], vbus[pilot, 1]))


@njit
def advance(x: F64, par: F64, u: F64, zr: F64, zi: F64, zmr: F64, zmi: F64, alive: NDArray[np.bool_], ref: int,
            h: float, nsteps: int, scratch: F64, out: F64, vbus: F64, pilot: int) -> float:
    """rk4 then measure in one call (one dispatch per control period); the pilot bus's voltage magnitude (pu)."""
    rk4(x, par, u, zr, zi, alive, ref, h, nsteps, scratch)
    return measure(x, par, u, zr, zi, zmr, zmi, alive, ref, out, vbus, scratch[5 * x.shape[0]:], pilot)
