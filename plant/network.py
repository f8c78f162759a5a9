"""The quasi-static phasor network: nodal admittance, energized islands and its reduction to the IIDGs.

Lines are π models, transformers series impedances at nominal ratio, loads constant impedances, all
evaluated at the nominal frequency (see docs/plant.md for why this is valid on the secondary-control
time scale). Per-unit on the case's power base and each bus's vn_kv.

Conventions: dq quantities are power-invariant, so |v_dq| is the line-to-line RMS voltage and
S = v·conj(i) is the three-phase complex power; then the per-phase nodal equations hold unchanged for
dq vectors: v = Z·i with Z in ohms.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from voltswarm.plant.case import Case

Complex = NDArray[np.complex128]
Bool = NDArray[np.bool_]


@dataclass(frozen=True)
class Reduced:
    """The network seen from the IIDGs for one switching state.

    zs[i, j]: Ω, LV-referred transfer impedance, v_b,i = Σ_j zs[i, j]·i_o,j (common frame, IIDG-side
    quantities). zmon[b, j]: per unit per ampere, V_pu,b = Σ_j zmon[b, j]·i_o,j. energized[b]: bus b
    belongs to an island with a live IIDG (dead buses have zero voltage).
    """

    zs: Complex
    zmon: Complex
    energized: Bool


class Network:
    """Switchable network of a case: lines and loads can change, IIDGs can trip."""

    def __init__(self, case: Case) -> None:
        self.case = case
        nb = len(case.buses)
        self.n_bus = nb
        self.s_base_va = case.s_base_mva * 1e6
        self.vn_kv = np.array([b.vn_kv for b in case.buses])
        self.iidg_bus = np.array([case.bus_index(g.bus) for g in case.iidgs], dtype=np.int64)
        self.iidg_vn = np.array([g.vn_v for g in case.iidgs])
        w0 = case.w0
        s_base = case.s_base_mva
        # branch data: (from, to, series admittance pu, shunt admittance per end pu)
        br_f, br_t, br_y, br_sh = [], [], [], []
        for ln in case.lines:
            f, t = case.bus_index(ln.from_bus), case.bus_index(ln.to_bus)
            zb = self.vn_kv[f] ** 2 / s_base
            z = (ln.r_ohm_per_km + 1j * ln.x_ohm_per_km) * ln.length_km / ln.parallel / zb
            ysh = (ln.g_us_per_km * 1e-6 + 1j * w0 * ln.c_nf_per_km * 1e-9) * ln.length_km * ln.parallel * zb
            br_f.append(f)
            br_t.append(t)
            br_y.append(1.0 / z)
            br_sh.append(ysh / 2.0)
        for tr in case.transformers:
            f, t = case.bus_index(tr.hv_bus), case.bus_index(tr.lv_bus)
            zk = tr.vk_percent / 100.0 * s_base / tr.sn_mva
            rk = tr.vkr_percent / 100.0 * s_base / tr.sn_mva
            br_f.append(f)
            br_t.append(t)
            br_y.append(1.0 / complex(rk, np.sqrt(zk**2 - rk**2)))
            br_sh.append(0.0)
        self.br_from = np.array(br_f, dtype=np.int64)
        self.br_to = np.array(br_t, dtype=np.int64)
        self.br_y = np.array(br_y, dtype=np.complex128)
        self.br_sh = np.array(br_sh, dtype=np.complex128)
        self.br_on0: Bool = np.array([on for *_, on in case.branches()], dtype=np.bool_)
        y_load = np.zeros(nb, dtype=np.complex128)
        for ld in case.loads:
            if ld.in_service:
                y_load[case.bus_index(ld.bus)] += complex(ld.p_mw, -ld.q_mvar) / s_base
        self.y_load0 = y_load

    def admittance(self, br_on: Bool, y_load: Complex) -> Complex:
        """Nodal admittance matrix (pu) for a switching state."""
        y = np.diag(y_load.astype(np.complex128))
        for f, t, ys, sh, on in zip(self.br_from, self.br_to, self.br_y, self.br_sh, br_on, strict=True):
            if on:
                y[f, f] += ys + sh
                y[t, t] += ys + sh
                y[f, t] -= ys
                y[t, f] -= ys
        return y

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

    def reduce(self, br_on: Bool, y_load: Complex, alive: Bool) -> Reduced:
        """Reduce the network to the IIDG injection points (Kron reduction by dense inversion)."""
        live = self.energized(br_on, alive)
        idx = np.flatnonzero(live)
        y = self.admittance(br_on, y_load)[np.ix_(idx, idx)]
        cond = np.linalg.cond(y) if idx.size else 1.0
        if not np.isfinite(cond) or cond > 1e14:
            raise ValueError(
                f"case {self.case.name!r}: an energized island has no load or shunt, so the quasi-static "
                "network is singular; add a load to that island"
            )
        z = np.zeros((self.n_bus, self.n_bus), dtype=np.complex128)
        z[np.ix_(idx, idx)] = np.linalg.inv(y)
        gb = self.iidg_bus
        on = alive.astype(float)
        scale_j = self.iidg_vn * on / self.s_base_va
        zmon = z[:, gb] * scale_j[None, :]
        zs = z[np.ix_(gb, gb)] * (self.iidg_vn * on)[:, None] * scale_j[None, :]
        return Reduced(zs=zs, zmon=zmon, energized=live)
