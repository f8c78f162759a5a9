"""`voltswarm run` as users and scripts call it: every shipped scenario, the contract's files, determinism."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = sorted((ROOT / "scenarios").glob("*.toml"))
SUMMARY_KEYS = {"scenario", "engine", "clock", "seed", "sim_s", "wall_s", "metrics", "agents", "expect", "comm"}
METRIC_KEYS = {"v_ref_pu", "v_pilot_final_pu", "v_pilot_error_pct", "settling_s", "sharing_spread_pct", "rho_max"}
AGENT_KEYS = {"rho_final", "x1_final", "dq_final_mvar", "alive", "in_consensus"}


def run(*args: str, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "voltswarm.cli", "run", *args], capture_output=True, text=True,
                          timeout=timeout)


def test_the_shipped_scenarios_are_there():
    names = {p.stem for p in SCENARIOS}
    assert {"paper-s1", "paper-s2", "paper-s3", "paper-s4"} <= names
    assert {"di-ring", "di-switching", "di-switching-paper", "di-delays", "di-100"} <= names


@pytest.mark.slow
@pytest.mark.parametrize("scenario", SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_scenario_passes_its_expectations(scenario: Path, tmp_path: Path):
    out = run(str(scenario), "--engine", "inprocess", "--out", str(tmp_path))
    assert out.returncode == 0, out.stdout + out.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert set(summary) >= SUMMARY_KEYS and set(summary["metrics"]) >= METRIC_KEYS
    assert summary["engine"] == "inprocess" and summary["expect"]
    assert all(e["passed"] for e in summary["expect"]) and {"name", "passed", "value", "limit"} <= set(summary["expect"][0])
    assert set(summary["comm"]) == {"sent", "delivered", "dropped", "rejected"}
    for agent in summary["agents"].values():
        assert set(agent) >= AGENT_KEYS
    with (tmp_path / "trace.csv").open() as fh:
        rows = list(csv.reader(fh))
    head = rows[0]
    assert head[:3] == ["t", "v_pilot_pu", "dq_ref"]
    ids = list(summary["agents"])
    assert head[3:8] == [f"x1_{ids[0]}", f"x2_{ids[0]}", f"rho_{ids[0]}", f"dq_{ids[0]}_mvar", f"vn_{ids[0]}_pu"]
    assert all(h.startswith("link_") for h in head[3 + 5 * len(ids):])
    assert all(len(r) == len(head) for r in rows)
    assert float(rows[-1][0]) == pytest.approx(summary["sim_s"])


@pytest.mark.slow
def test_paper_figures(tmp_path: Path):
    """The figures quoted in the README: pilot error, settling and sharing of the paper's scenarios."""
    out = {}
    for k in (2, 3, 4):
        d = tmp_path / f"s{k}"
        assert run(str(ROOT / f"scenarios/paper-s{k}.toml"), "--out", str(d), "-q").returncode == 0
        out[k] = json.loads((d / "summary.json").read_text())["metrics"]
    for k in (2, 3, 4):
        assert out[k]["v_pilot_error_pct"] < 0.1 and out[k]["settling_s"] < 2.0


def test_same_seed_same_trace(tmp_path: Path):
    """Acceptance 5: identical trace.csv twice for the same scenario and seed (noise, toggling, delays)."""
    scen = ROOT / "scenarios/paper-s3.toml"
    a, b = tmp_path / "a", tmp_path / "b"
    for d in (a, b):
        res = run(str(scen), "--out", str(d), "--seed", "7", "--set", "scenario.duration_s=2.8", "-q")
        assert res.returncode == 0, res.stderr
    assert (a / "trace.csv").read_bytes() == (b / "trace.csv").read_bytes()
    c = tmp_path / "c"
    run(str(scen), "--out", str(c), "--seed", "8", "--set", "scenario.duration_s=2.8", "-q")
    assert (c / "trace.csv").read_bytes() != (a / "trace.csv").read_bytes()  # the seed matters (noise)


def test_failed_expectation_exits_1(tmp_path: Path):
    res = run(str(ROOT / "scenarios/paper-s2.toml"), "--out", str(tmp_path), "--set", "controller.law=droop", "-q")
    assert res.returncode == 1 and "FAIL" in res.stdout
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert not all(e["passed"] for e in summary["expect"])


BAD = [
    ("[scenario]\nname='x'\nduration_s=1.0\ncolour='red'\n", "scenario.colour", "unknown key"),
    ("[scenario]\nname='x'\nduration_s='long'\n", "scenario.duration_s", "must be a number"),
    ("network.delay_s=-0.1", "network.delay_s", "must be ≥ 0"),
    ("network.loss=1.5", "network.loss", "must be"),
    ("controller.law=magic", "controller.law", "must be one of"),
    ("controller.comm_period_s=0.0015", "controller.comm_period_s", "whole multiple"),
    ("agents.1.iidg=IIDG9", "agents[1].iidg", "no IIDG 'IIDG9'"),
    ("grid_events.0.bus=Bus 99", "grid_events[0].bus", "no bus 'Bus 99'"),
    ("plant.case=no-such-case", "plant.case", "no such case file"),
    ("controller.gain=[60.0, 5.0]", "controller.gain", "k2"),
]


@pytest.mark.parametrize(("edit", "key", "text"), BAD, ids=[b[1] for b in BAD])
def test_bad_scenario_exits_2_naming_the_key(edit: str, key: str, text: str, tmp_path: Path):
    base = ROOT / "scenarios/paper-s2.toml"
    if edit.startswith("["):
        path = tmp_path / "bad.toml"
        path.write_text(edit + "[plant]\nmodel='grid'\ncase='cigre-mv'\n")
        res = run(str(path), "--out", str(tmp_path / "o"))
    else:
        res = run(str(base), "--out", str(tmp_path / "o"), "--set", edit)
    assert res.returncode == 2, res.stdout + res.stderr
    assert key in res.stderr and text in res.stderr, res.stderr
    assert "Traceback" not in res.stderr


def _edited(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


def test_link_to_a_missing_agent_and_an_empty_graph(tmp_path: Path):
    base = (ROOT / "scenarios/paper-s2.toml").read_text()
    bad_link = base.replace('link = ["2", "3"]', 'link = ["2", "7"]')
    res = run(str(_edited(tmp_path, bad_link)), "--out", str(tmp_path / "o"))
    assert res.returncode == 2 and "network.events[0].link" in res.stderr and "'7'" in res.stderr, res.stderr
    empty = base.replace('graph = "ring"', 'graph = "edges"\nedges = []')
    res = run(str(_edited(tmp_path, empty)), "--out", str(tmp_path / "o"))
    assert res.returncode == 2 and "network.edges" in res.stderr and "non-empty" in res.stderr, res.stderr
    unknown = base.replace('graph = "ring"', 'graph = "edges"\nedges = [["1", "2"], ["2", "9"]]')
    res = run(str(_edited(tmp_path, unknown)), "--out", str(tmp_path / "o"))
    assert res.returncode == 2 and "network.edges" in res.stderr and "'9'" in res.stderr, res.stderr


def test_every_problem_at_once(tmp_path: Path):
    res = run(str(ROOT / "scenarios/paper-s2.toml"), "--out", str(tmp_path), "--set", "network.delay_s=-1",
              "--set", "controller.law=x", "--set", "scenario.seeds=3")
    assert res.returncode == 2
    for key in ("network.delay_s", "controller.law", "scenario.seeds"):
        assert key in res.stderr
    assert "did you mean 'seed'" in res.stderr


def test_missing_file_and_bad_option(tmp_path: Path):
    res = run(str(tmp_path / "nope.toml"))
    assert res.returncode == 2 and "no such scenario file" in res.stderr
    res = run(str(ROOT / "scenarios/paper-s1.toml"), "--engine", "warp")
    assert res.returncode == 2 and "--engine" in res.stderr
    res = run(str(ROOT / "scenarios/paper-s1.toml"), "--set", "nonsense")
    assert res.returncode == 2 and "KEY=VALUE" in res.stderr


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGINT"])
def test_a_stopped_run_keeps_what_it_recorded(sig: str, tmp_path: Path):
    """SIGTERM or Ctrl-C mid-run: exit 3, summary.json says so, trace.csv has the rows up to the stop."""
    import signal
    import time

    proc = subprocess.Popen([sys.executable, "-m", "voltswarm.cli", "run", str(ROOT / "scenarios/di-100.toml"),
                             "--out", str(tmp_path), "--set", "scenario.duration_s=500", "-q"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        time.sleep(4.0)
        proc.send_signal(getattr(signal, sig))
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 3, err
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["completed"] is False and 0 < summary["sim_s"] < 500
    rows = (tmp_path / "trace.csv").read_text().splitlines()
    assert len(rows) > 10 and float(rows[-1].split(",")[0]) == pytest.approx(summary["sim_s"], abs=0.021)


def test_a_users_own_case_file_next_to_the_scenario(tmp_path: Path):
    """A scenario names its case by a path relative to itself; the user's case is validated and run."""
    from voltswarm.plant.case import load_case, save_case

    case = load_case("pogaku-4dg")
    save_case(case, tmp_path / "mygrid.toml")
    scen = tmp_path / "s.toml"
    scen.write_text(
        '[scenario]\nname = "mine"\nduration_s = 3.0\n'
        '[plant]\nmodel = "grid"\ncase = "mygrid.toml"\n'
        '[[grid_events]]\nkind = "load_step"\nt_s = 0.3\nbus = "Bus 2"\ns_mva = 0.02\npf = 0.9\n'
        '[controller]\nactivation_s = 0.35\n'
        '[controller.leader]\nv_ref_pu = 0.95\n'
        + "".join(f'[[agents]]\nid = "{k}"\niidg = "DG{k}"\nleader = {"true" if k == 1 else "false"}\n' for k in range(1, 5))
        + '[network]\ngraph = "line"\n'
        '[[expect]]\nname = "runs to the end without diverging"\nkind = "diverged"\nexpected = false\n'
    )
    res = run(str(scen), "--out", str(tmp_path / "o"), "-q")
    assert res.returncode == 0, res.stdout + res.stderr
    summary = json.loads((tmp_path / "o/summary.json").read_text())
    assert summary["sim_s"] == pytest.approx(3.0) and summary["metrics"]["v_pilot_final_pu"] > 0.8
    bad = scen.read_text().replace('iidg = "DG3"', 'iidg = "DG7"')
    scen.write_text(bad)
    res = run(str(scen), "--out", str(tmp_path / "o"), "-q")
    assert res.returncode == 2 and "agents[2].iidg" in res.stderr and "DG7" in res.stderr
