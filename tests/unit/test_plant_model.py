"""Laws the plant must obey: droop laws and power balance at steady state, step-size convergence,
agreement with an independent reference solution, events, and the paper's scenario 1 qualitatively."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from voltswarm.errors import RunError
from voltswarm.plant import model as mdl
from voltswarm.plant.case import Case, Load, load_case
from voltswarm.plant.events import IidgTrip, LineSwitch, LoadStep
from voltswarm.plant.simulator import Plant
from voltswarm.plant.steady import polish
from voltswarm.plant.validate import REFERENCES, against_reference

DT = 1e-3
CIGRE_8 = "cigre-mv-8iidg"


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


def _at_frequency(x_ohm: float, ratio: float) -> float:
    """A reactance given at f_hz, at ratio·ω0: inductive ∝ ω, capacitive ∝ 1/ω."""
    return x_ohm * ratio if x_ohm > 0 else x_ohm / ratio


@pytest.mark.parametrize("name", ["cigre", "pogaku"])
def test_power_balance_at_steady_state(name: str, request):
    """Generation = loads + line losses + coupling losses, recomputed in SI from the case data at the
    measured frequency and the plant's measured bus voltages (not from the plant's internals)."""
    case: Case = request.getfixturevalue(name)
    m = Plant(case).advance(DT)
    w = float(m.omega[0])
    ratio = w / case.w0
    idx = {b.name: k for k, b in enumerate(case.buses)}
    v_ll = {b.name: m.v_bus[k] * b.vn_kv * 1e3 for k, b in enumerate(case.buses)}  # LL volts
    s_load = 0j
    for ld in case.loads:
        if ld.in_service:  # the series impedance that draws P + jQ at vn_kv and f_hz, at the measured frequency
            z0 = (case.buses[idx[ld.bus]].vn_kv * 1e3) ** 2 / complex(ld.p_mw, -ld.q_mvar) / 1e6
            s_load += abs(v_ll[ld.bus]) ** 2 / np.conj(complex(z0.real, _at_frequency(z0.imag, ratio)))
    s_line = 0j
    for ln in case.lines:
        if not ln.in_service:
            continue
        z = complex(ln.r_ohm_per_km, ln.x_ohm_per_km * ratio) * ln.length_km / ln.parallel
        b_end = w * ln.c_nf_per_km * 1e-9 * ln.length_km * ln.parallel / 2
        va, vc = v_ll[ln.from_bus], v_ll[ln.to_bus]
        s_line += abs((va - vc) / z) ** 2 * z - 1j * (abs(va) ** 2 + abs(vc) ** 2) * b_end
    i_o = np.hypot(m.i_od, m.i_oq)
    rc = np.array([g.rc_ohm for g in case.iidgs])
    xc = np.array([g.xc_ohm for g in case.iidgs]) * m.omega / case.w0  # each IIDG's own frequency
    p_gen, q_gen = float(np.sum(m.p_inst)), float(np.sum(m.q_inst))
    assert p_gen == pytest.approx(s_load.real + s_line.real + float(np.sum(i_o**2 * rc)), rel=1e-6)
    assert q_gen == pytest.approx(s_load.imag + s_line.imag + float(np.sum(i_o**2 * xc)), rel=1e-5)


@pytest.mark.parametrize("case", ["cigre-mv", "pogaku-4dg", str(CIGRE_8)])
def test_start_has_no_transient(case: str):
    """The plant starts at an equilibrium: one second of holding the set points changes nothing."""
    p = Plant(load_case(case))
    x0 = p.x.copy()
    for _ in range(1000):
        p.advance(DT)
    assert np.max(np.abs(p.x - x0) / np.maximum(np.abs(x0), 1.0)) < 1e-9


def test_eight_iidg_case_is_a_realistic_island():
    """The larger test case: the P–ω droop shares P equally, every IIDG terminal is within 2 % of nominal
    and every bus within 6 % (bus 1, with 5.95 of the 7.25 MW and no IIDG, at 0.948 pu as in cigre-mv)."""
    case = load_case(CIGRE_8)
    m = Plant(case).measure()
    assert np.ptp(m.p_w) < 1e-6 * m.p_w.mean() and m.p_w.sum() > 0.9e6 * sum(ld.p_mw for ld in case.loads)
    assert np.all(np.abs(m.v_bus_pu - 1.0) < 0.06) and np.all(np.abs(m.v_term / 630.0 - 1.0) < 0.02)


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
    """Independent reference: ORNL GridKit's MATLAB solution of Pogaku's microgrid (dynamic RL lines and
    loads, 10 kΩ virtual bus resistors, t = 1 s; its figures in plant.validate.REFERENCES). With our network at the
    actual frequency the agreement is 0.065 % on P (the 51 W of the virtual resistors, which the case leaves out),
    0.01 % on Q and 0.001 % on v_od: tolerance 0.1 %. With the resistors added as loads: 0.002 %, 0.009 %,
    0.0004 %."""
    ref = REFERENCES["pogaku-4dg"]
    m = Plant(pogaku).measure()
    assert m.p_w == pytest.approx(ref.p_w, rel=1e-3)
    assert m.q_var == pytest.approx(ref.q_var, rel=1e-3)
    assert m.v_od == pytest.approx(ref.v_od, rel=1e-3)
    assert m.omega[0] == pytest.approx(311.9996, rel=1e-4)
    resistors = tuple(Load(f"GridKit R {b.name}", b.name, 380.0**2 / 10e3 / 1e6, 0.0) for b in pogaku.buses)
    m = Plant(dataclasses.replace(pogaku, loads=pogaku.loads + resistors)).measure()
    for got, want in ((m.p_w, ref.p_w), (m.q_var, ref.q_var), (m.v_od, ref.v_od)):
        assert got == pytest.approx(want, rel=2e-4)
    as_is, with_r = against_reference(pogaku, ref)  # what `voltswarm validate pogaku-4dg` prints: the same figures
    assert max(as_is.p_pct, as_is.q_pct, as_is.v_od_pct) < 0.1 and max(with_r.p_pct, with_r.q_pct) < 0.02
    assert m.omega[0] == pytest.approx(311.9996, rel=1e-6)


def test_a_load_step_settles_where_a_start_with_that_load_does(cigre: Case):
    """After a load step the frequency is lower and the network follows it: the plant settles at the
    equilibrium a plant started with the load has (to 1e-6; a network held at the start frequency
    would be 3e-4 of the rating off on Q)."""
    plant = Plant(cigre, events=[LoadStep(0.1, "Bus 4", 5.0, 0.8)])
    m0 = plant.measure()
    for _ in range(2500):
        m = plant.advance(DT)
    ref = Plant(dataclasses.replace(cigre, loads=(*cigre.loads, Load("step", "Bus 4", 4.0, 3.0)))).measure()
    assert m0.omega[0] - m.omega[0] > 0.5  # rad/s
    assert np.allclose(m.v_bus_pu, ref.v_bus_pu, rtol=0, atol=1e-6)
    assert np.allclose(m.p_w, ref.p_w, rtol=0, atol=1e-6 * 4.3e6)
    assert np.allclose(m.q_var, ref.q_var, rtol=0, atol=1e-6 * 4.3e6)


def test_polish_rejects_a_residual_without_a_zero():
    with pytest.raises(RunError, match=r"no steady operating point found: the residual is .* times the accepted"):
        polish(lambda x: x**2 + 1.0, np.array([0.5, 2.0]), np.arange(2), np.ones(2))


@pytest.mark.parametrize(("gain", "factor", "message"), [
    ("nq_v_per_var", 20.0, "the state diverged while settling"),
    ("mp_rad_s_per_w", 100.0, "the island's frequency fell to"),
])
def test_an_island_that_cannot_hold_does_not_start(cigre: Case, gain: str, factor: float, message: str):
    """With constant-impedance loads and no current limits even 50x the loads have an equilibrium (at
    0.16 pu and 48.5 Hz), so an island that cannot hold is one whose droops are 20-100x too steep."""
    steep = dataclasses.replace(cigre, iidgs=tuple(dataclasses.replace(g, **{gain: getattr(g, gain) * factor})
                                                   for g in cigre.iidgs))
    with pytest.raises(RunError, match=message):
        Plant(steep)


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
