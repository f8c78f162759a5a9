"""Controller math, the realization x1 -> V_n and the agent controller, all pure (numpy and scipy, no I/O).

`riccati` (the gain design, eq. 30), `consensus` (states, neighbour views, ζ̄, the exact
double-integrator step), `laws` (paper, safeguarded, fixed, dapi, droop), `leader` (the PI giving
x_r, the reference profile), `realization` (x1 -> V_n) and `controller` (one agent's control step,
or N agents' with one vectorized law step). See docs/concepts/controllers.md.

Imports: nothing beyond the leaves (pure: no zenoh, rerun or asyncio, no file I/O), except the process shell
node.py, which says what it imports.
"""

from .consensus import AgentState, NeighbourView, SwarmState, SwarmView, propagate, weight_sum, zeta_bar
from .controller import AgentController, ControllerConfig, ControllerGroup, ControllerState, Measurement
from .laws import LAWS, DapiLaw, DroopOnly, FixedGainLaw, Law, PaperLaw, SafeguardedLaw
from .leader import LeaderPI, LeaderState, ReferenceProfile
from .realization import TrackerConfig, TrackerOutput, TrackerState, apply_limit
from .riccati import DEFAULT_GAIN, M_from_gain, gain_from_M, solve_are

__all__ = [
    "DEFAULT_GAIN",
    "LAWS",
    "AgentController",
    "AgentState",
    "ControllerConfig",
    "ControllerGroup",
    "ControllerState",
    "DapiLaw",
    "DroopOnly",
    "FixedGainLaw",
    "Law",
    "LeaderPI",
    "LeaderState",
    "M_from_gain",
    "Measurement",
    "NeighbourView",
    "PaperLaw",
    "ReferenceProfile",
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
