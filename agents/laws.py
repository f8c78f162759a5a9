"""The secondary-control laws, stepped at the control period dt (s) on the agent's reference model.

Every law is a frozen config with the same interface (`Law`): `step_all` advances N agents at once
from a `SwarmView` (numpy arrays), `step` advances one agent from a `NeighbourView` (Python floats: for
one agent numpy's per-call overhead would cost more than the arithmetic). Both run the law's one
`_update1`, written with arithmetic operators and the three functions of `Ops` only, on arrays or on
floats: IEEE double arithmetic is the same in numpy and in Python, and the neighbour sums are taken in
the same order (increasing sender), so both paths give the same bits. On floats, a law's steps of its
model within one control period are also written out (`_substeps_float`, the same operations: a
swarm agent runs ten of them every 10 ms period).

Discretization (all laws on the double integrator): a control period dt holds n = ceil(dt/substep_s)
steps of the law's own reference model, h = dt/n (n = 1 at dt ≤ substep_s, the default 1 ms), on the
neighbours' samples and the reference as the channel holds them over the period; in each, u is computed from
the state at its start and held over h, x is propagated exactly, x1 += h·x2 + h²/2·u, x2 += h·u, and ρ is
integrated by forward Euler, ρ += h·ρ̇, *after* u was computed with the old ρ. So every gain that bounds the
sampled loop (the safeguarded cap, the fixed gain's stability product) is a bound on h, not on dt: a 20 ms
controller keeps the internal dynamics of a 1 ms one and only hears and acts every dt.

Signals: v_i = BᵀPζ̄_i = k1·ζ̄_i,1 + k2·ζ̄_i,2 in pu/s² (K = BᵀP = [k1, k2]); ρ is dimensionless,
so ρ̇ = v² is in pu²/s⁴ per s: the adaptation speed depends on the units of x (docs/notes/adaptive-law.md).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, NamedTuple, Protocol

import numpy as np

from voltswarm.schema import Field

from .consensus import (
    AgentState,
    NeighbourView,
    Num,
    SwarmState,
    SwarmView,
    check_dt,
    neighbour_term,
    pinning_term,
    propagate,
    weight_sum,
)
from .riccati import DEFAULT_GAIN, M_from_gain, gain_from_M

DEFAULT_SUBSTEP_S = 0.001  # s: the longest step of a double-integrator law's own model (controller.params.substep_s)


class LawFailure(Exception):
    """A law's method raised, or returned what is no state: a bug of that law, never of the run. `method` is the
    law's method, `agent` the agent's index in the run (None where the caller knows it, and adds it)."""

    def __init__(self, method: str, detail: str, agent: int | None = None) -> None:
        super().__init__(f"{method} {detail}")
        self.method, self.detail, self.agent = method, detail, agent


def is_builtin(law: object) -> bool:
    """Whether `law` is one of this module's laws (their steps are trusted: never a NaN from finite numbers)."""
    return type(law).__module__ == __name__


def checked_step(law: Law, x1: float, x2: float, rho: float, t: Terms, dt: float
                 ) -> tuple[float, float, float, float]:
    """A plugin's `step_one`, its failures as `LawFailure`: an exception, or other than four numbers, or a NaN from
    finite numbers."""
    try:
        out = law.step_one(x1, x2, rho, t, dt)
    except Exception as exc:
        raise LawFailure("step_one", f"raised {type(exc).__name__}: {exc}") from exc
    if not (isinstance(out, tuple | list) and len(out) == 4 and all(isinstance(v, float | int) for v in out)):
        raise LawFailure("step_one", f"returned {out!r}: it must return (x1, x2, rho, u), four numbers")
    if any(math.isnan(v) for v in out) and all(math.isfinite(v) for v in (x1, x2, rho, *t)):
        raise LawFailure("step_one", f"returned NaN, {tuple(out)!r}, from finite numbers (x1 = {x1!r}, x2 = {x2!r}, "
                         f"rho = {rho!r}, {t!r})")
    return float(out[0]), float(out[1]), float(out[2]), float(out[3])


class Ops:
    """where / minimum / maximum on arrays (numpy) or on floats, with numpy's semantics (NaN propagates)."""

    def __init__(self, vector: bool) -> None:
        self.vector = vector

    def where(self, cond: Num, a: Num, b: Num) -> Num:
        return np.where(cond, a, b) if self.vector else (a if cond else b)

    def minimum(self, a: Num, b: Num) -> Num:
        if self.vector:
            return np.minimum(a, b)
        return a if (a <= b or math.isnan(a)) else b

    def maximum(self, a: Num, b: Num) -> Num:
        if self.vector:
            return np.maximum(a, b)
        return a if (a >= b or math.isnan(a)) else b

    def full(self, like: Num, value: float) -> Num:
        return np.full(np.shape(like), value) if self.vector else value


VECTOR, SCALAR = Ops(True), Ops(False)


class Terms(NamedTuple):
    """What an agent's law sees of its neighbourhood: ζ_i = Σ_j a_ij (x_i − x_j) (n1, n2), the pinning
    term ι_i (x_i − x_r) (p1, p2), and the local weight sum s_i = Σ_j a_ij + ι_i. Arrays or floats."""

    n1: Num
    n2: Num
    p1: Num
    p2: Num
    s: Num


def _vector_terms(x: np.ndarray, view: SwarmView) -> Terms:
    n, p = neighbour_term(x, view), pinning_term(x, view)
    return Terms(n[:, 0], n[:, 1], p[:, 0], p[:, 1], weight_sum(view))


def terms_of_one(x1: float, x2: float, samples: Sequence[Sequence[float]], weights: Sequence[float], iota: float,
                 xr1: float, xr2: float) -> Terms:
    """One agent's neighbourhood from its delivered samples [[x1, x2], ...] and weights a_ij (lists): the
    same sums as the vectorized path, in the same order (numpy's bincount adds in link order)."""
    n1 = n2 = s = 0.0
    for w, (y1, y2) in zip(weights, samples, strict=True):
        n1 += w * (x1 - y1)
        n2 += w * (x2 - y2)
        s += w
    return Terms(n1, n2, iota * (x1 - xr1), iota * (x2 - xr2), s + iota)


class Law(Protocol):
    """What the engines need from a law (docs/concepts/your-own-law.md). `secondary` False means no secondary control at
    all: the caller keeps V_n at its pre-activation value instead of running the realization. `PARAMS` declares
    the parameters `from_params` takes (the scenario's `[controller.params]`, checked against them first)."""

    secondary: ClassVar[bool]
    PARAMS: ClassVar[tuple[Field, ...]]

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> Law: ...
    def init_state(self, n: int) -> SwarmState: ...
    def init_agent(self) -> AgentState: ...
    def step_all(self, state: SwarmState, view: SwarmView, dt: float) -> SwarmState: ...
    def step(self, state: AgentState, view: NeighbourView, dt: float) -> AgentState: ...
    def step_one(self, x1: float, x2: float, rho: float, t: Terms, dt: float) -> tuple[float, float, float, float]: ...
    def check(self, dt: float) -> list[str]: ...
    def substeps(self, dt: float) -> int: ...


class LawBase:
    """Everything of the protocol but a law's step, shared by every law. A built-in law defines `_update1` (one
    step of its model, on arrays or floats: the vectorized and the per-agent paths give the same bits); a plugin
    law may define `step_one` alone (floats), and then `step_all` steps the agents one by one through it, on the
    same neighbour sums (`terms_of`), so both paths still give the same bits. A law class is a frozen dataclass
    whose fields are its `PARAMS` (`from_params` builds it from them)."""

    secondary: ClassVar[bool] = True
    PARAMS: ClassVar[tuple[Field, ...]] = ()

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> Any:
        """The law with these parameters (checked against `PARAMS`, defaults filled in); ValueError if they are not
        usable together."""
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in params.items()})

    def _rho0(self) -> float:
        """ρ at the start: the law's `rho0` if it has one, else 0."""
        return float(getattr(self, "rho0", 0.0))

    def init_state(self, n: int) -> SwarmState:
        """N agents at rest (x = 0) with the law's initial ρ."""
        return SwarmState.zeros(n, self._rho0())

    def init_agent(self) -> AgentState:
        return AgentState(np.zeros(2), self._rho0(), 0.0)

    def _substep_s(self) -> float:
        """The longest step of the law's own model (s): its `substep_s` field; 0 (none, the first-order laws): one
        step per control period."""
        return float(getattr(self, "substep_s", 0.0))

    def substeps(self, dt: float) -> int:
        """How many steps of its model the law takes in one control period dt (s): ceil(dt/substep_s), at least 1."""
        sub = self._substep_s()
        if sub <= 0.0 or dt <= sub:
            return 1
        return math.ceil(dt / sub - 1e-9)

    def _update(self, x1: Num, x2: Num, rho: Num, t: Terms, dt: float, ops: Ops) -> tuple[Num, Num, Num, Num]:
        """(x1, x2, ρ, u) after a control period dt (s), on arrays or floats: `substeps(dt)` steps of `_update1`,
        u their mean (see the module docstring)."""
        n = self.substeps(dt)
        if n == 1:
            return self._update1(x1, x2, rho, t, dt, ops)
        # the neighbours' samples and the reference are held over the period: only the agent's own state moves,
        # so ζ̄ = ζ̄(start) + s·(x − x(start)), s the local weight sum with the pinning
        h = dt / n
        z1, z2 = t.n1 + t.p1, t.n2 + t.p2
        if not ops.vector and (flat := self._substeps_float(x1, x2, rho, z1, z2, t.s, h, n)) is not None:
            return flat
        a1, a2 = x1, x2
        u_sum: Num = 0.0
        for _ in range(n):
            sub = Terms(z1 + t.s * (x1 - a1), z2 + t.s * (x2 - a2), 0.0, 0.0, t.s)
            x1, x2, rho, u = self._update1(x1, x2, rho, sub, h, ops)
            u_sum = u_sum + u
        return x1, x2, rho, u_sum / n

    def _update1(self, x1: Num, x2: Num, rho: Num, t: Terms, dt: float, ops: Ops) -> tuple[Num, Num, Num, Num]:
        """(x1, x2, ρ, u) after one step of the law's model of dt (s), on arrays or floats."""
        raise NotImplementedError

    def _substeps_float(self, x1: float, x2: float, rho: float, z1: float, z2: float, s: float, h: float, n: int
                        ) -> tuple[float, float, float, float] | None:
        """`_update`'s n steps of h (s) for one agent on floats, written out: the per-step path of a swarm agent at
        a long control period runs them every period, where `_update1`'s Terms and `Ops` calls cost several times
        the arithmetic. The same operations in the same order, so the same bits (tests/unit/test_agents_laws.py);
        None: the law has none, and `_update1` runs n times."""
        return None

    def step_all(self, state: SwarmState, view: SwarmView, dt: float) -> SwarmState:
        """N agents, one control period dt (s): `_update` on arrays, or (a law with `step_one` only) `step_one`
        agent by agent on the same sums."""
        dt = check_dt(dt)
        x = state.x
        t = _vector_terms(x, view)
        if type(self)._update1 is not LawBase._update1:
            x1, x2, rho, u = self._update(x[:, 0], x[:, 1], state.rho, t, dt, VECTOR)
            return SwarmState(np.column_stack([x1, x2]), rho, u)
        cols = [c.tolist() for c in (x[:, 0], x[:, 1], state.rho, t.n1, t.n2, t.p1, t.p2, t.s)]
        out = []
        for i, (a, b, r, n1, n2, p1, p2, s) in enumerate(zip(*cols, strict=True)):
            try:
                out.append(checked_step(self, a, b, r, Terms(n1, n2, p1, p2, s), dt))
            except LawFailure as exc:
                exc.agent = i
                raise
        arr = np.array(out, dtype=float).reshape(len(out), 4)
        return SwarmState(arr[:, :2].copy(), arr[:, 2].copy(), arr[:, 3].copy())

    def step(self, state: AgentState, view: NeighbourView, dt: float) -> AgentState:
        """One agent, one step: `step_one` on its neighbourhood's sums."""
        dt = check_dt(dt)
        x1, x2 = state.x.tolist()
        xr1, xr2 = view.x_ref.tolist()
        t = terms_of_one(x1, x2, view.samples.tolist(), view.weights.tolist(), view.iota, xr1, xr2)
        out = self.step_one(x1, x2, state.rho, t, dt)
        return AgentState(np.array(out[:2]), out[2], out[3])

    def step_one(self, x1: float, x2: float, rho: float, t: Terms, dt: float) -> tuple[float, float, float, float]:
        """(x1, x2, ρ, u) of one agent after a step of dt (s) from its `terms_of_one` (dt not checked: the
        per-step path of an agent whose configuration was checked once)."""
        out: tuple[float, float, float, float] = self._update(x1, x2, rho, t, dt, SCALAR)
        return out

    def check(self, dt: float) -> list[str]:
        """Problems of this configuration at control period dt (s), as sentences; empty if none."""
        return []


def _check_gain(gain: tuple[float, float]) -> None:
    M_from_gain(*gain)  # raises ValueError with the reason if K is no LQR gain


def _check_nonneg(**values: float) -> None:
    for key, val in values.items():
        if not (np.isfinite(val) and val >= 0.0):
            raise ValueError(f"{key} must be a finite number ≥ 0; got {val!r}")


def _check_pos(**values: float) -> None:
    for key, val in values.items():
        if not (np.isfinite(val) and val > 0.0):
            raise ValueError(f"{key} must be a finite number > 0; got {val!r}")


_POS: dict[str, Any] = {"lo": 0, "lo_open": True}
GAIN = Field("gain", "list[float]", "", "K = BᵀP = [k1, k2] (k2² > 2·k1); or give m", default=list(DEFAULT_GAIN))
M = Field("m", "list[float]", "", "M of the Riccati equation (30) as [m11, m12, m22] (symmetric, > 0); overrides gain",
          default=[])
SUBSTEP = Field("substep_s", float, "s", "the longest step h of the law's own reference model (it steps "
                "ceil(dt/substep_s) times per control period on the neighbours' samples as held); 0: h = dt",
                default=DEFAULT_SUBSTEP_S, lo=0)


def _rho0_field(default: float) -> Field:
    return Field("rho0", float, "", "ρ(0) ≥ 0", default=default, lo=0)


class _GainLaw(LawBase):
    """A law on the LQR gain K of eq. (30): its parameters give K, or M (then K = BᵀP of M's Riccati solution)."""

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> Any:
        p = dict(params)
        m = p.pop("m", [])
        if m:
            if len(m) != 3:
                raise ValueError(f"m: give M as [m11, m12, m22], got {len(m)} numbers")
            k = gain_from_M([[m[0], m[1]], [m[1], m[2]]])
            p["gain"] = (float(k[0]), float(k[1]))
        elif len(p.get("gain", DEFAULT_GAIN)) != 2:
            raise ValueError(f"gain: give K as [k1, k2], got {len(p['gain'])} numbers")
        return super().from_params(p)


@dataclass(frozen=True)
class PaperLaw(_GainLaw):
    """Eq. (29) exactly: ρ̇ = (BᵀPζ̄)², u = −ρ·BᵀPζ̄, ρ(0) = rho0 ≥ 0. No safeguard of any kind.

    The reference a researcher reproduces. In discrete time it diverges under fast link switching
    (docs/notes/adaptive-law.md §3); an agent that loses all its links gets u = 0 and drifts on its last velocity.
    """

    name: ClassVar[str] = "paper"
    PARAMS: ClassVar[tuple[Field, ...]] = (GAIN, M, _rho0_field(1.0), SUBSTEP)
    gain: tuple[float, float] = DEFAULT_GAIN
    rho0: float = 1.0
    substep_s: float = DEFAULT_SUBSTEP_S

    def __post_init__(self) -> None:
        _check_gain(self.gain)
        _check_nonneg(rho0=self.rho0, substep_s=self.substep_s)

    def _update1(self, x1: Num, x2: Num, rho: Num, t: Terms, dt: float, ops: Ops) -> tuple[Num, Num, Num, Num]:
        k1, k2 = self.gain
        v = (t.n1 + t.p1) * k1 + (t.n2 + t.p2) * k2
        u = -rho * v
        return (*propagate(x1, x2, u, dt), rho + dt * v * v, u)

    def _substeps_float(self, x1: float, x2: float, rho: float, z1: float, z2: float, s: float, h: float, n: int
                        ) -> tuple[float, float, float, float]:
        k1, k2 = self.gain
        a1, a2 = x1, x2
        u_sum = 0.0
        for _ in range(n):
            v = (z1 + s * (x1 - a1) + 0.0) * k1 + (z2 + s * (x2 - a2) + 0.0) * k2
            u = -rho * v
            x1, x2, rho = x1 + h * x2 + 0.5 * h * h * u, x2 + h * u, rho + h * v * v
            u_sum = u_sum + u
        return x1, x2, rho, u_sum / n


@dataclass(frozen=True)
class SafeguardedLaw(_GainLaw):
    """Eq. (29) with four safeguards (docs/notes/adaptive-law.md §3); the default law.

    1. ζ̄_i is divided by the local weight sum s_i = Σ_j a_ij + ι_i when s_i > 0, so the eigenvalues
       of the normalized L̄ lie in (0, 2] whatever the degree, weights and graph size: the sampled
       loop's gain no longer grows with the number of links.
    2. ρ ≤ ρ_max = rho_cap_c/(k2·dt): sampled stability needs roughly ρ·λmax·k2·dt < 2, and with
       λmax ≤ 2 the default c = 0.5 keeps that product ≤ 1 (a factor 2 of margin). Without the cap a
       link coming back makes ζ̄ jump, ρ jumps with it, and the loop goes unstable.
    3. Dead-zone: ρ̇ = max(0, |v| − deadzone)² (continuous at the edge, ≈ v² for large v). ρ̇ ≥ 0
       otherwise integrates every persistent disagreement and all noise. The default 0.05 pu/s²
       corresponds to a normalized disagreement of 0.05/k1 ≈ 8e-4 pu in x1 or 0.05/k2 ≈ 4e-3 pu/s
       in x2 at the default gain; size it above the noise of the channel (one too small does not help).
    4. An agent with s_i = 0 (no live link, not pinned) applies u = −k_d·x2 (k_d = `damping`,
       default k2 = 12 s⁻¹, a time constant of 1/k2 ≈ 83 ms) and holds ρ. With u = 0 it would drift
       on its last velocity, with u frozen it would run away.
    5. Sampled data: within a control period dt the law steps its own reference model n = ceil(dt/substep_s)
       times at h = dt/n (exact zero-order-hold steps of the double integrator, the neighbours' samples and the
       reference held as the channel holds them), and the cap, the damping check and ρ's update use h. A 20 ms
       controller then has the internal dynamics of a 1 ms one and only hears and acts at dt; the cap no longer
       shrinks as 1/dt (docs/notes/adaptive-law.md, "Control periods"). At dt ≤ substep_s it is the one-step law.
    rho0 defaults to 10 (docs/notes/adaptive-law.md §3): fast from the first step, and below ρ_max = 41.7 at h = 1 ms.
    """

    name: ClassVar[str] = "safeguarded"
    PARAMS: ClassVar[tuple[Field, ...]] = (
        GAIN, M, _rho0_field(10.0),
        Field("rho_cap_c", float, "", "ρ ≤ rho_cap_c/(k2·h), h the law's own step", default=0.5, **_POS),
        Field("deadzone", float, "pu/s²", "adaptation dead-zone on |BᵀPζ̄|", default=0.05, lo=0),
        Field("damping", float, "1/s", "k_d of u = −k_d·x2 when isolated; if absent, k2", default=None, lo=0),
        SUBSTEP)
    gain: tuple[float, float] = DEFAULT_GAIN
    rho0: float = 10.0
    rho_cap_c: float = 0.5
    deadzone: float = 0.05
    damping: float | None = None
    substep_s: float = DEFAULT_SUBSTEP_S

    def __post_init__(self) -> None:
        _check_gain(self.gain)
        _check_nonneg(rho0=self.rho0, deadzone=self.deadzone, substep_s=self.substep_s)
        _check_pos(rho_cap_c=self.rho_cap_c)
        if self.damping is not None:
            _check_nonneg(damping=self.damping)

    @property
    def k_d(self) -> float:
        """Local damping gain when isolated, s⁻¹."""
        return self.gain[1] if self.damping is None else self.damping

    def rho_max(self, dt: float) -> float:
        """The cap on ρ at control period dt (s): rho_cap_c/(k2·h), h = dt/substeps(dt) the law's own step."""
        dt = check_dt(dt)
        return self.rho_cap_c / (self.gain[1] * (dt / self.substeps(dt)))

    def _update1(self, x1: Num, x2: Num, rho: Num, t: Terms, dt: float, ops: Ops) -> tuple[Num, Num, Num, Num]:
        k1, k2 = self.gain
        cap = self.rho_cap_c / (k2 * dt)  # rho_max(dt), dt checked by the caller
        linked = t.s > 0.0
        sn = ops.where(linked, t.s, 1.0)
        v = (t.n1 + t.p1) / sn * k1 + (t.n2 + t.p2) / sn * k2
        r = ops.minimum(rho, cap)
        u = ops.where(linked, -r * v, -self.k_d * x2)
        d = ops.maximum(0.0, abs(v) - self.deadzone)
        rho_dot = ops.where(linked, d * d, 0.0)
        return (*propagate(x1, x2, u, dt), ops.minimum(r + dt * rho_dot, cap), u)

    def _substeps_float(self, x1: float, x2: float, rho: float, z1: float, z2: float, s: float, h: float, n: int
                        ) -> tuple[float, float, float, float]:
        k1, k2 = self.gain
        cap = self.rho_cap_c / (k2 * h)
        linked = s > 0.0
        sn = s if linked else 1.0
        k_d, dz = self.k_d, self.deadzone
        a1, a2 = x1, x2
        u_sum = 0.0
        for _ in range(n):
            v = (z1 + s * (x1 - a1) + 0.0) / sn * k1 + (z2 + s * (x2 - a2) + 0.0) / sn * k2
            r = rho if (rho <= cap or rho != rho) else cap  # Ops.minimum: NaN propagates
            if linked:
                u = -r * v
                d = abs(v) - dz
                d = 0.0 if d <= 0.0 else d  # Ops.maximum(0.0, d): NaN stays
                rho_dot = d * d
            else:
                u = -k_d * x2
                rho_dot = 0.0
            x1, x2 = x1 + h * x2 + 0.5 * h * h * u, x2 + h * u
            rho = r + h * rho_dot
            rho = rho if (rho <= cap or rho != rho) else cap
            u_sum = u_sum + u
        return x1, x2, rho, u_sum / n

    def check(self, dt: float) -> list[str]:
        problems = []
        h = dt / self.substeps(dt)
        if self.k_d * h >= 2.0:
            problems.append(
                f"damping k_d·h = {self.k_d * h:g} ≥ 2: an isolated agent's x2 would diverge; "
                "lower damping or dt"
            )
        if self.rho0 > self.rho_max(dt):
            problems.append(f"rho0 = {self.rho0:g} > ρ_max = {self.rho_max(dt):g} at dt = {dt:g} s: capped")
        return problems


@dataclass(frozen=True)
class FixedGainLaw(_GainLaw):
    """Linear consensus on the same information: u = −k·BᵀPζ̄ (k dimensionless, no adaptation).

    With `normalize` (default) ζ̄ is divided by the local weight sum like the safeguarded law, and an
    agent with no link and no pinning gets u = 0. The state's ρ reports k.
    Default k = 20: on the paper's ring with one leader the slowest normalized mode (λ ≈ 0.087) gets
    c = kλ ≈ 1.7, about critically damped for K = [60, 12]; k·2·k2·h = 0.48 at h = 1 ms.
    """

    name: ClassVar[str] = "fixed"
    PARAMS: ClassVar[tuple[Field, ...]] = (
        GAIN, M, Field("k", float, "", "the constant gain k of u = −k·BᵀPζ̄", default=20.0, **_POS),
        Field("normalize", bool, "", "divide ζ̄ by the local weight sum", default=True), SUBSTEP)
    gain: tuple[float, float] = DEFAULT_GAIN
    k: float = 20.0
    normalize: bool = True
    substep_s: float = DEFAULT_SUBSTEP_S

    def __post_init__(self) -> None:
        _check_gain(self.gain)
        _check_nonneg(k=self.k, substep_s=self.substep_s)

    def _rho0(self) -> float:
        return self.k

    def _update1(self, x1: Num, x2: Num, rho: Num, t: Terms, dt: float, ops: Ops) -> tuple[Num, Num, Num, Num]:
        k1, k2 = self.gain
        z1, z2 = t.n1 + t.p1, t.n2 + t.p2
        if self.normalize:
            sn = ops.where(t.s > 0.0, t.s, 1.0)
            z1, z2 = z1 / sn, z2 / sn
        u = -self.k * (z1 * k1 + z2 * k2)
        return (*propagate(x1, x2, u, dt), ops.full(x1, self.k), u)

    def _substeps_float(self, x1: float, x2: float, rho: float, z1: float, z2: float, s: float, h: float, n: int
                        ) -> tuple[float, float, float, float]:
        k1, k2 = self.gain
        sn = (s if s > 0.0 else 1.0) if self.normalize else None
        a1, a2 = x1, x2
        u_sum = 0.0
        for _ in range(n):
            w1, w2 = z1 + s * (x1 - a1) + 0.0, z2 + s * (x2 - a2) + 0.0
            if sn is not None:
                w1, w2 = w1 / sn, w2 / sn
            u = -self.k * (w1 * k1 + w2 * k2)
            x1, x2 = x1 + h * x2 + 0.5 * h * h * u, x2 + h * u
            u_sum = u_sum + u
        return x1, x2, self.k, u_sum / n

    def check(self, dt: float) -> list[str]:
        h = dt / self.substeps(dt)
        if self.normalize and 2.0 * self.k * self.gain[1] * h >= 2.0:
            product = 2.0 * self.k * self.gain[1] * h
            return [f"k·λmax·k2·h = {product:g} ≥ 2 (λmax = 2, h = {h:g} s the law's step): may be unstable; lower k, "
                    "controller.params.substep_s or dt"]
        return []


@dataclass(frozen=True)
class DapiLaw(LawBase):
    """Distributed-averaging integral control after Simpson-Porco et al. 2015 (paper ref. [6]).

    Their voltage DAPI gives each unit one integrator driven by the disagreement of normalized
    reactive powers with its neighbours and by a local voltage error. Here the same structure acts
    on the normalized reactive-power reference x1 = ΔQ/α (first-order, not the paper's double
    integrator), with the leader's pinning to x1_ref (from its PI on the pilot voltage) in place of
    the local voltage error:

        ẋ1_i = −k_a Σ_j a_ij (x1_i − x1_j) − k_p ι_i (x1_i − x1_ref),     x2_i ≡ ẋ1_i.

    Forward Euler: r = the right-hand side at the old state, x1 += dt·r, x2 = r. u and ρ are 0
    (there is no second-order input and nothing adapts). No normalization: the sampled loop needs
    dt·max(k_a, k_p)·λmax(L̄) < 2. Defaults k_a = k_p = 20 s⁻¹ (ring of four: slowest mode
    20·0.186 ≈ 3.7 s⁻¹, settling ≈ 1 s).
    """

    name: ClassVar[str] = "dapi"
    PARAMS: ClassVar[tuple[Field, ...]] = (
        Field("k_a", float, "1/s", "consensus gain", default=20.0, **_POS),
        Field("k_p", float, "1/s", "pinning gain", default=20.0, **_POS))
    k_a: float = 20.0
    k_p: float = 20.0

    def __post_init__(self) -> None:
        _check_nonneg(k_a=self.k_a, k_p=self.k_p)

    def _update1(self, x1: Num, x2: Num, rho: Num, t: Terms, dt: float, ops: Ops) -> tuple[Num, Num, Num, Num]:
        r = -self.k_a * t.n1 - self.k_p * t.p1
        return x1 + dt * r, r, ops.full(x1, 0.0), ops.full(x1, 0.0)


@dataclass(frozen=True)
class DroopOnly(LawBase):
    """No secondary control: x stays 0, u = 0, ρ = 0; the caller keeps V_n at V_n0 (`secondary` False)."""

    name: ClassVar[str] = "droop"
    secondary: ClassVar[bool] = False

    def _update1(self, x1: Num, x2: Num, rho: Num, t: Terms, dt: float, ops: Ops) -> tuple[Num, Num, Num, Num]:
        zero = ops.full(x1, 0.0)
        return zero, zero, zero, zero


LAWS: dict[str, type[LawBase]] = {
    cls.name: cls for cls in (PaperLaw, SafeguardedLaw, FixedGainLaw, DapiLaw, DroopOnly)
}
"""Every law by its scenario name: paper, safeguarded, fixed, dapi, droop."""
