"""The leader's loop, linearized: identify G_τ, the pilot voltage's response to the leader's reference, and
judge the leader's PI on it.

    voltswarm loop SCENARIO [--set KEY=VALUE ...] [--delays 0,0.05,0.1,0.2] [--kp 0.2,1,3] [--ki 0.5]
                   [--settle 15] [--window 15] [--json]

For each link delay τ (`network.delay_s = τ` on every link, `network.delay_max_s = 0`, no network events), the
scenario runs on the in-process engine for --settle s with its own controller, to an operating point. Then
every leader's PI is opened: its output x1_ref is held where it is, in two copies of the run, one of which
steps it by δ = 0.001 pu. The difference of their pilot voltages over --window s, divided by δ, is the step
response of G_τ (pu of voltage per pu of x1): consensus, trackers, inverters and island, with the leader's
loop open and every other loop closed. The pilot voltage the leader uses at step k is the one measured at
the end of step k − 1, so one step of delay is part of G_τ.

For each PI (kp, ki) of the --kp and --ki lists, with L = (kp + ki/s)·G_τ:
- crossover ω_c (rad/s): the lowest frequency at which |L| falls through 1; phase margin PM (°) there;
  PM/ω_c (s): the delay the leader's own measurement could take on top before the loop loses its margin;
- verdict: the linear closed loop (the PI in discrete time on the identified response) simulated for 40 s
  after a step disturbance of the pilot voltage: "holds" when its error moves by less than 0.1 % of the step
  over the last 10 s, "slow" when it moves more but less than over the 10 s before, else "oscillates".
The step response's rest after the window is fitted as a decaying exponential to its last 2 s (and added to
both); G_τ is settled when it decays monotonically there. When it does not (it still oscillates, or grows:
the inner loops may have lost their margin at τ, or the window is too short for them), there is no verdict.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import sys
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from voltswarm.analysis import workers
from voltswarm.errors import ScenarioError

F64 = NDArray[np.float64]
DELTA = 1e-3  # pu of x1: the identification step (small against the x1 of the operating point's ≈ 0.01)


@dataclass(frozen=True)
class Response:
    """The step response of G_τ at link delay delay_s: pilot voltage change per pu of x1_ref step (pu/pu)
    at the end of steps 1, 2, ... of dt (s) after the step."""

    delay_s: float
    dt: float
    step: F64

    @property
    def tail(self) -> tuple[float, float] | None:
        """(A pu/pu, T s): the rest of the step response after the window as y(∞) − A·e^(−t/T), fitted to its
        slope over the last 2 s; None when the response is not decaying there (G_τ does not settle)."""
        k2 = round(2.0 / self.dt)
        d = np.diff(self.step[-k2 - 2:])
        if np.any(d > 0.0) and np.any(d < 0.0):  # it still turns: no decaying exponential
            return None
        slope_end = float(self.step[-1] - self.step[-2]) / self.dt
        slope_before = float(self.step[-k2] - self.step[-k2 - 1]) / self.dt
        if slope_end == 0.0:
            return 0.0, 1.0
        ratio = slope_end / slope_before if slope_before != 0.0 else math.inf
        if not 0.0 < ratio < 1.0:
            return None
        tau = -2.0 / math.log(ratio)
        return slope_end * tau, tau

    @property
    def settled(self) -> bool:
        """Whether G_τ settles: its step response decays towards a final value within a minute."""
        t = self.tail
        return t is not None and t[1] <= 60.0

    @property
    def dc_gain(self) -> float:
        """G_τ(0) in pu/pu: the end of the window plus the fitted rest."""
        t = self.tail
        return float(self.step[-1]) + (t[0] if t is not None else 0.0)


@dataclass(frozen=True)
class LoopResult:
    """One PI on one G_τ (see the module docstring): rad/s, degrees, s."""

    delay_s: float
    kp: float
    ki: float
    dc_gain: float
    settled: bool
    crossover_rad_s: float | None
    phase_margin_deg: float | None
    leader_delay_margin_s: float | None
    verdict: str  # holds, slow or oscillates (the linear closed loop)


def analysis_overrides(overrides: tuple[str, ...], delay_s: float, settle_s: float, window_s: float) -> list[str]:
    """The scenario as the identification runs it: delay_s (s) on every link, no network events, no expectations."""
    return [*overrides, f"network.delay_s={delay_s!r}", "network.delay_max_s=0.0", "network.events=[]",
            f"scenario.duration_s={settle_s + window_s + 1.0!r}", "expect=[]"]


def identify(path: Path, overrides: tuple[str, ...], delay_s: float, settle_s: float, window_s: float) -> Response:
    """G_τ's step response at link delay delay_s (s), identified as the module docstring says."""
    from voltswarm.agents.leader import ReferenceProfile
    from voltswarm.engines.inprocess import Simulation
    from voltswarm.scenario.plan import load_plan

    plan = load_plan(path, analysis_overrides(overrides, delay_s, settle_s, window_s))
    dt = plan.dt
    n0, n = round(settle_s / dt), round(window_s / dt)
    sim = Simulation(plan)
    for _ in range(n0):
        sim.step()
    pilot = []
    for d in (0.0, DELTA):
        s = copy.deepcopy(sim)
        group = s.group()
        for i in plan.leaders:  # the PI opened: x1_ref held, then stepped by d at step n0
            xr = float(group.x1_ref[i])
            ref = ReferenceProfile("profile", times_s=(0.0, (n0 - 0.5) * dt, (n0 - 0.25) * dt, (n0 + n + 1) * dt),
                                   values=(xr, xr, xr + d, xr + d))
            group.configs[i] = replace(group.configs[i], reference=ref)
        v = np.empty(n)
        for j in range(n):
            s.step()
            v[j] = s.v_pilot_pu
        pilot.append(v)
    return Response(delay_s, dt, (pilot[1] - pilot[0]) / DELTA)


def frequency_response(r: Response, n_fft: int = 1 << 19) -> tuple[F64, NDArray[np.complex128]]:
    """(ω in rad/s, G_τ(jω)) up to the Nyquist frequency π/dt, from the step response and its fitted rest."""
    g = np.diff(np.concatenate([[0.0], r.step]))  # the response to a unit pulse of one step
    n_fft = max(n_fft, 1 << math.ceil(math.log2(2 * g.size)))
    w = (2.0 * np.pi * np.fft.rfftfreq(n_fft, r.dt)[1:]).astype(np.float64)
    gw: NDArray[np.complex128] = np.fft.rfft(g, n_fft)[1:]
    a, tau = r.tail or (0.0, 1.0)  # the rest: a first-order lag of gain a and time constant tau after the window
    return w, gw + a * np.exp(-1j * w * g.size * r.dt) / (1.0 + 1j * w * tau)


def _closed_loop(r: Response, kp: float, ki: float, horizon_s: float = 40.0) -> str:
    """The linear closed loop after a unit step disturbance of the pilot voltage: "holds" (its error moves by less
    than 1e-3 over the last 10 s), "slow" (more, but less than over the 10 s before) or "oscillates"."""
    g = np.diff(np.concatenate([[0.0], r.step]))
    n, m = round(horizon_s / r.dt), g.size
    a, tau = r.tail or (0.0, 1.0)
    decay = math.exp(-r.dt / tau)
    rev = g[::-1]
    x = np.zeros(n + m)  # x1_ref history, m zeros of padding in front
    e = np.zeros(n)
    integral = rest = 0.0
    for k in range(n):
        rest = decay * rest + (1.0 - decay) * a * x[k]  # the fitted rest, fed by x from m steps ago
        v = 1.0 + float(rev @ x[k:k + m]) + rest  # the pilot voltage deviation at the end of step k − 1
        e[k] = -v
        integral += r.dt * ki * e[k]
        x[m + k] = kp * e[k] + integral
    w10 = round(10.0 / r.dt)
    late, before = float(np.ptp(e[-w10:])), float(np.ptp(e[-2 * w10:-w10]))  # how much it still moves
    if not math.isfinite(late):
        return "oscillates"
    return "holds" if late < 1e-3 else ("slow" if late < 0.9 * before else "oscillates")


def assess(r: Response, kp: float, ki: float) -> LoopResult:
    """The PI (kp in pu/pu, ki in 1/s) on G_τ: crossover, phase margin, delay margin and verdict."""
    w, gw = frequency_response(r)
    lw = (kp + ki / (1j * w)) * gw
    mag = np.abs(lw)
    down = np.flatnonzero((mag[:-1] >= 1.0) & (mag[1:] < 1.0))
    wc = pm = dm = None
    if down.size:
        i = int(down[0])
        wc = float(w[i])
        pm = float(math.degrees(np.angle(-lw[i])))  # the angle from −1 to L(jω_c): 180° + ∠L, wrapped
        dm = math.radians(pm) / wc if pm > 0 else 0.0
    return LoopResult(r.delay_s, kp, ki, r.dc_gain, r.settled, wc, pm, dm, _closed_loop(r, kp, ki))


def _analyse(path: Path, overrides: tuple[str, ...], delay_s: float, settle_s: float, window_s: float,
             gains: list[tuple[float, float]]) -> list[LoopResult]:
    r = identify(path, overrides, delay_s, settle_s, window_s)
    return [assess(r, kp, ki) for kp, ki in gains]


def _floats(text: str, what: str) -> list[float]:
    try:
        vals = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        vals = []
    if not vals or not all(math.isfinite(v) and v >= 0 for v in vals):
        raise ScenarioError(what, f"{text!r}: give numbers ≥ 0 separated by commas (for example 0,0.05,0.1)")
    return vals




def build_parser(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    p.add_argument("scenario", metavar="SCENARIO", type=Path, help="a grid scenario .toml file with a leader")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario key (repeatable); the operating point is reached with its controller")
    p.add_argument("--delays", default="0,0.02,0.05,0.1,0.2", metavar="S,S,...",
                   help="link delays to identify G_τ at (default 0,0.02,0.05,0.1,0.2 s)")
    p.add_argument("--kp", default=None, metavar="K,K,...", help="leader kp values to judge (default: the scenario's)")
    p.add_argument("--ki", default=None, metavar="K,K,...", help="leader ki values to judge (default: the scenario's)")
    p.add_argument("--settle", type=float, default=15.0, metavar="S", help="time to the operating point (default 15 s)")
    p.add_argument("--window", type=float, default=15.0, metavar="S", help="length of the step response (default 15 s)")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    return p


def main(args: argparse.Namespace) -> int:
    from voltswarm.scenario.plan import load_plan

    if not (args.settle > 0 and args.window >= 2.0):
        print("error: loop needs --settle > 0 and --window ≥ 2 s", file=sys.stderr)
        return 2
    delays = _floats(args.delays, "--delays")
    base = tuple(args.overrides)
    plan = load_plan(args.scenario, analysis_overrides(base, max(delays), args.settle, args.window))  # bad input first
    if plan.grid is None or not plan.leaders:
        raise ScenarioError(str(args.scenario), "loop analyses the leader's PI on the pilot voltage: it needs a grid "
                            "scenario with at least one leader (agents.N.leader = true)")
    leader = plan.agents[plan.leaders[0]].controller.leader
    assert leader is not None  # a grid leader runs a PI
    kps = _floats(args.kp, "--kp") if args.kp is not None else [leader.kp]
    kis = _floats(args.ki, "--ki") if args.ki is not None else [leader.ki]
    gains = [(kp, ki) for kp in kps for ki in kis]
    jobs = [(args.scenario, base, d, args.settle, args.window, gains) for d in delays]
    results = [r for rs in workers.starmap(_analyse, jobs) for r in rs]
    if args.json:
        print(json.dumps([asdict(r) for r in results], indent=2))
        return 0
    print(f"the leader's loop of {args.scenario}, linearized at its operating point (G_τ identified with the "
          f"leader's PI open, {args.window:g} s step responses)")
    print(f"{'τ (ms)':>7} {'G_τ(0)':>7} {'kp':>5} {'ki':>5} {'ω_c rad/s':>9} {'PM °':>6} {'PM/ω_c ms':>9}  linear loop")
    for r in results:
        wc = f"{r.crossover_rad_s:9.2f}" if r.crossover_rad_s is not None else f"{'–':>9}"
        pm = f"{r.phase_margin_deg:6.0f}" if r.phase_margin_deg is not None else f"{'–':>6}"
        dm = f"{r.leader_delay_margin_s * 1e3:9.0f}" if r.leader_delay_margin_s is not None else f"{'–':>9}"
        verdict = r.verdict if r.settled else "no verdict: G_τ still turns at the end of the window (a longer --window?)"
        print(f"{r.delay_s * 1e3:7.0f} {r.dc_gain:7.1f} {r.kp:5g} {r.ki:5g} {wc} {pm} {dm}  {verdict}")
    return 0
