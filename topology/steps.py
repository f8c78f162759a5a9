"""Simulated time (seconds) to integer control steps k, with t = k·dt.

One rule for every time in topology/: an event at time t takes effect at the first control step k with
k·dt ≥ t, i.e. k = ceil(t/dt), computed with a tolerance of 1e-6 step so that decimal times land where
a user expects (t = 0.8 s, dt = 1 ms gives k = 800, not 801). Durations (delays, dwell times) use the
same rounding up: a delay is never shorter than asked.
"""

from __future__ import annotations

import math

_TOL = 1e-6  # in steps


def check_dt(dt: float) -> float:
    """The control period dt in s, checked to be finite and > 0."""
    if isinstance(dt, bool) or not isinstance(dt, int | float) or not math.isfinite(dt) or dt <= 0.0:
        raise ValueError(f"the control period dt must be a finite number of seconds > 0; got {dt!r}")
    return float(dt)


def check_time(t: float, what: str) -> float:
    """A time or duration in s, checked to be finite and ≥ 0; `what` names it in the error."""
    if isinstance(t, bool) or not isinstance(t, int | float) or not math.isfinite(t) or t < 0.0:
        raise ValueError(f"{what} must be a finite number of seconds ≥ 0; got {t!r}")
    return float(t)


def step_at(t: float, dt: float) -> int:
    """The first control step k with k·dt ≥ t (s), to within 1e-6 step; t ≥ 0."""
    return max(0, math.ceil(t / dt - _TOL))


def steps_ceil(duration: float, dt: float) -> int:
    """A duration (s) as a whole number of steps, rounded up (to within 1e-6 step)."""
    return max(0, math.ceil(duration / dt - _TOL))


def steps_floor(duration: float, dt: float) -> int:
    """A duration (s) as a whole number of steps, rounded down (to within 1e-6 step)."""
    return max(0, math.floor(duration / dt + _TOL))


def steps_exact(duration: float, dt: float, what: str) -> int:
    """A duration (s) that must be a whole multiple of dt (to within 1e-6 step), as steps ≥ 1."""
    k = round(duration / dt)
    if k < 1 or abs(duration / dt - k) > _TOL:
        raise ValueError(
            f"{what} = {duration!r} s must be a whole multiple (≥ 1) of the control period dt = {dt!r} s; "
            f"use for example {max(1, k) * dt:g} s"
        )
    return k
