"""`voltswarm report`: a run's figures and report.md, checked against the run's own summary.json and trace.csv."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from support import cli as _cli

from voltswarm.results.summary import number
from voltswarm.viz.dashboard import colours

ROOT = Path(__file__).resolve().parents[2]


def _has_colour(png: Path, rgb: np.ndarray, tol: int = 40, min_pixels: int = 30) -> bool:
    """At least `min_pixels` pixels within `tol` of the colour (lines are antialiased)."""
    img = np.asarray(Image.open(png).convert("RGB"), dtype=int)
    return int((np.abs(img - rgb.astype(int)).max(axis=2) <= tol).sum()) >= min_pixels


@pytest.fixture(scope="module")
def s4(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("report") / "s4"
    run = _cli("run", str(ROOT / "scenarios/paper-s4.toml"), "--engine", "inprocess", "--out", str(out), "-q")
    assert run.returncode == 0, run.stderr
    return out


@pytest.mark.slow
def test_a_grid_run_gets_the_papers_figures_and_its_summary(s4: Path, tmp_path: Path):
    """paper-s4: the pilot, reactive power, x1, ρ and link figures, each drawn (every IIDG's colour in the
    reactive-power figure, the black pilot curve), and report.md with every expectation, metric and event of
    summary.json and the verdict; run from another directory with --out."""
    out = tmp_path / "rep"
    r = _cli("report", str(s4), "--out", str(out), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    names = {"pilot.png", "reactive.png", "x1.png", "rho.png", "links.png", "report.md"}
    assert {p.name for p in out.iterdir()} == names
    assert [Path(x).name for x in r.stdout.split()] == ["pilot.png", "reactive.png", "x1.png", "rho.png", "links.png",
                                                        "report.md"]
    for png in out.glob("*.png"):
        w, h = Image.open(png).size
        assert w >= 800 and h >= 200, png
    for rgb in colours(4):
        assert _has_colour(out / "reactive.png", rgb) and _has_colour(out / "x1.png", rgb), rgb
    assert _has_colour(out / "pilot.png", np.array([0, 0, 0]), tol=20, min_pixels=300)
    s = json.loads((s4 / "summary.json").read_text())
    md = (out / "report.md").read_text()
    assert "**Verdict: every expectation held.**" in md
    for e in s["expect"]:
        assert f"| pass | {e['name']} | {e['text']} |" in md
    for k in ("settling_s", "v_pilot_error_pct", "sharing_spread_pct", "overshoot_pct", "rho_max"):
        unit = {"settling_s": "s", "rho_max": ""}.get(k, "%")
        assert f"| {k} | {number(s['metrics'][k], unit)} |" in md, k
    for e in s["events"]:
        assert f"| {e['t_s']:g} | {e['text']} |" in md
    assert [e["text"] for e in s["events"]] == ["load 5 MVA (pf 0.8) connected at Bus 4",
                                                "secondary control on (safeguarded)", "agent 3: every link down (both)"]
    q0 = [s["agents"][a]["q0_mvar"] for a in "1234"]
    assert all(isinstance(q, float) and q > 0 for q in q0)  # the dispatch of each IIDG (Mvar), reported


@pytest.mark.slow
def test_an_interrupted_run_is_reported_as_far_as_it_went(s4: Path, tmp_path: Path):
    """A run killed mid-way leaves summary.json with stop = running and a shorter trace: the report covers
    what was recorded and says the run did not complete."""
    part = tmp_path / "part"
    part.mkdir()
    lines = (s4 / "trace.csv").read_text().splitlines(keepends=True)
    (part / "trace.csv").write_text("".join(lines[:120]))
    s = json.loads((s4 / "summary.json").read_text())
    s.update(stop="running", completed=False, agents={})
    (part / "summary.json").write_text(json.dumps(s))
    r = _cli("report", str(part))
    assert r.returncode == 0, r.stderr
    md = (part / "report" / "report.md").read_text()
    assert "the run did not complete (stop: running)" in md and "The trace ends at 1.18 s" in md


@pytest.mark.slow
def test_a_double_integrator_run_has_no_grid_figures(tmp_path: Path):
    run = _cli("run", str(ROOT / "scenarios/di-ring.toml"), "--engine", "inprocess", "--out", str(tmp_path), "-q")
    assert run.returncode == 0, run.stderr
    r = _cli("report", str(tmp_path))
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in (tmp_path / "report").iterdir()) == ["links.png", "report.md", "rho.png", "x1.png"]


def test_bad_run_directories_get_a_clear_error(tmp_path: Path):
    r = _cli("report", str(tmp_path / "nowhere"))
    assert r.returncode == 2 and "summary.json: no such file" in r.stderr and "--out" in r.stderr, r.stderr
    (tmp_path / "summary.json").write_text("{not json")
    r = _cli("report", str(tmp_path))
    assert r.returncode == 2 and "summary.json: not valid JSON" in r.stderr, r.stderr
    (tmp_path / "summary.json").write_text(json.dumps({"scenario": "x", "metrics": {}, "expect": [], "agents": {},
                                                       "stop": "end"}))
    r = _cli("report", str(tmp_path))
    assert r.returncode == 2 and "trace.csv: no such file" in r.stderr, r.stderr
    (tmp_path / "trace.csv").write_text("a,b,c\n1,2,3\n")
    r = _cli("report", str(tmp_path))
    assert r.returncode == 2 and "not t, v_pilot_pu, dq_ref" in r.stderr, r.stderr
    (tmp_path / "trace.csv").write_text("t,v_pilot_pu,dq_ref,x1_1\n0,1,0,zz\n")
    r = _cli("report", str(tmp_path))
    assert r.returncode == 2 and "trace.csv: not a trace.csv of voltswarm" in r.stderr, r.stderr
