"""The agent controller: everything one agent does in a control step, as pure objects (no I/O).

`AgentController` is ONE agent: the in-process engine's per-agent path runs one per agent, and so
will every agent process of the swarm. `ControllerGroup` is N agents sharing a law, stepped with the
law's vectorized `step_all`; for everything else (activation, the leader's PI, the realization) it
calls the same functions on each agent as `AgentController`, so the two paths give identical numbers.

A control step k of one agent, from what it knows locally (its IIDG's measurement, the pilot voltage
if it is a grid leader, the reference profile if it is a pinned double integrator, and its neighbours'
samples as its link layer delivered them):

1. before `k_activation`, or for a law with no secondary control (droop): nothing; V_n stays at the
   IIDG's set point at the start;
2. at `k_activation` (grid; in real time the first step from then on that the agent runs): bumpless
   switch-on: the reference model starts at the measured
   ΔQ/α = (Q − Q0)/α with x2 = 0 (Q0 the IIDG's Q at step 0, the pre-event dispatch), the tracker at the
   present V_n, and a leader's PI integral at that x1;
3. the leader's reference: on the grid a PI on the pilot voltage (measured at the end of step k − 1),
   on the double integrator the reference profile at k;
4. the law steps the agent's state from its neighbours' samples and weights (ζ̄, eqs. 21, 24–26);
5. grid: the tracker turns x1 into V_n; when V_n or Q saturates, x is set to what the inverter can
   deliver (saturation fed back), and an agent with no live link and no pinning holds its V_n
   (`hold_isolated`, the paper's scenario 4).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from .consensus import Array, SwarmState, SwarmView, check_dt, weight_sum
from .laws import Law, checked_step, is_builtin, terms_of_one
from .leader import LeaderPI, LeaderState, ReferenceProfile
from .realization import TrackerConfig, TrackerOutput, TrackerState, apply_limit


@dataclass(frozen=True)
class ControllerConfig:
    """One agent's controller: the law and when it starts, its pinning, and (grid) its tracker.

    pinned: ι_i = pin_weight (1 in the paper), the agent sees the reference; on the grid a pinned agent is a leader and runs
    `leader` (a PI on the pilot voltage towards v_ref_pu); on the double integrator it follows
    `reference`. tracker: the realization x1 → V_n (grid only; None on the double integrator).
    """

    law: Law
    dt: float  # s
    k_activation: int
    pinned: bool = False
    pin_weight: float = 1.0
    leader: LeaderPI | None = None
    v_ref_pu: float = 1.0
    reference: ReferenceProfile | None = None
    tracker: TrackerConfig | None = None
    hold_isolated: bool = True

    def __post_init__(self) -> None:
        check_dt(self.dt)

    @property
    def grid(self) -> bool:
        return self.tracker is not None

    @property
    def iota(self) -> float:
        return self.pin_weight if self.pinned else 0.0

    def active(self, k: int) -> bool:
        """Whether the secondary control acts at step k."""
        return self.law.secondary and k >= self.k_activation


class Measurement(NamedTuple):
    """What an agent measures locally at the end of a step: its IIDG's filtered Q (var), terminal
    voltage (V, LL RMS) and present V_n set point (V), and the pilot-bus voltage (pu; leaders only)."""

    q_var: float
    v_term_v: float
    vn_v: float
    v_pilot_pu: float = float("nan")


class ControllerState(NamedTuple):
    """One agent between steps: its reference model x = [x1 (pu), x2 (pu/s)], ρ and the u it applied
    (pu/s²), its leader PI and tracker states (or None), Q0 (var, the IIDG's Q at step 0; nan on the double
    integrator), the V_n it commands (V; nan on the double integrator) and the x1_ref it used last (pu)."""

    x1: float
    x2: float
    rho: float
    u: float
    leader: LeaderState | None
    tracker: TrackerState | None
    q0: float
    vn: float
    x1_ref: float


# -- the per-agent arithmetic, shared by both paths -------------------------------------------------


def share(cfg: ControllerConfig, q0: float, meas: Measurement) -> float:
    """Measured ΔQ/α (pu): the IIDG's change of Q since step 0 in units of its participation factor."""
    assert cfg.tracker is not None
    return (meas.q_var - q0) / cfg.tracker.alpha


def activate_tracker(cfg: ControllerConfig, q0: float, vn: float, meas: Measurement) -> TrackerState:
    """The tracker at the switch-on: Q0 from step 0, k̂_V from the present terminal voltage, V_n0 = vn."""
    assert cfg.tracker is not None
    return cfg.tracker.activate(q0, meas.v_term_v, vn)


def reference_x1(cfg: ControllerConfig, k: int, leader: LeaderState | None, x1: float,
                 meas: Measurement | None) -> tuple[float, LeaderState | None]:
    """(x1_ref at step k, the leader's new PI state): the profile on the double integrator, the PI on the
    pilot voltage for a grid leader (its integral starts at the agent's x1), else (0, None)."""
    if cfg.reference is not None:
        return cfg.reference.at_step(k, cfg.dt), None
    if cfg.leader is None or meas is None:
        return 0.0, None
    ls = leader if leader is not None else cfg.leader.init(x1)
    ls = cfg.leader.step(ls, cfg.v_ref_pu, meas.v_pilot_pu, cfg.dt)
    return ls.x1_ref, ls


def realize(cfg: ControllerConfig, tracker: TrackerState, x1: float, isolated: bool,
            meas: Measurement) -> tuple[TrackerState, TrackerOutput]:
    """The tracker's step: its new state and output (V_n, and x1_limit when the inverter saturated, which
    `apply_limit` feeds back to the agent's state)."""
    assert cfg.tracker is not None
    return cfg.tracker.step(tracker, x1, meas.q_var, cfg.dt, hold=cfg.hold_isolated and isolated)


# -- one agent ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class AgentController:
    """One agent's controller (see the module docstring). Pure: `step` returns a new state. A plugin law's step
    is checked (`laws.checked_step`: its failures are a `LawFailure`); a built-in one's is not."""

    cfg: ControllerConfig

    @property
    def builtin(self) -> bool:
        return is_builtin(self.cfg.law)

    def start(self, meas: Measurement | None = None) -> ControllerState:
        """The state at step 0 from the first measurement (None on the double integrator)."""
        cfg = self.cfg
        x1_ref = cfg.reference.at_step(0, cfg.dt) if cfg.reference is not None else 0.0
        q0, vn = (meas.q_var, meas.vn_v) if meas is not None else (float("nan"), float("nan"))
        a = cfg.law.init_agent()
        return ControllerState(0.0, 0.0, a.rho, a.u, None, None, float(q0), float(vn), x1_ref)

    def restart(self, k: int, meas: Measurement | None, q0_var: float | None) -> ControllerState:
        """The state of a controller restarted at step k (its process was killed): as at the start, with ρ and a
        leader's PI at their initial values, but Q0 (var) is the IIDG's Q at step 0 from the plan (q0_var; the
        agent cannot measure it any more) and x1 = ΔQ/α from its local measurement, so that the first state it
        sends its neighbours is where its IIDG is; its tracker takes over from the V_n the IIDG has (bumpless)."""
        cfg = self.cfg
        st = self.start(meas)
        q0 = float(q0_var) if q0_var is not None else st.q0
        x1 = share(cfg, q0, meas) if cfg.grid and meas is not None else 0.0
        x1_ref = cfg.reference.at_step(k, cfg.dt) if cfg.reference is not None else 0.0
        tracker = None
        if cfg.grid and meas is not None and cfg.active(k):  # bumpless: V_n goes on from the IIDG's present V_n
            tracker = activate_tracker(cfg, q0, meas.vn_v, meas)._replace(held=True)
        return st._replace(x1=x1, q0=q0, x1_ref=x1_ref, tracker=tracker)

    def step(self, st: ControllerState, k: int, samples: Sequence[Sequence[float]], weights: Sequence[float],
             meas: Measurement | None = None) -> ControllerState:
        """Control step k from the neighbours' samples [[x1, x2], ...] as delivered and the weights a_ij (0 for
        a link that is down or has delivered nothing), as lists, and this step's measurement (grid)."""
        cfg = self.cfg
        if not cfg.active(k):
            return st
        x1, x2, tracker = st.x1, st.x2, st.tracker
        if tracker is None and cfg.grid and meas is not None:  # the first active step (k_activation in lockstep)
            x1, x2 = share(cfg, st.q0, meas), 0.0
            tracker = activate_tracker(cfg, st.q0, st.vn, meas)
        x1_ref, leader = reference_x1(cfg, k, st.leader, x1, meas)
        t = terms_of_one(x1, x2, samples, weights, cfg.iota, x1_ref, 0.0)
        x1, x2, rho, u = (cfg.law.step_one(x1, x2, st.rho, t, cfg.dt) if self.builtin
                          else checked_step(cfg.law, x1, x2, st.rho, t, cfg.dt))
        vn = st.vn
        if tracker is not None and meas is not None:
            tracker, out = realize(cfg, tracker, x1, t.s == 0.0, meas)
            x1, x2 = apply_limit(x1, x2, out)
            vn = out.vn
        return ControllerState(x1, x2, rho, u, leader if leader is not None else st.leader, tracker, st.q0, vn, x1_ref)


# -- N agents, one vectorized law step ------------------------------------------------------------


class ControllerGroup:
    """N agents sharing one law, dt and activation step: the law steps all of them at once
    (`law.step_all`), everything else goes agent by agent through the functions `AgentController`
    uses, so both give the same numbers. `state` is the law's state of all agents, `vn` (V) the set
    points they command (grid), `x1_ref` (pu) the reference each one saw last."""

    def __init__(self, configs: list[ControllerConfig], meas: list[Measurement] | None = None) -> None:
        first = configs[0]
        for c in configs:
            if (c.law, c.dt, c.k_activation) != (first.law, first.dt, first.k_activation):
                raise ValueError("a ControllerGroup needs one law, dt and activation step for every agent")
        n = len(configs)
        self.configs = configs
        self.first = first
        self.iota = np.array([c.iota for c in configs])
        self.state = first.law.init_state(n)
        self.x1_ref = np.array([c.reference.at_step(0, c.dt) if c.reference is not None else 0.0 for c in configs])
        self.q0 = np.array([m.q_var for m in meas]) if meas is not None else np.full(n, np.nan)
        self.vn = np.array([m.vn_v for m in meas]) if meas is not None else np.full(n, np.nan)
        self._x_ref = np.zeros((n, 2))
        self.leaders: list[LeaderState | None] = [None] * n
        self.trackers: list[TrackerState | None] = [None] * n
        self._refs = [i for i, c in enumerate(configs) if c.reference is not None or c.leader is not None]

    def step(self, k: int, receiver: NDArray[np.int64], samples: Array, weights: Array,
             meas: list[Measurement] | None = None) -> None:
        """Control step k for every agent from the directed links (receiver (L,), samples (L, 2),
        weights (L,)) as `agents.consensus.SwarmView` takes them, and each agent's measurement (grid)."""
        first, cfgs = self.first, self.configs
        if not first.active(k):
            return
        grid = first.grid and meas is not None
        x = self.state.x
        if k == first.k_activation and grid:
            assert meas is not None
            x = np.array([[share(c, float(q0), m), 0.0] for c, q0, m in zip(cfgs, self.q0, meas, strict=True)])
            self.trackers = [activate_tracker(c, float(q0), float(vn), m)
                             for c, q0, vn, m in zip(cfgs, self.q0, self.vn, meas, strict=True)]
            self.state = SwarmState(x, self.state.rho, self.state.u)
        profiles: dict[int, float] = {}  # one evaluation per step of a reference profile the agents share
        for i in self._refs:
            ref = cfgs[i].reference
            if ref is not None and id(ref) in profiles:
                self.x1_ref[i] = profiles[id(ref)]
                continue
            self.x1_ref[i], ls = reference_x1(cfgs[i], k, self.leaders[i], float(x[i, 0]),
                                              meas[i] if meas is not None else None)
            self.leaders[i] = ls if ls is not None else self.leaders[i]
            if ref is not None:
                profiles[id(ref)] = float(self.x1_ref[i])
        self._x_ref[:, 0] = self.x1_ref
        view = SwarmView.of_channel(len(cfgs), receiver, samples, weights, self.iota, self._x_ref)
        new = first.law.step_all(self.state, view, first.dt)
        if grid:
            assert meas is not None
            isolated = weight_sum(view) == 0.0
            xn = new.x.copy()
            for i, c in enumerate(cfgs):
                tracker = self.trackers[i]
                assert tracker is not None
                self.trackers[i], out = realize(c, tracker, float(xn[i, 0]), bool(isolated[i]), meas[i])
                self.vn[i] = out.vn
                xn[i] = apply_limit(float(xn[i, 0]), float(xn[i, 1]), out)
            new = SwarmState(xn, new.rho, new.u)
        self.state = new
