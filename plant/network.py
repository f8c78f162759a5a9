"""The quasi-static phasor network: energized islands, nodal admittance and its reduction to the IIDGs at a frequency.

Lines are π models, transformers series impedances at nominal ratio, loads constant series impedances;
every reactance and susceptance is evaluated at the frequency ω the network phasors rotate with (the
common frame): inductive reactances and shunt susceptances ωC scale with ω, capacitive load reactances
with 1/ω, resistances do not change (see docs/concepts/plant.md). Per-unit on the case's power base and each
bus's vn_kv.

Conventions: dq quantities are power-invariant, so |v_dq| is the line-to-line RMS voltage and
S = v·conj(i) is the three-phase complex power; then the per-phase nodal equations hold unchanged for
dq vectors: v = Z·i with Z in ohms.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from voltswarm.plant.case import Case
from voltswarm.plant.model import njit
from voltswarm.timebase import VA_PER_MVA

Complex = NDArray[np.complex128]
F64 = NDArray[np.float64]
I64 = NDArray[np.int64]
Bool = NDArray[np.bool_]


@dataclass(frozen=True)
class Loads:
    """Constant-impedance loads: bus index, series impedance r + jx at f_hz (pu), +1 on or −1 a disconnection.

    A disconnection is an element of opposite sign, so it removes exactly what an equal connection added.
    """

    bus: NDArray[np.int64]
    r: F64
    x: F64
    sign: F64

    @staticmethod
    def empty() -> Loads:
        return Loads(np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0), np.zeros(0))

    def with_load(self, bus: int, p_pu: float, q_pu: float, on: bool = True) -> Loads:
        """Add (on) or remove a load drawing p_pu + j·q_pu at 1 pu voltage and f_hz (q > 0 inductive)."""
        if p_pu == 0 and q_pu == 0:
            return self
        z = 1.0 / complex(p_pu, -q_pu)
        return Loads(np.append(self.bus, bus), np.append(self.r, z.real), np.append(self.x, z.imag),
                     np.append(self.sign, 1.0 if on else -1.0))


@dataclass(frozen=True)
class Reduced:
    """The network seen from the IIDGs for one switching state at one frequency, as the kernels take it.

    zs = zr + j·zi [i, j]: Ω, LV-referred transfer impedance, v_b,i = Σ_j zs[i, j]·i_o,j (common frame,
    IIDG-side quantities). zmon = zmr + j·zmi [b, j]: per unit per ampere, V_pu,b = Σ_j zmon[b, j]·i_o,j
    (zero rows for dead buses, zero columns for tripped IIDGs).
    """

    zr: F64
    zi: F64
    zmr: F64
    zmi: F64


class Network:
    """Switchable network of a case: lines and loads can change, IIDGs can trip. Branch data are kept in
    per unit at f_hz (series r, x; shunt g, b = ω0·C at each end) and scaled to the frequency in `Reduction`."""

    def __init__(self, case: Case) -> None:
        self.case = case
        nb = len(case.buses)
        self.n_bus = nb
        self.w0 = case.w0
        self.s_base_va = case.s_base_mva * VA_PER_MVA
        self.iidg_bus = np.array([case.bus_index(g.bus) for g in case.iidgs], dtype=np.int64)
        self.iidg_vn = np.array([g.vn_v for g in case.iidgs])
        rows = _branch_rows(case)
        self.br_from = np.array([row[0] for row in rows], dtype=np.int64)
        self.br_to = np.array([row[1] for row in rows], dtype=np.int64)
        self.br_r, self.br_x, self.br_g, self.br_b = (np.array([row[k] for row in rows], dtype=np.float64)
                                                      for k in range(2, 6))
        self.br_on0: Bool = np.array([on for *_, on in case.branches()], dtype=np.bool_)
        loads = Loads.empty()
        for ld in case.loads:
            if ld.in_service:
                loads = loads.with_load(case.bus_index(ld.bus), ld.p_mw / case.s_base_mva, ld.q_mvar / case.s_base_mva)
        self.loads0 = loads

    def energized(self, br_on: Bool, alive: Bool) -> Bool:
        """Buses connected (through in-service branches) to a live IIDG."""
        adj: list[list[int]] = [[] for _ in range(self.n_bus)]
        for f, t, on in zip(self.br_from, self.br_to, br_on, strict=True):
            if on:
                adj[f].append(int(t))
                adj[t].append(int(f))
        out = np.zeros(self.n_bus, dtype=bool)
        stack = [int(b) for b, a in zip(self.iidg_bus, alive, strict=True) if a]
        while stack:
            b = stack.pop()
            if not out[b]:
                out[b] = True
                stack.extend(adj[b])
        return out


def _branch_rows(case: Case) -> list[tuple[int, int, float, float, float, float]]:
    """(from, to, r, x, g, b) of every line, then every transformer: pu at f_hz, shunt g + jb at each end."""
    s_base = case.s_base_mva
    rows = []
    for ln in case.lines:
        f, t = case.bus_index(ln.from_bus), case.bus_index(ln.to_bus)
        zb = case.buses[f].vn_kv ** 2 / s_base
        series = ln.length_km / ln.parallel / zb
        shunt = ln.length_km * ln.parallel * zb / 2.0
        rows.append((f, t, ln.r_ohm_per_km * series, ln.x_ohm_per_km * series, ln.g_us_per_km * 1e-6 * shunt,
                     case.w0 * ln.c_nf_per_km * 1e-9 * shunt))
    for tr in case.transformers:
        zk = tr.vk_percent / 100.0 * s_base / tr.sn_mva
        rk = tr.vkr_percent / 100.0 * s_base / tr.sn_mva
        rows.append((case.bus_index(tr.hv_bus), case.bus_index(tr.lv_bus), rk, float(np.sqrt(zk**2 - rk**2)), 0.0, 0.0))
    return rows


class Reduction:
    """Kron reduction of one switching state to the IIDG injection points, re-evaluated cheaply at any ω.

    The frequency-independent parts (the in-service branches and loads over the energized buses, the IIDG
    columns) are gathered once; `at(w)` builds Y(ω) from them and solves it for the IIDG columns in one
    compiled call (its cost: docs/concepts/plant.md, Following the frequency).
    """

    def __init__(self, net: Network, br_on: Bool, loads: Loads, alive: Bool, w: float) -> None:
        self.energized = net.energized(br_on, alive)
        self.w0 = net.w0
        self.idx = np.flatnonzero(self.energized)
        pos = np.full(net.n_bus, -1, dtype=np.int64)
        pos[self.idx] = np.arange(self.idx.size)
        on = np.flatnonzero(br_on)
        self.br_ends = np.ascontiguousarray(np.c_[pos[net.br_from[on]], pos[net.br_to[on]]])
        self.br_rxgb = np.ascontiguousarray(np.c_[net.br_r[on], net.br_x[on], net.br_g[on], net.br_b[on]])
        keep = self.energized[loads.bus]
        self.load_bus = np.ascontiguousarray(pos[loads.bus[keep]])
        self.load_rxs = np.ascontiguousarray(np.c_[loads.r[keep], loads.x[keep], loads.sign[keep]])
        self.live = np.flatnonzero(alive)
        self.col = np.ascontiguousarray(pos[net.iidg_bus[self.live]])
        self.vn = np.ascontiguousarray(net.iidg_vn[self.live])
        self.s_base_va = net.s_base_va
        self.shape = (net.n_bus, alive.size)
        cond = np.linalg.cond(self.admittance(w)) if self.idx.size else 1.0
        if not np.isfinite(cond) or cond > 1e14:
            raise ValueError(
                f"case {net.case.name!r}: an energized island has no load or shunt, so the quasi-static "
                "network is singular; add a load to that island"
            )

    def admittance(self, w: float) -> Complex:
        """Nodal admittance matrix (pu) over the energized buses at ω = w rad/s."""
        return _admittance(w / self.w0, self.br_ends, self.br_rxgb, self.load_bus, self.load_rxs, self.idx.size)

    def at(self, w: float) -> Reduced:
        """The reduced network at ω = w rad/s."""
        zr, zi, zmr, zmi = _reduce(w / self.w0, self.br_ends, self.br_rxgb, self.load_bus, self.load_rxs, self.idx,
                                   self.col, self.live, self.vn, self.s_base_va, self.shape[0], self.shape[1])
        return Reduced(zr=zr, zi=zi, zmr=zmr, zmi=zmi)


@njit
def _admittance(ratio: float, ends: I64, rxgb: F64, load_bus: I64, load_rxs: F64, m: int) -> Complex:
    """Y (pu) at ω = ratio·ω0: π-model branches (r + jx·ratio, shunt g + jb·ratio at each end) and series
    r + jx loads (x·ratio if inductive, x/ratio if capacitive), with sign ±1 for connections/disconnections."""
    y = np.zeros((m, m), dtype=np.complex128)
    for k in range(ends.shape[0]):
        f, t = ends[k, 0], ends[k, 1]
        ys = 1.0 / complex(rxgb[k, 0], rxgb[k, 1] * ratio)
        sh = complex(rxgb[k, 2], rxgb[k, 3] * ratio)
        y[f, f] += ys + sh
        y[t, t] += ys + sh
        y[f, t] -= ys
        y[t, f] -= ys
    for k in range(load_bus.shape[0]):
        x = load_rxs[k, 1] * ratio if load_rxs[k, 1] > 0 else load_rxs[k, 1] / ratio
        y[load_bus[k], load_bus[k]] += load_rxs[k, 2] / complex(load_rxs[k, 0], x)
    return y


@njit
def _reduce(ratio: float, ends: I64, rxgb: F64, load_bus: I64, load_rxs: F64, idx: I64, col: I64, live: I64,
            vn: F64, s_base_va: float, n_bus: int, n: int) -> tuple[F64, F64, F64, F64]:
    """zs (Ω) and zmon (pu/A) as (re, im) pairs: the columns of Y⁻¹ at the live IIDGs' buses, scaled."""
    m = idx.shape[0]
    e = np.zeros((m, col.shape[0]), dtype=np.complex128)
    for a in range(col.shape[0]):
        e[col[a], a] = 1.0
    z = np.linalg.solve(_admittance(ratio, ends, rxgb, load_bus, load_rxs, m), e)
    zr, zi = np.zeros((n, n)), np.zeros((n, n))
    zmr, zmi = np.zeros((n_bus, n)), np.zeros((n_bus, n))
    for a in range(live.shape[0]):
        j = live[a]
        s = vn[a] / s_base_va
        for b in range(m):
            zmr[idx[b], j] = z[b, a].real * s
            zmi[idx[b], j] = z[b, a].imag * s
        for c in range(live.shape[0]):
            zr[live[c], j] = z[col[c], a].real * s * vn[c]
            zi[live[c], j] = z[col[c], a].imag * s * vn[c]
    return zr, zi, zmr, zmi
