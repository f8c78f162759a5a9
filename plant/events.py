"""Grid events at given simulated times: load steps, line trips and reclosures, IIDG trips."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class LoadStep:
    """Connect (on=True) or disconnect (on=False) a constant-impedance load of s_mva at power factor pf.

    A lagging (inductive) pf draws positive reactive power. Disconnecting removes exactly what an
    equal earlier step connected.
    """

    t: float
    bus: str
    s_mva: float
    pf: float
    lagging: bool = True
    on: bool = True

    def pq(self) -> tuple[float, float]:
        """(P MW, Q Mvar) at nominal voltage, signed by `on`."""
        p = self.s_mva * self.pf
        q = self.s_mva * math.sqrt(max(0.0, 1.0 - self.pf**2)) * (1.0 if self.lagging else -1.0)
        sign = 1.0 if self.on else -1.0
        return sign * p, sign * q


@dataclass(frozen=True)
class LineSwitch:
    """Trip (in_service=False) or reclose (True) a line or transformer of the case by name."""

    t: float
    line: str
    in_service: bool


@dataclass(frozen=True)
class IidgTrip:
    """Disconnect an IIDG: its breaker opens, its output current becomes zero for the rest of the run."""

    t: float
    iidg: str


GridEvent = LoadStep | LineSwitch | IidgTrip
