"""The leader-loop analysis (`voltswarm.analysis.loop`) on plants whose margins are known in closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest

from voltswarm.analysis.loop import Response, assess

DT = 1e-3


def lag(gain: float, tau_s: float, dead_s: float = 0.0, window_s: float = 20.0) -> Response:
    """The step response of gain·e^(−s·dead)/(1 + s·tau) sampled at the end of each step."""
    t = np.arange(1, round(window_s / DT) + 1) * DT
    y = np.where(t > dead_s, gain * (1.0 - np.exp(-(t - dead_s) / tau_s)), 0.0)
    return Response(0.0, DT, y)


def analytic(gain: float, tau_s: float, dead_s: float, kp: float) -> tuple[float, float]:
    """(ω_c rad/s, PM °) of kp·gain·e^(−s·dead)/(1 + s·tau): |L| = 1 at ω_c = √((kp·gain)² − 1)/tau."""
    wc = math.sqrt((kp * gain) ** 2 - 1.0) / tau_s
    return wc, 180.0 - math.degrees(math.atan(wc * tau_s) + wc * dead_s)


@pytest.mark.parametrize("dead_s", [0.0, 0.05])
def test_crossover_and_phase_margin_of_a_first_order_lag(dead_s):
    r = lag(10.0, 1.0, dead_s)
    res = assess(r, 1.0, 0.0)
    wc, pm = analytic(10.0, 1.0, dead_s, 1.0)
    assert res.dc_gain == pytest.approx(10.0, rel=1e-3)
    assert res.settled
    assert res.crossover_rad_s == pytest.approx(wc, rel=0.01)
    # the samples at the end of each step put half a step of extra lag in: ω_c·dt/2 ≈ 0.3°
    assert res.phase_margin_deg == pytest.approx(pm, abs=1.0)
    assert res.leader_delay_margin_s == pytest.approx(math.radians(res.phase_margin_deg) / res.crossover_rad_s)
    assert res.verdict == "holds"


def test_a_loop_with_negative_phase_margin_oscillates_and_one_with_margin_holds():
    # 10/(1 + s) behind 0.2 s of dead time: ω_c ≈ 9.95 rad/s, PM = 95.7° − 114° < 0
    assert analytic(10.0, 1.0, 0.2, 1.0)[1] < 0
    bad = assess(lag(10.0, 1.0, 0.2), 1.0, 0.0)
    assert bad.phase_margin_deg is not None and bad.phase_margin_deg < 0 and bad.verdict == "oscillates"
    # an integral alone, ki = 0.1: |L| = 1 where ω²(1 + ω²) = 1, ω_c = 0.786 rad/s; PM = 90° − atan(ω_c) − 0.2·ω_c
    good = assess(lag(10.0, 1.0, 0.2), 0.0, 0.1)
    wc = math.sqrt((math.sqrt(5.0) - 1.0) / 2.0)
    assert good.crossover_rad_s == pytest.approx(wc, rel=0.01)
    assert good.phase_margin_deg == pytest.approx(90.0 - math.degrees(math.atan(wc) + 0.2 * wc), abs=1.0)
    assert good.verdict == "holds"


def test_the_rest_of_a_slow_response_is_fitted_and_a_growing_one_is_not_settled():
    r = lag(10.0, 6.0, window_s=15.0)  # at the window's end still 8 % short of its final value
    assert r.step[-1] < 9.3
    assert r.dc_gain == pytest.approx(10.0, rel=0.01) and r.settled
    t = np.arange(1, 15001) * DT
    growing = Response(0.0, DT, np.sin(2.0 * t) * np.exp(0.2 * t))
    assert not growing.settled
