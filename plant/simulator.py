"""The persistent plant integrator: holds set points over a control period, returns local measurements.

    plant = Plant(load_case("cigre-mv"), events=[LoadStep(0.5, "Bus 4", 5.0, 0.8)])
    m = plant.advance(1e-3, v_n=...)      # V_n set points held for 1 ms, volts (LL RMS)
    m.q_var, m.q_dot, m.v_pilot_pu, ...

The plant starts at its steady operating point (a settle followed by a Newton polish of the state
equations), so a run has no artificial start-up transient. The network is evaluated at the frequency of
the common frame and re-reduced when that has moved by more than W_TOL (checked once per `advance`).
Integration is classical RK4 with a fixed step chosen from the spectral radius of the state Jacobian
(re-chosen after every grid event) and sub-divided so that control periods and event times fall on
step boundaries. Deterministic: the same
inputs give the same trajectory bit for bit. Simulated time only; real-time pacing lives elsewhere.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from voltswarm.errors import RunError
from voltswarm.plant import model as mdl
from voltswarm.plant.case import Case
from voltswarm.plant.events import GridEvent, IidgTrip, LineSwitch, LoadStep
from voltswarm.plant.network import Network, Reduction
from voltswarm.plant.steady import polish
from voltswarm.timebase import VA_PER_MVA

F64 = NDArray[np.float64]
_EPS_T = 1e-9
_SETTLE_CHUNK = 1e-2  # s, the period at which `settle` re-reduces the network at the frequency
W_TOL = 1e-3
"""rad/s: the network is re-reduced when the frame frequency has moved further than this from the
frequency of its last reduction (checked once per `advance`); see docs/concepts/plant.md."""


@dataclass(frozen=True)
class Measurements:
    """What the plant reports after a step. Per-IIDG arrays are indexed like case.iidgs.

    All IIDG quantities are local to the IIDG (its own dq frame): powers in W/var, voltages in V
    (LL RMS), currents in A (power-invariant dq), ω in rad/s. Bus voltages in per unit of vn_kv.
    """

    t: float
    iidg: F64
    v_bus_reim: F64
    alive: NDArray[np.bool_]
    pilot: int  # the pilot bus (index of v_bus_reim)
    v_pilot_pu: float  # its voltage magnitude, pu

    p_w = property(lambda self: self.iidg[:, mdl.M_P], doc="filtered active power P, W")
    q_var = property(lambda self: self.iidg[:, mdl.M_Q], doc="filtered reactive power Q, var")
    q_dot = property(lambda self: self.iidg[:, mdl.M_QDOT], doc="dQ/dt of the filtered Q, var/s")
    p_inst = property(lambda self: self.iidg[:, mdl.M_PINST], doc="instantaneous p̃, W")
    q_inst = property(lambda self: self.iidg[:, mdl.M_QINST], doc="instantaneous q̃, var")
    v_od = property(lambda self: self.iidg[:, mdl.M_VOD], doc="terminal voltage, d axis, V")
    v_oq = property(lambda self: self.iidg[:, mdl.M_VOQ], doc="terminal voltage, q axis, V")
    i_od = property(lambda self: self.iidg[:, mdl.M_IOD], doc="output current, d axis, A")
    i_oq = property(lambda self: self.iidg[:, mdl.M_IOQ], doc="output current, q axis, A")
    omega = property(lambda self: self.iidg[:, mdl.M_W], doc="droop frequency ω, rad/s")
    v_term = property(lambda self: self.iidg[:, mdl.M_VT], doc="terminal voltage magnitude, V")

    @property
    def v_bus(self) -> NDArray[np.complex128]:
        """Bus voltages, per unit, common frame."""
        out: NDArray[np.complex128] = self.v_bus_reim[:, 0] + 1j * self.v_bus_reim[:, 1]
        return out

    @property
    def v_bus_pu(self) -> F64:
        return np.abs(self.v_bus)

    @property
    def v_bus_deg(self) -> F64:
        return np.degrees(np.angle(self.v_bus))


class Plant:
    """A case's islanded microgrid, integrated persistently. See the module docstring."""

    def __init__(self, case: Case, events: Iterable[GridEvent] = (), *, h_max: float | None = None,
                 safety: float = 1.5) -> None:
        self.case = case
        self.net = Network(case)
        self.n = len(case.iidgs)
        self.par = mdl.param_matrix(case.iidgs, case.w0)
        self.u = np.array([[g.vn_set_v, g.wn_rad_s] for g in case.iidgs], dtype=np.float64)
        self.alive = np.ones(self.n, dtype=np.bool_)
        self.br_on = self.net.br_on0.copy()
        self.loads = self.net.loads0
        self.pilot = case.bus_index(case.pilot_bus)
        self.events = sorted(events, key=lambda e: e.t)
        self._validate_events(self.events)
        self._next = 0
        self._h_user = h_max
        self._safety = safety
        self.t = 0.0
        m = self.n * mdl.NS
        self.x = np.zeros(m)
        self._scratch = np.zeros(5 * m + 4 * self.n)
        self._work = np.zeros(4 * self.n)
        self._meas = np.zeros((self.n, mdl.NMEAS))
        self._vbus = np.zeros((self.net.n_bus, 2))
        self._nsub: dict[int, int] = {}
        self._rebuild()
        self._initial_guess()
        self.settle()
        self._choose_step()
        while self._next < len(self.events) and self.events[self._next].t <= _EPS_T:
            self.apply(self.events[self._next])
            self._next += 1

    # -- set-up ---------------------------------------------------------------------------------
    def _validate_events(self, events: Sequence[GridEvent]) -> None:
        names = {name for name, *_ in self.case.branches()}
        for ev in events:
            if ev.t < 0 or not math.isfinite(ev.t):
                raise ValueError(f"event {ev!r}: time must be finite and ≥ 0 s")
            if isinstance(ev, LoadStep):
                self.case.bus_index(ev.bus)
                if not (0 < ev.pf <= 1) or ev.s_mva < 0:
                    raise ValueError(f"event {ev!r}: need s_mva ≥ 0 and 0 < pf ≤ 1")
            elif isinstance(ev, LineSwitch) and ev.line not in names:
                raise KeyError(f"event {ev!r}: case {self.case.name!r} has no line or transformer {ev.line!r}")
            elif isinstance(ev, IidgTrip):
                self.case.iidg_index(ev.iidg)

    def _rebuild(self) -> None:
        """After a switching change: the energized buses, the frame reference, the network at its frequency."""
        live = np.flatnonzero(self.alive)
        if live.size == 0:
            raise RunError("plant", "every IIDG has tripped: the island is dead")
        self.ref = int(live[0])
        w = self.frame_w(self.x)
        self._reduction = Reduction(self.net, self.br_on, self.loads, self.alive, w)
        self.energized = self._reduction.energized
        self._reduce(w)

    def _reduce(self, w: float) -> None:
        """Reduce the network at ω = w rad/s for the kernels."""
        if not w > 0:
            raise RunError("plant", f"the island's frequency fell to {w:.4g} rad/s: the P–ω droop (m_p) of the IIDGs "
                               "is far too steep for the load; check mp_rad_s_per_w")
        red = self._reduction.at(w)
        self.zr, self.zi, self.zmr, self.zmi = red.zr, red.zi, red.zmr, red.zmi
        self.w_net = w

    def _follow_frequency(self, tol: float) -> None:
        """Re-reduce the network if the frame frequency has moved by more than tol (rad/s) since the last reduction."""
        w = self.frame_w(self.x)
        if abs(w - self.w_net) > tol:
            self._reduce(w)

    def frame_w(self, x: F64) -> float:
        """ω of the common frame (the reference IIDG's droop frequency) at state x, rad/s."""
        return float(self.u[self.ref, 1] - self.par[self.ref, mdl.MP] * x[self.ref * mdl.NS + mdl.P])

    def _initial_guess(self) -> None:
        """Voltage sources V_n behind the coupling impedances, solved on the quasi-static network."""
        w0 = self.case.w0
        zc = np.array([complex(g.rc_ohm, g.xc_ohm) for g in self.case.iidgs])
        zs = self.zr + 1j * self.zi
        i0 = np.linalg.solve(zs + np.diag(zc), self.u[:, 0].astype(np.complex128))
        v0 = self.u[:, 0].astype(np.complex128)
        s0 = v0 * np.conj(i0)
        for i in range(self.n):
            b = i * mdl.NS
            self.x[b + mdl.VOD] = v0[i].real
            self.x[b + mdl.IOD] = i0[i].real
            self.x[b + mdl.IOQ] = i0[i].imag
            self.x[b + mdl.P] = s0[i].real
            self.x[b + mdl.Q] = s0[i].imag
            self.x[b + mdl.ILD] = i0[i].real
            self.x[b + mdl.ILQ] = i0[i].imag + w0 * self.par[i, mdl.CF] * v0[i].real
        self._reduce(self.frame_w(self.x))
        self._choose_step()

    def _unknowns(self) -> NDArray[np.int64]:
        idx = []
        for i in range(self.n):
            if not self.alive[i]:
                continue
            for k in range(mdl.NS):
                if k == mdl.DELTA and i == self.ref:
                    continue
                if self.par[i, mdl.IDEAL] > 0.5 and k in (mdl.GAMD, mdl.GAMQ, mdl.ILD, mdl.ILQ):
                    continue
                idx.append(i * mdl.NS + k)
        return np.array(idx, dtype=np.int64)

    def _typical(self) -> F64:
        """A typical magnitude of every state from the IIDG ratings: 1 rad, S_n, I_n = S_n/V_n, V_n; the
        integrators' I_n/k_iv and V_n/k_ic (what makes their loop output rated), 1 if that gain is 0."""
        out = np.ones(self.n * mdl.NS)
        for i, g in enumerate(self.case.iidgs):
            s_n, v_n = g.sn_mva * VA_PER_MVA, g.vn_v
            i_n = s_n / v_n
            b = i * mdl.NS
            out[b + mdl.P] = out[b + mdl.Q] = s_n
            out[b + mdl.PHID] = out[b + mdl.PHIQ] = i_n / g.kiv if g.kiv > 0 else 1.0
            out[b + mdl.GAMD] = out[b + mdl.GAMQ] = v_n / g.kic if g.kic > 0 else 1.0
            out[b + mdl.ILD] = out[b + mdl.ILQ] = out[b + mdl.IOD] = out[b + mdl.IOQ] = i_n
            out[b + mdl.VOD] = out[b + mdl.VOQ] = v_n
        return out

    def f(self, x: F64) -> F64:
        """State derivative at x with the current set points and network."""
        dx = np.empty_like(x)
        mdl.rhs(x, dx, self.par, self.u, self.zr, self.zi, self.alive, self.ref, self._work)
        return dx

    def f_own_frequency(self, x: F64) -> F64:
        """State derivative at x with the network reduced at x's own frame frequency (for equilibria)."""
        red = self._reduction.at(self.frame_w(x))
        dx = np.empty_like(x)
        mdl.rhs(x, dx, self.par, self.u, red.zr, red.zi, self.alive, self.ref, self._work)
        return dx

    def settle(self, seconds: float = 2.0) -> None:
        """Hold the inputs for `seconds` (the clock does not move), re-reducing the network at the frequency
        every 10 ms so that the settled state is near the equilibrium of the network at its own frequency;
        then polish it to that exact equilibrium (`f_own_frequency`) and reduce the network there."""
        h, n = self._substeps(_SETTLE_CHUNK)
        for _ in range(math.ceil(seconds / _SETTLE_CHUNK)):
            self._follow_frequency(0.0)
            mdl.rk4(self.x, self.par, self.u, self.zr, self.zi, self.alive, self.ref, h, n, self._scratch)
        self.x = polish(self.f_own_frequency, self.x, self._unknowns(), self._typical())
        self._reduce(self.frame_w(self.x))

    def _choose_step(self) -> None:
        if self._h_user is not None:
            self.h = self._h_user
        else:
            rho = float(np.max(np.abs(np.linalg.eigvals(self.jacobian()))))
            self.h = self._safety / rho
        self._nsub.clear()

    def jacobian(self) -> F64:
        """Finite-difference Jacobian of the state equations at the current state, over the live states."""
        idx = self._unknowns()
        x0 = self.x
        f0 = self.f(x0)
        jac = np.empty((idx.size, idx.size))
        for col, k in enumerate(idx):
            dk = 1e-7 * max(1.0, abs(x0[k]))
            x1 = x0.copy()
            x1[k] += dk
            jac[:, col] = (self.f(x1)[idx] - f0[idx]) / dk
        return jac

    # -- running --------------------------------------------------------------------------------
    def set_inputs(self, v_n: F64 | None = None, w_n: F64 | None = None) -> None:
        """Set the V_n (V, LL RMS) and ω_n (rad/s) set points of every IIDG; None keeps the current ones."""
        if v_n is not None:
            self.u[:, 0] = v_n
        if w_n is not None:
            self.u[:, 1] = w_n

    def set_vn(self, iidgs: list[int], v_n: list[float]) -> None:
        """Set the V_n set points (V, LL RMS) of the IIDGs at these indices; the others keep theirs."""
        self.u[iidgs, 0] = v_n

    def advance(self, dt: float, v_n: F64 | None = None, w_n: F64 | None = None) -> Measurements:
        """Hold the set points for dt seconds (events inside dt split the interval) and measure.

        The network is first re-reduced at the frame frequency if that has moved by more than W_TOL.
        """
        self.set_inputs(v_n, w_n)
        self._follow_frequency(W_TOL)
        t_end = self.t + dt
        while self._next < len(self.events) and self.events[self._next].t < t_end - _EPS_T:
            ev = self.events[self._next]
            if ev.t > self.t + _EPS_T:
                self._integrate(ev.t - self.t)
                self.t = ev.t
            self.apply(ev)
            self._next += 1
        span = t_end - self.t
        self.t = t_end
        if self._next < len(self.events) and self.events[self._next].t <= self.t + _EPS_T:
            self._integrate(span)
            while self._next < len(self.events) and self.events[self._next].t <= self.t + _EPS_T:
                self.apply(self.events[self._next])
                self._next += 1
            return self.measure()
        h, n = self._substeps(span)
        vp = mdl.advance(self.x, self.par, self.u, self.zr, self.zi, self.zmr, self.zmi, self.alive, self.ref, h, n,
                         self._scratch, self._meas, self._vbus, self.pilot)
        return Measurements(t=self.t, iidg=self._meas.copy(), v_bus_reim=self._vbus.copy(), alive=self.alive.copy(),
                            pilot=self.pilot, v_pilot_pu=vp)

    def rehearse(self, dt: float) -> None:
        """Run, on a copy, every code path a step of dt (s) can take: a plain step, a step that crosses an event
        and each of the events; the first call of each costs many times a later one (11-15 ms against 2 ms for
        a step with a load step on cigre-mv), which a real-time step must not pay. This plant is not changed."""
        twin = copy.deepcopy(self)
        twin.advance(dt, v_n=twin.u[:, 0].copy())
        for at in (0.5, 1.0):  # an event within the step (integrate, apply, advance) and at its end (apply, measure)
            twin.events, twin._next = [replace(ev, t=twin.t + at * dt) for ev in self.events[:1]], 0
            twin.advance(dt)
        for ev in self.events[1:]:
            twin.apply(ev)

    def _substeps(self, span: float) -> tuple[float, int]:
        """(h, n): n equal RK4 steps covering span, h ≤ the chosen step."""
        key = int(span * 1e12 + 0.5)  # spans equal to 1e-12 s share a count (round() would cost more than the step)
        n = self._nsub.get(key)
        if n is None:
            n = max(1, math.ceil(span / self.h - 1e-9))
            self._nsub[key] = n
        return span / n, n

    def _integrate(self, span: float) -> None:
        if span > _EPS_T:
            h, n = self._substeps(span)
            mdl.rk4(self.x, self.par, self.u, self.zr, self.zi, self.alive, self.ref, h, n, self._scratch)

    def measure(self) -> Measurements:
        """Measurements at the current state, without advancing."""
        vp = mdl.measure(self.x, self.par, self.u, self.zr, self.zi, self.zmr, self.zmi, self.alive, self.ref,
                         self._meas, self._vbus, self._work, self.pilot)
        return Measurements(t=self.t, iidg=self._meas.copy(), v_bus_reim=self._vbus.copy(), alive=self.alive.copy(),
                            pilot=self.pilot, v_pilot_pu=vp)

    def apply(self, ev: GridEvent) -> None:
        """Apply a grid event now (the network is re-reduced at the current frequency and the step re-chosen)."""
        if isinstance(ev, LoadStep):
            p, q = ev.pq()
            on = 1.0 if ev.on else -1.0  # pq() is signed by `on`; the load itself draws on·(p, q)
            s_base = self.case.s_base_mva
            self.loads = self.loads.with_load(self.case.bus_index(ev.bus), on * p / s_base, on * q / s_base, on=ev.on)
        elif isinstance(ev, LineSwitch):
            names = [name for name, *_ in self.case.branches()]
            self.br_on[names.index(ev.line)] = ev.in_service
        elif isinstance(ev, IidgTrip):
            i = self.case.iidg_index(ev.iidg)
            if not self.alive[i]:
                return
            self.alive[i] = False
            b = i * mdl.NS
            self.x[b + 1:b + mdl.NS] = 0.0
            if i == self.ref and self.alive.any():
                new_ref = int(np.flatnonzero(self.alive)[0])
                self.x[mdl.DELTA::mdl.NS] -= self.x[new_ref * mdl.NS + mdl.DELTA]
        self._rebuild()
        self._choose_step()

    # -- convenience ----------------------------------------------------------------------------
    def terminal_voltages(self) -> NDArray[np.complex128]:
        """IIDG terminal voltages v_o in the common frame (V, LL RMS)."""
        d = self.x[mdl.DELTA::mdl.NS]
        v = self.x[mdl.VOD::mdl.NS] + 1j * self.x[mdl.VOQ::mdl.NS]
        out: NDArray[np.complex128] = v * np.exp(1j * d)
        return out
