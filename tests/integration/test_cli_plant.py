"""The plant's command-line jobs, run as a user runs them."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from support import cli as run

CIGRE_8 = "cigre-mv-8iidg"


@pytest.mark.parametrize("case", ["pogaku-4dg", *(pytest.param(c, marks=pytest.mark.slow)
                                                    for c in ("cigre-mv", CIGRE_8, "cigre-mv-16iidg"))])
def test_validate_against_pandapower(case: str):
    """Acceptance 1: |ΔV| ≤ 0.1 % and |Δθ| ≤ 0.1° at every bus against pandapower's Newton-Raphson."""
    out = run("validate", case, "--json")
    assert out.returncode == 0, out.stderr
    rep = json.loads(out.stdout)
    assert rep["max_vm_error_pct"] <= 0.1 and rep["max_va_error_deg"] <= 0.1
    assert len(rep["buses"]) >= 8
    for row in rep["buses"]:
        assert row["vm_error_pct"] <= 0.1 and row["va_error_deg"] <= 0.1, row
        assert 0.85 < row["vm_pandapower_pu"] < 1.1
    assert rep["p_slack_plant_mw"] == pytest.approx(rep["p_slack_pandapower_mw"], rel=2e-3)


def test_validate_table_and_exit_status(tmp_path: Path):
    out = run("validate", "pogaku-4dg")
    assert out.returncode == 0 and "PASS" in out.stdout and "Bus 3" in out.stdout
    assert out.stdout.startswith("Measured ") and " · reproduce: `voltswarm validate pogaku-4dg`" in out.stdout
    assert "vs ORNL GridKit's" in out.stdout  # pogaku-4dg has a published steady state beside pandapower's flow
    rep = json.loads(run("validate", "pogaku-4dg", "--json").stdout)["reference"]
    assert rep["tol_pct"] == 0.1 and len(rep["rows"]) == 2
    assert all(max(r["p_pct"], r["q_pct"], r["v_od_pct"]) <= 0.1 for r in rep["rows"])
    bad = tmp_path / "bad.toml"
    bad.write_text('[case]\nname = "x"\nf_hz = 50.0\npilot_bus = "B"\n[[bus]]\nname = "B"\nvn_kv = "20"\n')
    out = run("validate", str(bad))
    assert out.returncode == 2
    assert str(bad) in out.stderr and "bus[0].vn_kv" in out.stderr and "must be a number" in out.stderr


def test_validation_detects_a_wrong_model(monkeypatch):
    """The comparison can fail: a plant whose line resistances are off by 20 % no longer matches."""
    import dataclasses

    from voltswarm.plant import validate as val
    from voltswarm.plant.case import load_case

    case = load_case("cigre-mv")
    wrong = dataclasses.replace(case, lines=tuple(dataclasses.replace(ln, r_ohm_per_km=ln.r_ohm_per_km * 1.2)
                                                  for ln in case.lines))
    real = val.to_pandapower
    monkeypatch.setattr(val, "to_pandapower", lambda _case, inj: real(case, inj))
    rep = val.validate(wrong, settle_s=0.01)
    assert not rep.passed and rep.max_vm_error_pct > 0.1


def test_bench_plant_prints_both_figures():
    out = run("bench", "plant", "--runs", "1", "--seconds", "0.2", "--json")
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout)
    assert res["rtf"] > 0 and res["baseline_rtf"] > 0
    assert res["ratio"] == pytest.approx(res["rtf"] / res["baseline_rtf"])


def test_the_installed_command_answers():
    """The entry point itself, as a user's shell starts it (the other tests call its main in-process)."""
    exe = shutil.which("voltswarm", path=str(Path(sys.executable).parent)) or "voltswarm"
    out = subprocess.run([exe, "--version"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.startswith("voltswarm "), out.stderr
    out = subprocess.run([sys.executable, "-m", "voltswarm", "run", "nope.toml"], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 2 and "no such scenario file" in out.stderr


def test_help_is_useful():
    out = run("--help")
    assert out.returncode == 0 and "validate" in out.stdout and "bench" in out.stdout
    out = run("validate", "--help")
    assert "pandapower" in out.stdout and "--json" in out.stdout
    out = run("bench", "plant", "--nonsense")
    assert out.returncode == 2 and "unrecognized arguments" in out.stderr
