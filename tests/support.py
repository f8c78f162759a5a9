"""What the tests share: `voltswarm` called in this process, and a real-time test's calibration of the machine.

`cli(...)` runs the command line in-process (`voltswarm.commands.cli.main`), so that an option or exit-code check
costs no interpreter start; `program(...)` runs it as a real process, for what only a process shows (signals, the
entry point, a fresh interpreter's imports).
"""

from __future__ import annotations

import contextlib
import io
import os
import signal
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"


def cli(*args: str, cwd: Path | str | None = None) -> subprocess.CompletedProcess[str]:
    """`voltswarm ARGS` in this process: its exit status and what it printed, as `subprocess.run` gives them. The
    signal handlers and working directory it changes are put back."""
    from voltswarm.commands.cli import main

    out, err = io.StringIO(), io.StringIO()
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    here = os.getcwd()
    try:
        if cwd is not None:
            os.chdir(cwd)
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main(list(args))
            except SystemExit as exc:  # argparse: --help, or a usage error
                code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    finally:
        os.chdir(here)
        for s, h in handlers.items():
            signal.signal(s, h)
    return subprocess.CompletedProcess(["voltswarm", *args], code, out.getvalue(), err.getvalue())


def program(*args: str, timeout: float = 600, cwd: Path | str | None = None,
            env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    """`python -m voltswarm ARGS` as a process of its own."""
    return subprocess.run([sys.executable, "-m", "voltswarm", *args], capture_output=True, text=True, timeout=timeout,
                          cwd=cwd, env=env)


CALIBRATION_MISS_PCT = 5.0  # a machine whose bare exchange misses more than this cannot hold the period
CALIBRATION_TRIES = 3  # a busy moment (the other tests of the tier beside, the host) passes: measured again


def calibrate(agents: int, dt: float, comm_every: int, seconds: float = 2.0) -> dict[str, float]:
    """The machine's floor for a real-time test, measured now: the bare zenoh-python exchange of `agents` agents at
    period `dt` (`voltswarm bench realtime`'s baseline), with the scheduling a real-time run gets by default; the
    first of CALIBRATION_TRIES that held the period, else the last, with `tries` the number made."""
    from voltswarm.bench.realtime import bare
    from voltswarm.runtime import rtsched

    for n in range(1, CALIBRATION_TRIES + 1):
        floor = {**bare(agents, seconds, dt, comm_every, rtsched.resolve(rtsched.AUTO, realtime=True)[0]), "tries": n}
        if held(floor):
            break
    return floor


def held(calibration: dict[str, float]) -> bool:
    return calibration["miss_pct"] <= CALIBRATION_MISS_PCT


def not_held(calibration: dict[str, float], what: str) -> str:
    """The skip reason of a real-time test whose calibration shows the machine could not hold the period."""
    steal = f", the host taking {calibration['steal_pct']:.0f} % of the CPU" if "steal_pct" in calibration else ""
    return (f"{what}: not judged: the machine could not hold the period now; its bare exchange missed "
            f"{calibration['miss_pct']:.1f} % of its deadlines (more than {CALIBRATION_MISS_PCT:g} %) in the last of "
            f"{calibration.get('tries', 1):.0f} tries, set point p99 {calibration['sp_p99_us']:.0f} µs{steal}")


CPU_BUDGET = 3.0  # an agent's CPU per step at most this many times a bare-exchange agent's: about 1.7 when calm, 2.7
# seen once in CI in a noisy hour; a gross regression fails, a subtler one is for `voltswarm bench` to show.
# ... at the period it was measured at: 1 ms, one law step a period and states every 10th step. At the 10 ms default
# (ten law steps, states and a trace row every step) the agents cost 2.3-2.6 times the bare exchange's: the cost
# issue 26 has still to take out (docs/results/realtime.md), not yet a budget.
BUDGET_DT = 0.001


def agent_cpu_us(summary: dict, dt: float) -> float:
    """A real-time run's CPU per step of its agents' processes (mean over the agents, µs): each one's CPU share of
    the wall clock over its loop times the control period."""
    shares = [v for k, v in summary["timing"]["cpu_share"].items() if k.startswith("agent-")]
    return sum(shares) / len(shares) * dt * 1e6


def within_budget(summary: dict, dt: float, calibration: dict[str, float]) -> tuple[bool, str]:
    """Whether the run's agents cost at most CPU_BUDGET times the calibration's bare agents per step, and the figures."""
    ours, bare = agent_cpu_us(summary, dt), calibration["agent_cpu_us_per_step"]
    return ours <= CPU_BUDGET * bare, f"agents {ours:.0f} µs a step against the bare exchange's {bare:.0f} µs"


# A law that is not in voltswarm: second-order consensus with a saturated input, written as a researcher would
# (its step on floats only: the vectorized path steps it agent by agent).
SATURATED = '''
from dataclasses import dataclass
from typing import ClassVar

from voltswarm.agents.laws import LawBase
from voltswarm.schema import Field


@dataclass(frozen=True)
class Saturated(LawBase):
    """Second-order consensus with a saturated input: u = −sat(k1·ζ̄1 + k2·ζ̄2), |u| ≤ u_max."""

    PARAMS: ClassVar = (Field("k1", float, "1/s²", "position gain", default=60.0, lo=0),
                        Field("k2", float, "1/s", "velocity gain", default=12.0, lo=0),
                        Field("u_max", float, "pu/s²", "bound of the input", default=5.0, lo=0, lo_open=True))
    k1: float = 60.0
    k2: float = 12.0
    u_max: float = 5.0

    def step_one(self, x1, x2, rho, t, dt):
        s = t.s if t.s > 0.0 else 1.0
        v = ((t.n1 + t.p1) * self.k1 + (t.n2 + t.p2) * self.k2) / s
        u = -min(self.u_max, max(-self.u_max, v))
        return x1 + dt * x2 + 0.5 * dt * dt * u, x2 + dt * u, 0.0, u
'''


def plugin_scenario(tmp_path: Path, scenario: str, source: str = SATURATED, module: str = "satlaw",
                     params: str = "u_max = 2.0") -> Path:
    """A copy of a shipped scenario in tmp_path, its law the class in module.py beside it."""
    (tmp_path / f"{module}.py").write_text(source)
    text = (Path(__file__).resolve().parents[1] / "scenarios" / scenario).read_text()
    lines = [f'law = "{module}:Saturated"\nparams = {{ {params} }}' if ln.startswith("law =") else ln
             for ln in text.splitlines() if not ln.startswith("params =")]
    path = tmp_path / scenario
    path.write_text("\n".join(lines) + "\n")
    return path


FAILING = SATURATED + '''

@dataclass(frozen=True)
class Raises(Saturated):
    """Saturated, until its x1 passes 0.02 pu: then a bug."""

    def step_one(self, x1, x2, rho, t, dt):
        if abs(x1) > 0.02:
            raise ZeroDivisionError("a bug of the law")
        return super().step_one(x1, x2, rho, t, dt)


@dataclass(frozen=True)
class Nan(Saturated):
    """Saturated, until its x1 passes 0.02 pu: then NaN."""

    def step_one(self, x1, x2, rho, t, dt):
        out = super().step_one(x1, x2, rho, t, dt)
        return (float("nan"), *out[1:]) if abs(x1) > 0.02 else out
'''
