"""The leader: the reference x_r = [x1_ref, 0] from a PI on the pilot-voltage error (eq. 19).

Units: voltages in pu of the pilot bus's nominal voltage; x1_ref in pu of x1 = ΔQ/α (so kp is in pu
of x1 per pu of voltage and ki in the same per second).

Sign: e = V_ref − V_pilot. A pilot voltage below V_ref (e > 0) asks for more reactive power, so
x1_ref increases with positive kp, ki. (Eq. 19 writes K_p(V_pilot − V_ref), i.e. negative gains
in the paper's convention; the behaviour is the same.)

Discretization at the leader's period dt (s): the pilot voltage is measured at the start of a period and the
output is held over it, so the error the PI acts on is the one predicted for the period's middle,
ê_k = e_k + (e_k − e_{k−1})/2 (e_k itself at the first step): the held output is then the continuous PI's
average over the period, and I += dt·ki·ê is its integral, exact for an error that changes linearly (second
order, Adams–Bashforth). Acting on e_k alone lags the continuous PI by half a period, which costs phase in a loop
whose margin the links' delays already spend (docs/notes/adaptive-law.md, 6).
Anti-windup by clamping (conditional integration): while e pushes the output beyond a limit the
integrator moves at most up to where the output reaches it, never further, and I itself is kept
within [out_min, out_max]. So the integrator is bounded by the output range whatever the error
history, and the output leaves the limit as soon as the error changes sign. More than one leader:
one `LeaderPI` and `LeaderState` each. When the leader starts (activation time) is the caller's
business: before it, do not step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from voltswarm.timebase import step_at

from .consensus import check_dt, clamp


class LeaderState(NamedTuple):
    """Integrator I and output x1_ref (both pu of x1); saturated = +1 at out_max, −1 at out_min, else 0; the
    last step's voltage error e_prev (pu; NaN before the first step)."""

    integral: float = 0.0
    x1_ref: float = 0.0
    saturated: int = 0
    e_prev: float = math.nan

    @property
    def x_ref(self) -> NDArray[np.float64]:
        """The reference x_r = [x1_ref (pu), 0 (pu/s)] the pinned agents track."""
        return np.array([self.x1_ref, 0.0])


@dataclass(frozen=True)
class LeaderPI:
    """PI from the pilot-voltage error (pu) to x1_ref (pu of x1), with output limits and clamping.

    Defaults are a starting point, not a tuning: kp = 1 and ki = 10 s⁻¹ turn a 1 % voltage error into
    0.01 pu of x1 at once plus 0.1 pu/s; a scenario sets them for its grid (the loop gain is
    ki times the pilot's voltage sensitivity to x1, pu of voltage per pu of x1).
    """

    kp: float = 1.0
    ki: float = 10.0
    out_min: float = -1.0
    out_max: float = 1.0

    def __post_init__(self) -> None:
        for key in ("kp", "ki"):
            val = getattr(self, key)
            if not (np.isfinite(val) and val >= 0.0):
                raise ValueError(f"leader {key} must be a finite number ≥ 0; got {val!r}")
        if not (np.isfinite(self.out_min) and np.isfinite(self.out_max) and self.out_min < self.out_max):
            raise ValueError(f"leader limits need out_min < out_max; got [{self.out_min}, {self.out_max}]")

    def init(self, integral: float = 0.0) -> LeaderState:
        """The state at activation (I = integral, clamped to the output range)."""
        i = clamp(float(integral), self.out_min, self.out_max)
        return LeaderState(i, i, 0)

    def step(self, state: LeaderState, v_ref_pu: float, v_pilot_pu: float, dt: float) -> LeaderState:
        """One step of dt (s): new integrator and output x1_ref from the error V_ref − V_pilot (pu)."""
        dt = check_dt(dt)
        e = float(v_ref_pu) - float(v_pilot_pu)
        if not math.isfinite(e):
            raise ValueError(f"voltage error not finite (V_ref = {v_ref_pu!r}, V_pilot = {v_pilot_pu!r})")
        e_now = e
        if not math.isnan(state.e_prev):  # the error predicted for the middle of the period it is held over
            e += 0.5 * (e - state.e_prev)
        integral = state.integral + dt * self.ki * e
        # integrate at most up to where the output reaches the limit, never further out
        high = max(state.integral, self.out_max - self.kp * e)
        low = min(state.integral, self.out_min - self.kp * e)
        held_high, held_low = e > 0.0 and integral >= high, e < 0.0 and integral <= low
        if held_high or held_low:
            integral = high if held_high else low
        integral = clamp(integral, self.out_min, self.out_max)
        y = self.kp * e + integral
        sat = 1 if held_high or y >= self.out_max else (-1 if held_low or y <= self.out_min else 0)
        return LeaderState(integral, clamp(y, self.out_min, self.out_max), sat, e_now)


@dataclass(frozen=True)
class ReferenceProfile:
    """x1_ref (pu) over time for the double-integrator plant, where no pilot voltage exists.

    kind "step": 0 before t_s (s), `value` from the step k_s = step_at(t_s, dt) on (the project's one
    time rule, `voltswarm.timebase`); kind "profile": linear through (times_s, values), held before
    the first and after the last point.
    """

    kind: str
    t_s: float = 0.0
    value: float = 1.0
    times_s: tuple[float, ...] = ()
    values: tuple[float, ...] = ()
    _k_s: dict[float, int] = field(default_factory=dict, init=False, repr=False, compare=False)  # step_at(t_s, dt)

    def at_step(self, k: int, dt: float) -> float:
        """x1_ref (pu) at control step k of dt (s)."""
        if self.kind == "step":
            k_s = self._k_s.get(dt)
            if k_s is None:
                k_s = self._k_s[dt] = step_at(self.t_s, dt)
            return self.value if k >= k_s else 0.0
        return float(np.interp(k * dt, self.times_s, self.values))

    def last_change_s(self) -> float:
        """The time (s) after which the reference no longer changes: the step, or the last profile point."""
        return self.t_s if self.kind == "step" else (self.times_s[-1] if self.times_s else 0.0)
