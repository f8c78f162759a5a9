"""Laws as plugins: found by entry point or as package.module:Class, their parameters checked against what they
declare, run by every in-process path with the same bits, and rebuilt from plain data as a swarm agent does."""

from __future__ import annotations

import importlib.metadata
import json
import shutil
from pathlib import Path

import pytest
from support import FAILING, plugin_scenario

from voltswarm import lawplugins
from voltswarm.agents.laws import LAWS
from voltswarm.components.config import _law, law_from_data
from voltswarm.engines import RunControl, inprocess
from voltswarm.errors import RunError, ScenarioError
from voltswarm.results.sinks import RunRecorder
from voltswarm.scenario.plan import load_plan

ROOT = Path(__file__).resolve().parents[2]

def test_the_built_in_laws_are_registered_as_entry_points_under_their_names():
    eps = {ep.name: ep.value for ep in importlib.metadata.entry_points(group=lawplugins.GROUP)}
    assert {n: v for n, v in eps.items() if v.startswith("voltswarm.")} == \
        {name: f"voltswarm.agents.laws:{cls.__qualname__}" for name, cls in LAWS.items()}
    for name, cls in LAWS.items():
        found = lawplugins.find(name)
        assert found.cls is cls and lawplugins.name_of(cls) == name and found.origin.startswith("entry point")


def test_a_class_in_the_scenarios_folder_runs_with_the_same_bits_on_the_vectorized_and_the_per_agent_path(
        tmp_path: Path):
    """The plugin has no vectorized step: the grid's vectorized path and the double integrator's (not the compiled
    kernel, which knows only the built-in laws) step it agent by agent; each gives the per-agent trace exactly."""
    for scenario, cut in (("paper-s2.toml", 1.5), ("di-ring.toml", 2.0)):
        (tmp_path / scenario).mkdir()
        plan = load_plan(plugin_scenario(tmp_path / scenario, scenario, module="satlaw_paths"),
                         [f"scenario.duration_s={cut}", "expect=[]"])
        assert type(plan.law).__name__ == "Saturated" and plan.law.u_max == 2.0  # type: ignore[attr-defined]
        traces = []
        for per_agent in (False, True):
            out = tmp_path / scenario / str(per_agent)
            out.mkdir()
            summary = inprocess.run(plan, [RunRecorder(out)], RunControl(), per_agent=per_agent)
            assert summary.completed and summary.law == "satlaw_paths:Saturated"
            traces.append((out / "trace.csv").read_bytes())
        assert traces[0] == traces[1]
        assert "x1_1" in traces[0].decode().splitlines()[0]


def test_a_swarm_agent_rebuilds_every_law_from_its_plain_data(tmp_path: Path):
    plan = load_plan(plugin_scenario(tmp_path, "paper-s2.toml", module="satlaw_data"))
    for law in (plan.law, *(load_plan(ROOT / "scenarios/paper-s2.toml", [f"controller.law={n}"]).law for n in LAWS)):
        data = _law(law)
        assert law_from_data(data) == law
    data = _law(plan.law)
    assert data["name"] == "satlaw_data:Saturated" and data["folder"] == str(tmp_path.resolve())


def test_the_files_parameters_belong_to_its_law_and_another_law_takes_only_those_given_by_set(tmp_path: Path):
    path = plugin_scenario(tmp_path, "paper-s2.toml", module="satlaw_params")
    assert load_plan(path, ["controller.law=paper"]).law == LAWS["paper"]()
    assert load_plan(path, ["controller.law=paper", "controller.params.rho0=2.5"]).law == LAWS["paper"](rho0=2.5)
    with pytest.raises(ScenarioError, match=r"controller.params.u_max\): must be > 0"):
        load_plan(path, ["controller.params.u_max=0"])


_HEAD = ("from voltswarm.agents.laws import LawBase\nfrom voltswarm.schema import Field\n"
         "from dataclasses import dataclass\n@dataclass(frozen=True)\nclass Saturated(LawBase):\n")
BAD = [
    ("", "satlaw:Nope", "module 'satlaw' has no class 'Nope'"),
    ("import nonexistent_pkg_xyz\n", "satlaw:Saturated", "importing module 'satlaw' failed: ModuleNotFoundError"),
    ("raise RuntimeError('half written')\n", "satlaw:Saturated", "RuntimeError: half written"),
    ("class Saturated:\n    pass\n", "satlaw:Saturated", "has no method from_params"),
    ("from voltswarm.agents.laws import LawBase\nfrom dataclasses import dataclass\n@dataclass(frozen=True)\n"
     "class Saturated(LawBase):\n    pass\n", "satlaw:Saturated", "has no method step_one"),
    ("from voltswarm.agents.laws import LawBase\nclass Saturated(LawBase):\n    def step_one(self, *a):\n"
     "        return a[:4]\n", "satlaw:Saturated", "make Saturated a dataclass"),
    ("from voltswarm.agents.laws import LawBase\nfrom dataclasses import dataclass\n@dataclass(frozen=True)\n"
     "class Saturated(LawBase):\n    PARAMS = ['k']\n    def step_one(self, *a):\n        return a[:4]\n",
     "satlaw:Saturated", "PARAMS must be a tuple of voltswarm.schema.Field"),
    (_HEAD + "    k: float = 1.0\n    PARAMS = (Field('k', complex, '', 'gain', default=1.0),)\n"
     "    def step_one(self, *a):\n        return a[:4]\n", "satlaw:Saturated", "k: kind <class 'complex'> is none of"),
    (_HEAD + "    k: float = -1.0\n    PARAMS = (Field('k', float, '', 'gain', default=-1.0, lo=0),)\n"
     "    def step_one(self, *a):\n        return a[:4]\n", "satlaw:Saturated", "k: its default does not fit its own "
     "declaration: must be ≥ 0, got -1"),
    (_HEAD + "    k: float = 1.0\n    PARAMS = (Field('kk', float, '', 'gain', default=1.0),)\n"
     "    def step_one(self, *a):\n        return a[:4]\n", "satlaw:Saturated", "must name the same parameters: no "
     "field 'kk'"),
]


@pytest.mark.parametrize(("source", "law", "text"), BAD, ids=[b[2].split(":")[0][:40] for b in BAD])
def test_a_bad_plugin_is_a_scenario_error_that_names_it_and_what_is_wrong(source: str, law: str, text: str,
                                                                          tmp_path: Path):
    module = f"satlaw_{abs(hash(source)) % 10**8}"  # each its own module: a module imports once per process
    path = plugin_scenario(tmp_path, "paper-s2.toml", source=source, module=module, params="")
    path.write_text(path.read_text().replace(f"{module}:Saturated", law.replace("satlaw", module)))
    with pytest.raises(ScenarioError) as err:
        load_plan(path)
    assert "controller.law" in str(err.value) and text.replace("satlaw", module) in str(err.value), str(err.value)
    assert err.value.exit_code == 2


def test_a_law_module_found_nowhere_says_where_to_put_it(tmp_path: Path):
    shutil.copy(ROOT / "scenarios/paper-s2.toml", tmp_path / "s.toml")
    with pytest.raises(ScenarioError, match=r"module 'no_such_law_module' does not import .*install its package, or "
                                            r"put the module in the scenario's folder"):
        load_plan(tmp_path / "s.toml", ["controller.law=no_such_law_module:Law"])


@pytest.mark.parametrize("per_agent", [False, True], ids=["vectorized", "per-agent"])
@pytest.mark.parametrize(("cls", "text"), [("Raises", "step_one raised ZeroDivisionError: a bug of the law"),
                                           ("Nan", "step_one returned NaN")])
def test_a_law_that_fails_in_its_step_ends_the_run_naming_the_law_the_agent_and_the_method(
        cls: str, text: str, per_agent: bool, tmp_path: Path):
    path = plugin_scenario(tmp_path, "paper-s2.toml", source=FAILING, module="satlaw_failing")
    path.write_text(path.read_text().replace("satlaw_failing:Saturated", f"satlaw_failing:{cls}"))
    plan = load_plan(path)
    out = tmp_path / "run"
    out.mkdir()
    with pytest.raises(RunError, match=rf"law 'satlaw_failing:{cls}': agent \d: its {text}.* at t = \d+\.\d+ s") as err:
        inprocess.run(plan, [RunRecorder(out)], RunControl(), per_agent=per_agent)
    assert err.value.exit_code == 3
    rows = (out / "trace.csv").read_text().splitlines()
    assert len(rows) > 50 and json.loads((out / "summary.json").read_text())["stop"] == "error"  # kept up to it
