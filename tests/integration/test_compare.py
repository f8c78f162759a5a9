"""`voltswarm compare`: its table, its JSON and its figures hold the numbers of the runs' own summary.json, and
each verdict is the one `voltswarm run` gives."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from support import cli as _cli

ROOT = Path(__file__).resolve().parents[2]
S100 = ROOT / "scenarios/paper-s2-delay-100.toml"
OLD = ("controller.leader.ki=0.5", "controller.tracker.ki=5")  # with kp 0.2: the design before the delay work
METRICS = {"settling_s": "settling_s", "sharing_spread_pct": "sharing_spread_pct", "overshoot_pct": "overshoot_pct",
           "rho_max": "rho_max"}




@pytest.mark.slow
def test_the_table_and_figures_hold_the_runs_numbers(tmp_path: Path):
    """paper-s3 (noisy weights: the seed matters) and di-ring under two laws, two seeds each: every run's
    summary.json is where compare.json says; each mean, standard deviation, minimum and maximum is that of
    the runs' summary.json values (1e-12), the Markdown cells print them, the verdict counts the runs whose
    expectations all held, and both figures are drawn."""
    out = tmp_path / "cmp"
    r = _cli("compare", str(ROOT / "scenarios/paper-s3.toml"), str(ROOT / "scenarios/di-ring.toml"),
             "--laws", "safeguarded,paper", "--seeds", "2", "--out", str(out), "--json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc == json.loads((out / "compare.json").read_text())
    assert [(x["scenario"], x["variant"]) for x in doc["rows"]] == [
        ("paper-s3", ["controller.law=safeguarded"]), ("paper-s3", ["controller.law=paper"]),
        ("di-ring", ["controller.law=safeguarded"]), ("di-ring", ["controller.law=paper"])]
    md = (out / "compare.md").read_text()
    assert "| scenario | safeguarded | paper |" in md  # and the wide form
    spreads = []
    for row in doc["rows"]:
        sums = [json.loads((Path(run["out"]) / "summary.json").read_text()) for run in row["runs"]]
        assert [s["seed"] for s in sums] == [0, 1] and {s["law"] for s in sums} == {row["variant"][0].split("=")[1]}
        assert all((Path(run["out"]) / "trace.csv").is_file() for run in row["runs"])
        grid = row["scenario"] == "paper-s3"
        for key, col in [*METRICS.items(), ("error_pct", "v_pilot_error_pct" if grid else "final_error_pct")]:
            vals = np.array([s["metrics"][col] for s in sums], dtype=float)
            st = row["stats"][key]
            assert st["n"] == 2 and st["runs"] == 2
            np.testing.assert_allclose([st["mean"], st["sd"], st["min"], st["max"]],
                                       [vals.mean(), vals.std(ddof=1), vals.min(), vals.max()], rtol=1e-12, atol=1e-15)
            assert f"{vals.mean():.3g} ± {vals.std(ddof=1):.2g}" in md
        ok = sum(all(e["passed"] for e in s["expect"]) for s in sums)
        assert row["verdict"].startswith(f"{ok}/2 pass")
        spreads.append(row["stats"]["sharing_spread_pct"]["sd"])
    assert spreads[0] > 0  # paper-s3's weight noise differs between the seeds
    for png in ("compare.png", "compare-traces.png"):
        img = np.asarray(Image.open(out / png).convert("RGB"), dtype=int)
        assert img.shape[0] > 250 and img.shape[1] > 600
        for rgb in ((31, 119, 180), (255, 127, 14)):  # the two variants' colours (matplotlib's tab10)
            assert (np.abs(img - np.array(rgb)).max(axis=2) <= 30).sum() > 100, (png, rgb)


@pytest.mark.slow
def test_verdicts_agree_with_voltswarm_run(tmp_path: Path):
    sets = [s for o in OLD for s in ("--set", o)]
    out = _cli("compare", str(S100), *sets, "--vary", "controller.leader.kp=3,0.2", "--out", str(tmp_path / "c"),
               "--json")
    assert out.returncode == 0, out.stderr
    runs = [run for row in json.loads(out.stdout)["rows"] for run in row["runs"]]
    assert [r["variant"] for r in runs] == [["controller.leader.kp=3"], ["controller.leader.kp=0.2"]]
    for c in runs:
        d = tmp_path / c["variant"][-1]
        run = _cli("run", str(S100), "--engine", "inprocess", "--out", str(d), "-q",
                   *[s for o in (*OLD, *c["variant"]) for s in ("--set", o)])
        summary = json.loads((d / "summary.json").read_text())
        assert run.returncode == (0 if c["passed"] else 1), (c, run.stdout)
        failed = [e["name"] for e in summary["expect"] if not e["passed"]]
        assert c["failed"] == (failed[0] if failed else None)
        assert c["metrics"] == summary["metrics"]
        assert (d / "trace.csv").read_bytes() == (Path(c["out"]) / "trace.csv").read_bytes()
    assert runs[0]["passed"] and not runs[1]["passed"]  # the old leader limit-cycles at 100 ms


@pytest.mark.parametrize(("args", "says"), [
    (["--laws", "paper,pid"], "--laws: no law 'pid'; the laws are dapi, droop, fixed, paper, safeguarded"),
    (["--laws", "paper", "--vary", "controller.law=fixed"], "give the laws once"),
    (["--seeds", "0"], "--seeds: 0: give a number of seeds from 1"),
    (["--seeds", "2", "--set", "scenario.seed=3"], "give one of them"),
    (["--vary", "controller.leader.kp"], "write KEY=V1,V2"),
])
def test_bad_options_are_named(args: list[str], says: str, tmp_path: Path):
    out = _cli("compare", str(ROOT / "scenarios/paper-s2.toml"), *args, "--out", str(tmp_path / "c"))
    assert out.returncode == 2 and says in out.stderr, out.stderr
    assert not (tmp_path / "c").exists()  # nothing ran


def test_a_scenario_with_process_faults_is_refused(tmp_path: Path):
    out = _cli("compare", str(ROOT / "scenarios/paper-s2.toml"), str(ROOT / "scenarios/faults.toml"), "--out",
               str(tmp_path / "c"))
    assert out.returncode == 2 and "[[faults]]" in out.stderr, out.stderr


def test_a_failed_metric_names_the_metric_in_the_wide_table(tmp_path: Path):
    """A cell of `--wide` says which metric failed and its value, not only "metric": di-ring cut to 0.5 s never
    settles (its first expectation: settling_s ≤ 1.5 s); in 5 s it settles in 1.02 s."""
    out = _cli("compare", "di-ring", "--vary", "scenario.duration_s=5,0.5", "--wide", "--markdown",
               "--out", str(tmp_path / "c"))
    assert out.returncode == 0, out.stderr
    rows = [line for line in out.stdout.splitlines() if line.startswith("| di-ring")]
    assert rows == ["| di-ring | 1.02 s | **fail** (settling_s none) |"], out.stdout
    assert out.stdout.startswith("Measured ") and "· reproduce: `voltswarm compare di-ring --vary" in out.stdout
