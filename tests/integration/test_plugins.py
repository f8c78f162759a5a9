"""A law from outside the package on the swarm: each agent process finds it by the scenario's name for it and gives,
in lockstep, the in-process engine's trace byte for byte."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from support import FAILING, cli, plugin_scenario

from voltswarm.engines import RunControl, inprocess
from voltswarm.results.sinks import RunRecorder
from voltswarm.scenario.plan import load_plan

ROOT = Path(__file__).resolve().parents[2]


def test_a_module_class_law_in_the_scenarios_folder_runs_on_the_swarm_with_the_inprocess_trace(tmp_path: Path):
    path = plugin_scenario(tmp_path, "paper-s2.toml", module="satlaw_swarm")
    cut = ["scenario.duration_s=2", "expect=[]"]
    ref = tmp_path / "inprocess"
    ref.mkdir()
    inprocess.run(load_plan(path, cut), [RunRecorder(ref)], RunControl())
    out = cli("run", str(path), *(a for o in cut for a in ("--set", o)), "--out", str(tmp_path / "swarm"), "-q",
              cwd=tmp_path.parent)  # not the scenario's folder: the agents find the module from its name and folder
    assert out.returncode == 0, out.stdout + out.stderr
    assert (tmp_path / "swarm/trace.csv").read_bytes() == (ref / "trace.csv").read_bytes()
    s = json.loads((tmp_path / "swarm/summary.json").read_text())
    assert s["engine"] == "swarm" and s["law"] == "satlaw_swarm:Saturated" and s["completed"]


@pytest.mark.parametrize("engine", ["swarm", "inprocess"])
def test_a_law_that_raises_during_a_run_ends_it_with_exit_3_naming_the_agent_and_the_law(engine: str, tmp_path: Path):
    """Not a crash of the swarm: the agent says its law failed, the launcher ends the run saying which agent's law
    and how, and what was recorded before stays (trace and summary)."""
    path = plugin_scenario(tmp_path, "paper-s2.toml", source=FAILING, module="satlaw_swarm_failing")
    path.write_text(path.read_text().replace("satlaw_swarm_failing:Saturated", "satlaw_swarm_failing:Raises"))
    out = cli("run", str(path), "--engine", engine, "--out", str(tmp_path / "run"), "-q")
    assert out.returncode == 3, out.stdout + out.stderr
    if engine == "swarm":
        assert re.search(r"agent-\d: its law failed: law 'satlaw_swarm_failing:Raises': step_one raised "
                         r"ZeroDivisionError: a bug of the law", out.stderr), out.stderr
        assert "internal error" not in out.stderr and "Traceback" not in out.stderr
    else:
        assert "law 'satlaw_swarm_failing:Raises': agent 1: its step_one raised ZeroDivisionError" in out.stderr
    s = json.loads((tmp_path / "run/summary.json").read_text())
    assert s["stop"] == "error" and not s["completed"]
    assert len((tmp_path / "run/trace.csv").read_text().splitlines()) > 50


def test_voltswarm_laws_lists_a_plugin_with_its_parameters_and_a_bad_one_is_exit_2_before_anything_runs(
        tmp_path: Path):
    plugin_scenario(tmp_path, "paper-s2.toml", module="satlaw_listed")
    out = cli("laws", "satlaw_listed:Saturated", "safeguarded", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines()[0].startswith("satlaw_listed:Saturated: Second-order consensus with a saturated")
    assert "params.u_max (float pu/s², > 0, default 5.0): bound of the input" in out.stdout
    assert "safeguarded: " in out.stdout and "from entry point safeguarded of voltswarm" in out.stdout
    assert "params.deadzone (float pu/s², ≥ 0, default 0.05)" in out.stdout
    out = cli("laws", "satlaw_listed:Saturated", "--markdown", cwd=tmp_path)
    assert out.returncode == 0 and "| `u_max` | float | pu/s² | > 0 | `5.0` | bound of the input |" in out.stdout
    bad = plugin_scenario(tmp_path, "paper-s2.toml", module="satlaw_unloadable", source="import no_such_dependency\n")
    out = cli("run", str(bad), "--out", str(tmp_path / "run"))
    assert out.returncode == 2 and "controller.law: law 'satlaw_unloadable:Saturated': importing module " \
        "'satlaw_unloadable' failed: ModuleNotFoundError" in out.stderr, out.stderr
    assert not (tmp_path / "run").exists()  # nothing ran


def test_the_tutorials_law_runs_as_written_and_compare_takes_it_beside_a_built_in_law(tmp_path: Path):
    """docs/concepts/your-own-law.md: its module, copied as it stands, beside a copy of paper-s2 naming it: paper-s2's
    expectations hold (the page says so), and `voltswarm compare --laws mylaw:FiniteTime,safeguarded` runs both."""
    doc = (ROOT / "docs/concepts/your-own-law.md").read_text()
    (tmp_path / "mylaw.py").write_text(re.findall(r"```python\n(.*?)```", doc, re.S)[0])
    text = (ROOT / "scenarios/paper-s2.toml").read_text().replace('law = "safeguarded"', 'law = "mylaw:FiniteTime"')
    (tmp_path / "my.toml").write_text(text)
    out = cli("run", str(tmp_path / "my.toml"), "--engine", "inprocess", "--out", str(tmp_path / "run"), "-q")
    assert out.returncode == 0, out.stdout + out.stderr
    out = cli("compare", str(tmp_path / "my.toml"), "--laws", "mylaw:FiniteTime,safeguarded", "--set",
              "scenario.duration_s=1", "--set", "expect=[]", "--out", str(tmp_path / "cmp"), "--json")
    assert out.returncode == 0, out.stdout + out.stderr
    rows = json.loads(out.stdout)["rows"]
    assert [r["variant"] for r in rows] == [["controller.law=mylaw:FiniteTime"], ["controller.law=safeguarded"]]
