"""Real-time factor of the plant alone, next to a scipy baseline measured in the same call.

    python -m voltswarm.bench.plant [--case cigre-mv] [--runs 5] [--json]      (or: voltswarm bench plant)

Both integrate the same model (the same compiled right-hand side) with the V_n set points changing
every millisecond (a 1 % sinusoid at 1 Hz): voltswarm's persistent integrator (`Plant.advance`) against
scipy's `solve_ivp` (LSODA, rtol 1e-6) restarted every millisecond, as a naive co-simulation would do.
rtf = simulated seconds / wall seconds, median of `runs` runs each.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # the plant (and numba) load when the bench runs, not when the CLI builds its parser
    from voltswarm.plant.simulator import Plant

DT = 1e-3


def _setpoints(v0: np.ndarray, t: float) -> np.ndarray:
    out: np.ndarray = v0 * (1.0 + 0.01 * np.sin(2.0 * np.pi * t))
    return out


def rtf_plant(plant: Plant, x0: np.ndarray, seconds: float) -> float:
    plant.x[:] = x0
    v0 = plant.u[:, 0].copy()
    steps = round(seconds / DT)
    start = time.perf_counter()
    for k in range(steps):
        plant.advance(DT, v_n=_setpoints(v0, k * DT))
    wall = time.perf_counter() - start
    plant.u[:, 0] = v0
    return seconds / wall


def rtf_baseline(plant: Plant, x0: np.ndarray, seconds: float) -> float:
    from scipy.integrate import solve_ivp

    from voltswarm.plant import model as mdl

    v0 = plant.u[:, 0].copy()
    u = plant.u.copy()
    work = np.zeros(4 * plant.n)

    def f(_t: float, x: np.ndarray) -> np.ndarray:
        dx = np.empty_like(x)
        mdl.rhs(x, dx, plant.par, u, plant.zr, plant.zi, plant.alive, plant.ref, work)
        return dx

    x = x0.copy()
    steps = round(seconds / DT)
    start = time.perf_counter()
    for k in range(steps):
        u[:, 0] = _setpoints(v0, k * DT)
        sol = solve_ivp(f, (k * DT, (k + 1) * DT), x, method="LSODA", rtol=1e-6, atol=1e-6)
        x = sol.y[:, -1]
    wall = time.perf_counter() - start
    return seconds / wall


def run(case: str = "cigre-mv", runs: int = 5, seconds: float = 1.0, baseline_seconds: float = 0.1) -> dict[str, Any]:
    from voltswarm.plant.case import load_case
    from voltswarm.plant.simulator import Plant

    plant = Plant(load_case(case))
    x0 = plant.x.copy()
    rtf_plant(plant, x0, 0.01)  # warm-up (compilation is cached, but first calls still page in)
    rtf_baseline(plant, x0, 0.002)
    ours, base = [], []
    for _ in range(runs):  # interleaved, so drifts of the machine hit both alike
        ours.append(rtf_plant(plant, x0, seconds))
        base.append(rtf_baseline(plant, x0, baseline_seconds))
    rtf, brtf = statistics.median(ours), statistics.median(base)
    return {"case": case, "runs": runs, "dt_s": DT, "h_s": plant.h, "rtf": rtf, "baseline_rtf": brtf,
            "ratio": rtf / brtf, "rtf_runs": ours, "baseline_runs": base,
            "baseline": "scipy solve_ivp LSODA restarted every 1 ms, same compiled RHS"}


def build_parser(parser: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    p = parser or argparse.ArgumentParser(prog="voltswarm bench plant", description=__doc__,
                                          formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--case", default="cigre-mv", help="built-in case name or case file (default cigre-mv)")
    p.add_argument("--runs", type=int, default=5, help="runs per method; the median is reported (default 5)")
    p.add_argument("--seconds", type=float, default=1.0, help="simulated seconds per run of the plant (default 1)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    return p


def main(argv: list[str] | None = None, args: argparse.Namespace | None = None) -> int:
    if args is None:
        args = build_parser().parse_args(argv)
    if args.runs < 1 or not args.seconds > 0:
        print("error: --runs must be ≥ 1 and --seconds > 0", file=sys.stderr)
        return 2
    res = run(args.case, args.runs, args.seconds)
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        print(f"plant {res['case']}: inputs every {DT * 1e3:g} ms, RK4 step {res['h_s'] * 1e6:.1f} µs, "
              f"median of {res['runs']} runs")
        print(f"  voltswarm Plant.advance   rtf {res['rtf']:8.1f}  (simulated s / wall s)")
        print(f"  baseline ({res['baseline']})  rtf {res['baseline_rtf']:8.2f}")
        print(f"  ratio {res['ratio']:.0f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
