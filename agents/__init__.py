"""Controller math (pure), the realization u -> V_n (pure), and the agent process.

The pure core (numpy and scipy only, no I/O): `riccati` (the gain design, eq. 30), `consensus`
(states, neighbour views, ζ̄, the exact double-integrator step), `laws` (paper, safeguarded, fixed,
dapi, droop), `leader` (the PI giving x_r) and `realization` (x1 -> V_n). See docs/controllers.md.
"""

from .consensus import AgentState, NeighbourView, SwarmState, SwarmView, propagate, weight_sum, zeta_bar
from .laws import LAWS, DapiLaw, DroopOnly, FixedGainLaw, Law, PaperLaw, SafeguardedLaw
from .leader import LeaderPI, LeaderState
from .realization import TrackerConfig, TrackerOutput, TrackerState, apply_limit
from .riccati import DEFAULT_GAIN, M_from_gain, gain_from_M, solve_are

__all__ = [
    "DEFAULT_GAIN",
    "LAWS",
    "AgentState",
    "DapiLaw",
    "DroopOnly",
    "FixedGainLaw",
    "Law",
    "LeaderPI",
    "LeaderState",
    "M_from_gain",
    "NeighbourView",
    "PaperLaw",
    "SafeguardedLaw",
    "SwarmState",
    "SwarmView",
    "TrackerConfig",
    "TrackerOutput",
    "TrackerState",
    "apply_limit",
    "gain_from_M",
    "propagate",
    "solve_are",
    "weight_sum",
    "zeta_bar",
]
