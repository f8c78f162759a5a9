"""The shipped scenarios are package data: found by name by every command that takes a scenario, listed, and
printed for a user to copy and edit."""

from __future__ import annotations

import tomllib
from pathlib import Path

from support import cli

from voltswarm import scenarios

ROOT = Path(__file__).resolve().parents[2]


def test_every_scenario_file_of_the_clone_is_a_shipped_scenario_with_a_description():
    files = sorted(p.relative_to(ROOT / "scenarios").with_suffix("").as_posix()
                   for p in (ROOT / "scenarios").rglob("*.toml"))
    assert scenarios.names() == files and (ROOT / "scenarios").resolve() == scenarios.DIR
    out = cli("scenarios")
    assert out.returncode == 0 and len(out.stdout.splitlines()) == len(files)
    assert all(scenarios.description(n) and scenarios.description(n) in out.stdout for n in files)


def test_a_name_runs_as_its_file_does_and_show_prints_a_copy_to_edit(tmp_path: Path):
    for args in (["paper-s2"], [str(ROOT / "scenarios/paper-s2.toml")]):
        out = cli("run", *args, "--engine", "inprocess", "--set", "scenario.duration_s=1", "--set", "expect=[]",
                  "--out", str(tmp_path / args[0].replace("/", "_")), "-q", cwd=tmp_path)
        assert out.returncode == 0, out.stderr
    a, b = (tmp_path / d / "trace.csv" for d in ("paper-s2", str(ROOT / "scenarios/paper-s2.toml").replace("/", "_")))
    assert a.read_bytes() == b.read_bytes()
    out = cli("scenarios", "show", "paper-s2")
    assert out.returncode == 0 and out.stdout == (ROOT / "scenarios/paper-s2.toml").read_text()
    assert tomllib.loads(out.stdout)["scenario"]["name"] == "paper-s2"
    out = cli("scenarios", "show", "paper-s22")
    assert out.returncode == 2 and "no shipped scenario 'paper-s22' (did you mean 'paper-s2'?)" in out.stderr
    out = cli("run", "paper-s22", "--out", str(tmp_path / "x"))
    assert out.returncode == 2 and "nor a shipped scenario of that name (did you mean 'paper-s2'?)" in out.stderr
