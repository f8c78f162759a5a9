"""Finite-time consensus for voltswarm: the continuous finite-time feedback of the double integrator,
u = −k1·sig(y)^a1 − k2·sig(ẏ)^a2, sig(v)^a = sign(v)·|v|^a, a1 = a2/(2 − a2), 0 < a2 < 1 (Bhat and Bernstein,
"Continuous finite-time stabilization of the translational and rotational double integrators", IEEE TAC 43(5),
1998), applied to each agent's normalized disagreement ζ̄/s with its neighbours and the leader's reference. With
a2 = 1 it is the linear consensus u = −(k1·ζ̄1 + k2·ζ̄2)/s. Registered as the law `finite-time` (entry point of
group voltswarm.laws); docs/concepts/your-own-law.md of voltswarm walks through it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from voltswarm.agents.laws import LawBase, Terms
from voltswarm.schema import Field


def sig(v: float, a: float) -> float:
    """sign(v)·|v|^a."""
    return abs(v) ** a if v >= 0.0 else -(abs(v) ** a)


@dataclass(frozen=True)
class FiniteTime(LawBase):
    """Finite-time consensus: u = −k1·sig(ζ̄1/s)^(a/(2−a)) − k2·sig(ζ̄2/s)^a, 0 < a ≤ 1 (a = 1: linear)."""

    PARAMS: ClassVar[tuple[Field, ...]] = (
        Field("k1", float, "1/s²", "position gain", default=1200.0, lo=0),
        Field("k2", float, "1/s", "velocity gain", default=240.0, lo=0),
        Field("a", float, "", "power of the velocity term (that of the position term is a/(2 − a))", default=0.8,
              lo=0, lo_open=True, hi=1),
        Field("substep_s", float, "s", "longest step h of the law's own model within a control period (the "
              "neighbours' samples held)", default=0.001, lo=0, lo_open=True),
    )
    k1: float = 1200.0
    k2: float = 240.0
    a: float = 0.8
    substep_s: float = 0.001

    def step_one(self, x1: float, x2: float, rho: float, t: Terms, dt: float) -> tuple[float, float, float, float]:
        n = math.ceil(dt / self.substep_s - 1e-9)  # steps of h = dt/n within the period
        h, s = dt / n, (t.s if t.s > 0.0 else 1.0)
        z1, z2, x1_0, x2_0, u_sum = t.n1 + t.p1, t.n2 + t.p2, x1, x2, 0.0
        for _ in range(n):
            w1, w2 = (z1 + t.s * (x1 - x1_0)) / s, (z2 + t.s * (x2 - x2_0)) / s  # ζ̄/s as the agent moves
            u = -self.k1 * sig(w1, self.a / (2.0 - self.a)) - self.k2 * sig(w2, self.a)
            x1, x2, u_sum = x1 + h * x2 + 0.5 * h * h * u, x2 + h * u, u_sum + u
        return x1, x2, 0.0, u_sum / n

    def check(self, dt: float) -> list[str]:
        h = dt / math.ceil(dt / self.substep_s - 1e-9)
        if self.k2 * h * 2.0 >= 2.0:  # the linear part's sampled bound, λmax = 2 after the normalization
            return [f"k2·h·λmax = {self.k2 * h * 2.0:g} ≥ 2 (h = {h:g} s): the sampled loop may be unstable; lower k2 "
                    "or substep_s"]
        return []
