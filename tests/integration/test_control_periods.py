"""A controller designed for its sampling period: the same scenario at a 1 ms and at a 10-20 ms control period
gives the same behaviour, within the tolerances docs/notes/adaptive-law.md ("Control periods") states and its table
shows for every shipped paper scenario: settling within 10 % or two control periods plus one trace period;
spread, pilot error and overshoot within 10 % or 0.05 percentage points, whichever is larger; every expectation
passing. A subset of that table, in-process, with messages every max(dt, 10 ms) and a trace row every 20 ms."""

from __future__ import annotations

from pathlib import Path

import pytest

from voltswarm.engines import RunControl, inprocess
from voltswarm.scenario.plan import load_plan

ROOT = Path(__file__).resolve().parents[2]
TRACE_S = 0.02
# stress-8 on a network whose events fall on every period's grid: no graph redraws (its 5-50 ms dwells are shorter
# than a 20 ms controller samples), one 60 ms delay (a whole number of periods), no loss or weight noise, and
# messages every 20 ms in both runs (docs/notes/adaptive-law.md, 6: what the period changes in the stress scenarios)
ON_THE_GRID = ("network.events=[]", "network.delay_s=0.06", "network.delay_max_s=0.06", "network.loss=0",
               "network.weight_noise_pct=0", "controller.comm_period_s=0.02")
CASES = [("paper-s2", 0.01, (), ""), ("paper-s3", 0.01, (), ""), ("paper-s2-delay-100", 0.02, (), ""),
         ("paper-s4-delay-100", 0.02, (), ""),
         # at 20 ms the control cannot start at 0.55 s but at 0.56 s: from the same instant, paper-s2 keeps it too
         ("paper-s2", 0.02, ("controller.activation_s=0.56",), "-from-0.56s"),
         ("stress-8", 0.02, ON_THE_GRID, "-network-on-the-grid")]


def _metrics(name: str, dt: float, sets: tuple[str, ...] = ()) -> tuple[bool, dict[str, float | None]]:
    plan = load_plan(ROOT / f"scenarios/{name}.toml", [f"controller.control_period_s={dt}",
                                                        f"scenario.trace_period_s={TRACE_S}", *sets])
    s = inprocess.run(plan, [], RunControl())
    m = s.metrics
    return s.passed, {"settling_s": m.settling_s, "v_pilot_error_pct": m.v_pilot_error_pct,
                      "sharing_spread_pct": m.sharing_spread_pct, "overshoot_pct": m.overshoot_pct}


@pytest.mark.parametrize(("name", "dt", "sets"), [c[:3] for c in CASES],
                         ids=[f"{n}-{round(d * 1e3)}ms{tag}" for n, d, _, tag in CASES])
def test_a_longer_control_period_keeps_the_1ms_behaviour(name: str, dt: float, sets: tuple[str, ...]) -> None:
    ok_ref, ref = _metrics(name, 0.001, sets)
    ok, got = _metrics(name, dt, sets)
    assert ok_ref and ok, (ref, got)
    s0, s1 = ref["settling_s"], got["settling_s"]
    assert s0 is not None and s1 is not None
    assert abs(s1 - s0) <= max(0.1 * s0, 2 * dt + TRACE_S) + 1e-9, (s0, s1)
    for key in ("v_pilot_error_pct", "sharing_spread_pct", "overshoot_pct"):
        a, b = ref[key], got[key]
        assert a is not None and b is not None
        assert abs(b - a) <= max(0.1 * abs(a), 0.05) + 1e-12, (key, a, b)


def test_without_its_own_steps_the_law_does_not_keep_it() -> None:
    """The same law as one step per control period (controller.params.substep_s = 0, the design before) at 20 ms:
    paper-s2's spread and band fail, as they did, so the test above measures the design and not the scenario."""
    plan = load_plan(ROOT / "scenarios/paper-s2.toml", ["controller.control_period_s=0.02", "controller.params.substep_s=0",
                                                        f"scenario.trace_period_s={TRACE_S}"])
    s = inprocess.run(plan, [], RunControl())
    assert not s.passed and s.metrics.sharing_spread_pct is not None and s.metrics.sharing_spread_pct > 10.0
