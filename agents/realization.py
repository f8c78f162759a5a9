"""From the agent's virtual state x1 to the inverter's voltage set point V_n (docs/concepts/controllers.md).

The consensus runs on each agent's reference model (a software double integrator); the inverter is
made to follow it by a local tracker, never by closing the fast consensus loop through the plant:

    Q_ref = Q0 + α·x1                                   (var; x1 in pu, α in var per pu)
    V_n   = V_n0 + (Q_ref − Q0)/k̂_V + (kp·e_Q + I)/k̂_V,  e_Q = Q_ref − Q_meas,  dI/dt = ki·e_Q

Q0 is the inverter's filtered Q at activation (var), V_n0 its set point then (V). k̂_V ≈ dQ/dV_n is a
local sensitivity estimate, 1/(n_q + X_c/V) var/V from the Q–V droop n_q (V/var, m in eq. 13), the
coupling reactance X_c (Ω) and the terminal voltage V (V) measured at activation (held afterwards,
so the feedforward is a fixed linear map). It neglects the grid's own voltage rise, so it
over-estimates dQ/dV_n, which is safe: the feedforward then under-delivers and the PI makes up the
rest (1/n_q alone over-estimates more). kp is dimensionless and ki in s⁻¹: the PI acts in var and
1/k̂_V converts to volts, so the loop gain is (true sensitivity / k̂_V)·(kp + ki/s) through the
inverter's power filter. Defaults kp = 0.2, ki = 20 s⁻¹: crossover ≈ 17 rad/s and about 70° of
phase margin behind a 31 rad/s power filter when k̂_V is right.

V and V_n are the same voltage quantity the droop n_q is written in (whatever the plant uses), Q the
reactive power in the same convention. Only local measurements and parameters enter.

Limits and feedback to the reference model:
- Q_ref is limited to [q_min, q_max] (var) and V_n to [vn_min, vn_max] (V; default ±10 % of v_nom).
- When either binds, the output reports `saturated` (+1 high, −1 low) and `x1_limit`, the x1 the
  inverter can realize right now (the x1 at which the unclamped command equals the limit, with the
  integrator frozen). The caller sets the agent's state to x = [x1_limit, 0] (`apply_limit`): the
  neighbours then see what this agent can actually deliver, and the consensus does not wait for an
  agent that cannot move (a virtual state alone would not see physical saturation).
- Anti-windup: the integrator does not move while V_n is at a limit and e_Q pushes it further.
- hold=True (the agent has lost all its links): V_n keeps its last value and the integrator is
  frozen, i.e. the inverter runs on droop plus its last secondary command (the paper's scenario 4).
  Leaving hold is bumpless: the integrator is reset so that V_n continues from the held value.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

import numpy as np

from .consensus import check_dt, clamp


@dataclass(frozen=True)
class TrackerConfig:
    """Local parameters of one inverter's tracker (units in the field comments)."""

    alpha: float  # var per pu of x1 (ΔQ = α·x1), > 0
    n_q: float  # Q–V droop gain, V/var, ≥ 0
    x_c: float  # coupling reactance to the grid bus, Ω, ≥ 0 (n_q + x_c > 0)
    v_nom: float  # nominal voltage, V (the quantity V_n is in)
    kp: float = 0.2  # PI proportional gain on the Q error, dimensionless (var per var)
    ki: float = 20.0  # PI integral gain, s⁻¹
    vn_min: float | None = None  # V; default 0.9·v_nom
    vn_max: float | None = None  # V; default 1.1·v_nom
    q_min: float = -np.inf  # var, limit of Q_ref
    q_max: float = np.inf  # var
    k_v_hat: float | None = None  # var/V; overrides 1/(n_q + x_c/V) when given

    def __post_init__(self) -> None:
        def bad(key: str, why: str) -> ValueError:
            return ValueError(f"tracker {key} = {getattr(self, key)!r}: {why}")

        for key in ("alpha", "v_nom"):
            if not (np.isfinite(getattr(self, key)) and getattr(self, key) > 0.0):
                raise bad(key, "must be a finite number > 0")
        for key in ("n_q", "x_c", "kp", "ki"):
            if not (np.isfinite(getattr(self, key)) and getattr(self, key) >= 0.0):
                raise bad(key, "must be a finite number ≥ 0")
        if self.k_v_hat is None and self.n_q + self.x_c <= 0.0:
            raise bad("n_q", "n_q and x_c are both 0: no sensitivity estimate; give k_v_hat")
        if self.k_v_hat is not None and not (np.isfinite(self.k_v_hat) and self.k_v_hat > 0.0):
            raise bad("k_v_hat", "must be a finite number > 0")
        lo, hi = self.vn_limits
        if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
            raise bad("vn_min", f"V_n limits need vn_min < vn_max; got [{lo}, {hi}]")
        if not self.q_min < self.q_max:
            raise bad("q_min", f"Q limits need q_min < q_max; got [{self.q_min}, {self.q_max}]")

    @cached_property
    def vn_limits(self) -> tuple[float, float]:
        """(vn_min, vn_max) in V."""
        lo = 0.9 * self.v_nom if self.vn_min is None else self.vn_min
        hi = 1.1 * self.v_nom if self.vn_max is None else self.vn_max
        return float(lo), float(hi)

    def sensitivity(self, v_term: float) -> float:
        """k̂_V in var/V at terminal voltage v_term (V)."""
        if self.k_v_hat is not None:
            return float(self.k_v_hat)
        if not (np.isfinite(v_term) and v_term > 0.0):
            raise ValueError(f"terminal voltage must be a finite number of volts > 0; got {v_term!r}")
        return 1.0 / (self.n_q + self.x_c / float(v_term))

    def activate(self, q_meas: float, v_term: float, vn0: float) -> TrackerState:
        """The tracker at activation: Q0 = q_meas (var), V_n0 = vn0 (V), k̂_V from v_term (V)."""
        return TrackerState(float(q_meas), float(vn0), self.sensitivity(v_term), 0.0, float(vn0))

    def step(
        self, state: TrackerState, x1: float, q_meas: float, dt: float, hold: bool = False
    ) -> tuple[TrackerState, TrackerOutput]:
        """One step of dt (s) from the agent's x1 (pu) and its filtered Q (var) to V_n (V)."""
        dt = check_dt(dt)
        q_ref = state.q0 + self.alpha * float(x1)
        if hold:
            return state._replace(held=True), TrackerOutput(state.vn, q_ref, 0, None)
        k = state.k_v_hat
        integral = state.integral
        if state.held:  # bumpless re-entry: V_n continues from the held value
            integral = k * (state.vn - state.vn0) - (q_ref - state.q0) - self.kp * (q_ref - q_meas)
        sat = 0
        q_lim = clamp(q_ref, self.q_min, self.q_max)
        if q_lim != q_ref:
            sat, q_ref = (1 if q_ref > q_lim else -1), q_lim
        vn = state.vn0 + ((q_ref - state.q0) + self.kp * (q_ref - q_meas) + integral) / k
        lo, hi = self.vn_limits
        if not lo <= vn <= hi:
            sat = 1 if vn > hi else -1
            vn = hi if sat > 0 else lo
            # the Q_ref at which the unclamped command equals the limit (integrator as it is)
            room = k * (vn - state.vn0) - self.kp * (state.q0 - q_meas) - integral
            q_ref = state.q0 + room / (1.0 + self.kp)
        e_q = q_ref - q_meas
        if not ((vn >= hi and e_q > 0.0) or (vn <= lo and e_q < 0.0)):
            integral += dt * self.ki * e_q
        x1_limit = (q_ref - state.q0) / self.alpha if sat else None
        new = TrackerState(state.q0, state.vn0, k, integral, vn, False)
        return new, TrackerOutput(vn, q_ref, sat, x1_limit)


class TrackerState(NamedTuple):
    """Q0 (var) and V_n0 (V) at activation, k̂_V (var/V), the PI integrator (var), the last V_n (V),
    and whether the last step held V_n."""

    q0: float
    vn0: float
    k_v_hat: float
    integral: float
    vn: float
    held: bool = False


class TrackerOutput(NamedTuple):
    """V_n (V), the realizable Q_ref (var), saturated (+1 high, −1 low, 0 none), and x1_limit (pu),
    the x1 the inverter can realize, when saturated (else None)."""

    vn: float
    q_ref: float
    saturated: int
    x1_limit: float | None


def apply_limit(x1: float, x2: float, out: TrackerOutput) -> tuple[float, float]:
    """Feed saturation back to the reference model: x = [x1_limit, 0] when saturated, else unchanged."""
    return (x1, x2) if out.x1_limit is None else (out.x1_limit, 0.0)
