"""The soak's windows judge the samples they get, and skip what cannot be judged."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from voltswarm.results.metrics import Sample
from voltswarm.scenario.plan import load_plan
from voltswarm.soak.windows import Judging, WindowJudge

ROOT = Path(__file__).resolve().parents[2]


def test_a_plant_row_lost_on_the_way_is_not_judged_as_a_pilot_voltage_off_its_band():
    """A trace row whose plant values were lost (nan: `lost_rows` has the plant's) is neither a failure of the band
    nor a judged sample; the rows around it are judged as ever, and one off the band still fails."""
    plan = load_plan(ROOT / "scenarios/paper-s2.toml")
    j = Judging.of(plan, window_s=plan.planned_s, judge_from_s=0.0, grace_s=0.0, rejoin_tol_pct=1.0, rejoin_max_s=1.0)
    assert j.band_pct is not None
    judge = WindowJudge(plan, j)
    judge.planned = []  # no disturbance: every sample is judged
    n, e = len(plan.ids), plan.links.n_edges
    ones = np.ones(n)

    def sample(k: int, v_pilot: float) -> Sample:
        return Sample(k, k * plan.dt, v_pilot, 0.0, ones, ones * 0, ones, ones, ones, ones, ones, np.ones(e, bool))

    for k, v in enumerate([1.0, 1.0, math.nan, 1.0]):
        judge.on_sample(sample(k, v))
    w = judge.cur
    assert w.judged == 3 and w.failures == [] and w.pilot_dev_max_pct == 0.0
    judge.on_sample(sample(4, 1.0 + 2 * j.band_pct / 100))
    assert w.judged == 4 and len(w.failures) == 1 and "pilot voltage" in w.failures[0]


def test_a_window_that_missed_most_of_its_deadlines_is_not_judged_whatever_its_samples_say():
    """A window in which the machine did not run the swarm in real time (more than half the deadlines missed) is
    neither held nor failed: its samples judged set points that mostly came too late."""
    from voltswarm.soak.windows import Window

    w = Window(0, 0.0, 10.0, samples=100, judged=100, slots=1000, deadline_misses=10)
    assert w.status == "pass" and not w.overloaded
    w.failures.append("pilot voltage 3 % off V_ref at 5.000 s (limit ±0.5 %)")
    assert w.status == "fail"
    over = Window(1, 10.0, 20.0, samples=100, judged=100, slots=1000, deadline_misses=600)
    assert over.overloaded and over.status == "not judged"
    over.failures.append("pilot voltage 3 % off V_ref at 15.000 s (limit ±0.5 %)")
    assert over.status == "not judged" and over.to_json()["status"] == "not judged"
