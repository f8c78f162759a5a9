"""The one rule from simulated times (s) to control steps k (t = k·dt), and the unit constants (SI to the
M- and k-units of case files and outputs).

A leaf module (it imports nothing of the project): the scenario checks, the run plan, the engines and
the topology core all use it, so a time means the same step everywhere.

The rule: a time t takes effect at the first control step k with k·dt ≥ t, k = ceil(t/dt), computed
with a tolerance of 1e-6 step so that decimal times land where a user expects (t = 0.8 s at
dt = 1 ms is step 800, not 801). Durations (delays, dwell times, the run itself) round the same way,
up: a delay is never shorter than asked, a run never ends before its duration. Periods that must be a
whole number of steps (communication, trace) are checked with the same tolerance.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

TOL_STEPS = 1e-6  # how far from a whole step a time may be and still count as that step

VAR_PER_MVAR = W_PER_MW = VA_PER_MVA = 1e6
V_PER_KV = 1e3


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
    """The first control step k with k·dt ≥ t (s), to within 1e-6 step; 0 for t ≤ 0."""
    return max(0, math.ceil(t / dt - TOL_STEPS))


def steps_at(t: ArrayLike, dt: float) -> NDArray[np.int64]:
    """`step_at` of every element of an array of times (s)."""
    return np.maximum(0, np.ceil(np.asarray(t, dtype=np.float64) / dt - TOL_STEPS)).astype(np.int64)


def steps_ceil(duration: float, dt: float) -> int:
    """A duration (s) as a whole number of steps, rounded up (to within 1e-6 step)."""
    return step_at(duration, dt)


def steps_floor(duration: float, dt: float) -> int:
    """A duration (s) as a whole number of steps, rounded down (to within 1e-6 step)."""
    return max(0, math.floor(duration / dt + TOL_STEPS))


def is_multiple(duration: float, dt: float) -> bool:
    """Whether a duration (s) is a whole number ≥ 1 of steps dt, to within 1e-6 step."""
    k = round(duration / dt)
    return k >= 1 and abs(duration / dt - k) <= TOL_STEPS


def steps_at_least(duration: float, dt: float) -> int:
    """The fewest whole steps dt (≥ 1) that last at least `duration` (s): a default period that is a multiple of
    dt (the trace's and the neighbour messages' 10 ms at dt ≤ 10 ms, one step at dt = 20 ms)."""
    return max(1, steps_ceil(duration, dt))


def steps_exact(duration: float, dt: float, what: str) -> int:
    """A duration (s) that must be a whole multiple (≥ 1) of dt, as steps; ValueError naming `what`."""
    if not is_multiple(duration, dt):
        k = max(1, round(duration / dt))
        raise ValueError(
            f"{what} = {duration!r} s must be a whole multiple (≥ 1) of the control period dt = {dt!r} s; "
            f"use for example {k * dt:g} s"
        )
    return round(duration / dt)
