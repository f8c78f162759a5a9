"""Laws the plant must obey: droop laws and power balance at steady state, step-size convergence,
agreement with an independent reference solution, events, and the paper's scenario 1 qualitatively."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from voltswarm.plant import model as mdl
from voltswarm.plant.case import Case
from voltswarm.plant.events import IidgTrip, LineSwitch, LoadStep
from voltswarm.plant.simulator import Plant

DT = 1e-3


@pytest.fixture(scope="module")
def cigre_plant(cigre) -> Plant:
    return Plant(cigre)


def test_droop_laws_hold_at_steady_state(cigre_plant: Plant, cigre: Case):
    m = cigre_plant.advance(DT)
    for k, g in enumerate(cigre.iidgs):
        # Q–V droop through an integrating voltage loop: v_od = V_n − m·Q exactly, v_oq = 0
        assert m.v_od[k] == pytest.approx(g.vn_set_v - g.nq_v_per_var * m.q_var[k], abs=1e-6)
        assert abs(m.v_oq[k]) < 1e-6
        # P–ω droop, and every IIDG at one frequency
        assert m.omega[k] == pytest.approx(g.wn_rad_s - g.mp_rad_s_per_w * m.p_w[k], abs=1e-9)
    assert np.ptp(m.omega) < 1e-9
    # the filters have settled: filtered = instantaneous powers
    assert np.allclose(m.p_w, m.p_inst, rtol=1e-9) and np.allclose(m.q_var, m.q_inst, rtol=1e-9)


@pytest.mark.parametrize("name", ["cigre", "pogaku"])
def test_power_balance_at_steady_state(name: str, request):
    """Generation = loads + line losses + coupling losses, recomputed from the case data and the
    plant's measured bus voltages (not from the plant's internals)."""
    case: Case = request.getfixturevalue(name)
    plant = Plant(case)
    m = plant.advance(DT)
    s_base = case.s_base_mva * 1e6
    v = m.v_bus  # pu
    idx = {b.name: k for k, b in enumerate(case.buses)}
    p_load = sum(ld.p_mw * 1e6 * abs(v[idx[ld.bus]]) ** 2 for ld in case.loads if ld.in_service)
    q_load = sum(ld.q_mvar * 1e6 * abs(v[idx[ld.bus]]) ** 2 for ld in case.loads if ld.in_service)
    p_line = q_line = 0.0
    for ln in case.lines:
        if not ln.in_service:
            continue
        vb = case.buses[idx[ln.from_bus]].vn_kv * 1e3
        z = complex(ln.r_ohm_per_km, ln.x_ohm_per_km) * ln.length_km / ln.parallel
        ysh = 1j * case.w0 * ln.c_nf_per_km * 1e-9 * ln.length_km * ln.parallel / 2
        va, vc = v[idx[ln.from_bus]] * vb, v[idx[ln.to_bus]] * vb  # LL volts
        i = (va - vc) / z
        p_line += abs(i) ** 2 * z.real
        q_line += abs(i) ** 2 * z.imag - (abs(va) ** 2 + abs(vc) ** 2) * ysh.imag
    i_o = np.hypot(m.i_od, m.i_oq)
    rc = np.array([g.rc_ohm for g in case.iidgs])
    xc = np.array([g.xc_ohm for g in case.iidgs]) * m.omega / case.w0  # reactance at the actual frequency
    p_gen, q_gen = float(np.sum(m.p_inst)), float(np.sum(m.q_inst))
    assert p_gen == pytest.approx(p_load + p_line + float(np.sum(i_o**2 * rc)), rel=1e-6)
    assert q_gen == pytest.approx(q_load + q_line + float(np.sum(i_o**2 * xc)), rel=1e-5)
    assert s_base > 0


def test_start_has_no_transient(cigre_plant: Plant):
    """The plant starts at an equilibrium: one second of holding the set points changes nothing."""
    p = Plant(cigre_plant.case)
    x0 = p.x.copy()
    for _ in range(1000):
        p.advance(DT)
    assert np.max(np.abs(p.x - x0) / np.maximum(np.abs(x0), 1.0)) < 1e-9


def _load_step_run(case: Case, h: float | None, seconds: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    plant = Plant(case, events=[LoadStep(0.5, "Bus 4", 5.0, 0.8)], h_max=h)
    v, q = [], []
    for _ in range(round(seconds / DT)):
        m = plant.advance(DT)
        v.append(m.v_pilot_pu)
        q.append(m.q_var.copy())
    return np.array(v), np.array(q)


@pytest.mark.slow
def test_halving_the_step_changes_the_trajectory_little(cigre: Case):
    h = Plant(cigre).h
    v1, q1 = _load_step_run(cigre, h)
    v2, q2 = _load_step_run(cigre, h / 2)
    v4, _ = _load_step_run(cigre, h / 4)
    assert np.max(np.abs(v1 - v1[0])) > 2e-2  # the step did happen: the pilot drops by over 2 %
    # stated tolerances over the whole 2 s: 5e-5 pu on the pilot voltage (0.25 % of the 2 % step; the
    # largest difference is in the sample right after the step) and 1e-6 of the 4.3 MVA rating on Q
    assert np.max(np.abs(v1 - v2)) < 5e-5
    assert np.max(np.abs(q1 - q2)) < 1e-6 * 4.3e6
    assert np.max(np.abs(v1[600:] - v2[600:])) < 1e-9  # after the transient the two agree to 1e-9 pu
    # and the difference shrinks as a high-order method's should (RK4: 16-32x per halving)
    assert np.max(np.abs(v1 - v2)) / np.max(np.abs(v2 - v4)) > 8


def test_paper_scenario_1_droop_alone(cigre: Case):
    """Paper scenario 1 (Figs. 3-4): a 5 MVA pf 0.8 load at bus 4 with droop alone leaves the pilot
    bus off its pre-event voltage and the IIDGs sharing ΔQ/α unequally."""
    plant = Plant(cigre, events=[LoadStep(0.5, "Bus 4", 5.0, 0.8)])
    m0 = plant.measure()
    for _ in range(2500):
        m = plant.advance(DT)
    assert m0.v_pilot_pu - m.v_pilot_pu > 0.01  # more than 1 % down, and it stays down:
    m2 = plant.advance(DT)
    assert abs(m2.v_pilot_pu - m.v_pilot_pu) < 1e-6
    alpha = np.array([g.alpha_mvar for g in cigre.iidgs]) * 1e6
    x1 = (m.q_var - m0.q_var) / alpha
    assert (x1.max() - x1.min()) / x1.mean() > 0.3  # unequal by more than 30 %


def test_pogaku_matches_gridkit_reference(pogaku: Case):
    """Independent reference: ORNL GridKit's MATLAB solution of Pogaku's microgrid (dynamic lines,
    10 kΩ virtual bus resistors, t = 1 s). Our quasi-static network at nominal frequency differs by the
    0.7 % frequency deviation in the line reactances: tolerance 0.6 % on P and Q, 0.05 % on v_od."""
    ref_p = [22975.43, 22975.80, 17277.76, 17277.24]
    ref_q = [12753.12, 8742.03, 16493.65, 9182.39]
    ref_vod = [363.4209, 368.6354, 355.2597, 366.2262]
    m = Plant(pogaku).measure()
    assert m.p_w == pytest.approx(ref_p, rel=6e-3)
    assert m.q_var == pytest.approx(ref_q, rel=6e-3)
    assert m.v_od == pytest.approx(ref_vod, rel=5e-4)
    assert m.omega[0] == pytest.approx(311.9996, rel=1e-4)


def test_inner_loop_model_does_not_move_the_equilibrium(pogaku: Case):
    ideal = dataclasses.replace(pogaku, iidgs=tuple(dataclasses.replace(g, current_loop="ideal") for g in pogaku.iidgs))
    a, b = Plant(pogaku).measure(), Plant(ideal).measure()
    assert np.allclose(a.iidg, b.iidg, rtol=1e-7, atol=1e-6)


def test_line_trip_and_reclose_returns_to_the_same_state(cigre: Case):
    plant = Plant(cigre, events=[LineSwitch(0.1, "Line 3-8", False), LineSwitch(0.6, "Line 3-8", True)])
    m0 = plant.measure()
    vs = [plant.advance(DT) for _ in range(3000)]
    during = vs[550].v_bus_pu[cigre.bus_index("Bus 8")]
    assert abs(during - m0.v_pilot_pu) > 1e-3  # the trip changed the flows
    assert np.allclose(vs[-1].v_bus_pu, m0.v_bus_pu, atol=1e-6)


def test_iidg_trip_leaves_the_others_carrying_the_island(cigre: Case):
    for tripped in ("IIDG1", "IIDG3"):  # the frame reference, and another
        plant = Plant(cigre, events=[IidgTrip(0.2, tripped)])
        p0 = plant.measure().p_w.sum()
        for _ in range(2000):
            m = plant.advance(DT)
        k = cigre.iidg_index(tripped)
        assert m.p_w[k] == 0 and m.q_var[k] == 0 and not m.alive[k]
        live = np.flatnonzero(m.alive)
        assert np.ptp(m.omega[live]) < 1e-6  # still synchronized
        assert m.p_w.sum() == pytest.approx(p0, rel=0.05)  # the load is still served
        assert 0.9 < m.v_pilot_pu < 1.05


def test_load_step_off_undoes_on(cigre: Case):
    plant = Plant(cigre, events=[LoadStep(0.1, "Bus 4", 5.0, 0.8), LoadStep(0.4, "Bus 4", 5.0, 0.8, on=False)])
    m0 = plant.measure()
    for _ in range(2500):
        m = plant.advance(DT)
    assert np.allclose(m.iidg, m0.iidg, rtol=1e-6, atol=1e-3)


def test_inputs_drive_the_voltage(cigre: Case):
    """Raising every V_n by 1 % raises the pilot voltage by about 1 % (the secondary control's lever)."""
    plant = Plant(cigre)
    m0 = plant.measure()
    for _ in range(1000):
        m = plant.advance(DT, v_n=plant.u[:, 0] * 1.0 if _ else plant.u[:, 0] * 1.01)
    assert 0.007 < m.v_pilot_pu - m0.v_pilot_pu < 0.013


def test_deterministic(cigre: Case):
    runs = []
    for _ in range(2):
        plant = Plant(cigre, events=[LoadStep(0.05, "Bus 4", 5.0, 0.8)])
        runs.append(np.array([plant.advance(DT).iidg for _ in range(200)]))
    assert np.array_equal(runs[0], runs[1])


def test_state_layout_is_documented():
    assert len(mdl.STATE_NAMES) == mdl.NS and mdl.STATE_NAMES[mdl.VOD] == "vod"
    assert math.isclose(mdl.param_matrix((), 1.0).size, 0)
