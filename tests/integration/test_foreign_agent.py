"""An agent written against docs/reference/wire.md alone (examples/foreign-agent/agent.py: zenoh and msgpack, no import of
voltswarm) joins a lockstep run by the several-shells route as one of its agents; the run's trace is the
in-process engine's byte for byte (its arithmetic is voltswarm's, in the same order)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from voltswarm.engines import RunControl, inprocess
from voltswarm.engines import swarm as swarm_engine
from voltswarm.results.sinks import RunRecorder
from voltswarm.scenario.plan import load_plan

ROOT = Path(__file__).resolve().parents[2]
AGENT = ROOT / "examples/foreign-agent/agent.py"


def _import_names(path: Path) -> set[str]:
    import ast

    tree = ast.parse(path.read_text())
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module.split(".")[0])
    return out


def test_the_foreign_agent_imports_nothing_of_voltswarm():
    assert "voltswarm" not in _import_names(AGENT) and {"zenoh", "msgpack"} <= _import_names(AGENT)


@pytest.mark.parametrize("sets", [
    ["scenario.duration_s=1.5"],
    # delays that are no multiple of the communication period, samples that expire, ten steps of the law a period
    ["scenario.duration_s=1.5", "network.delay_s=0.013", "network.delay_max_s=0.041", "controller.stale_after_s=0.03",
     "controller.control_period_s=0.01", "controller.comm_period_s=0.02"],
], ids=["di-ring-paper", "delays-expiry-substeps"])
def test_a_foreign_agent_in_a_lockstep_run_gives_the_inprocess_trace(sets: list[str], tmp_path: Path):
    scenario, cut = ROOT / "scenarios/di-ring-paper.toml", sets
    ref = tmp_path / "inprocess"
    ref.mkdir()
    inprocess.run(load_plan(scenario, cut), [RunRecorder(ref)], RunControl())
    port, run_id = swarm_engine.free_port(), f"foreign-{os.getpid()}"
    endpoint = f"tcp/127.0.0.1:{port}"
    vs = [sys.executable, "-m", "voltswarm"]
    bus = ["--run-id", run_id, "--connect", endpoint]
    commands = [
        [*vs, "record", str(scenario), "--run-id", run_id, "--listen", endpoint, "--out", str(tmp_path / "run"),
         *(a for o in cut for a in ("--set", o))],
        [*vs, "plant", *bus], [*vs, "topology", *bus],
        *([*vs, "agent", "--id", i, *bus] for i in "123"),
        [sys.executable, str(AGENT), "--id", "4", *bus],
    ]
    procs = [subprocess.Popen(c, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              start_new_session=True) for c in commands]
    try:
        results = [p.communicate(timeout=240) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, 9)
                p.wait()
    assert procs[0].returncode in (0, 1) and [p.returncode for p in procs[1:]] == [0] * (len(procs) - 1), results
    assert (tmp_path / "run/trace.csv").read_bytes() == (ref / "trace.csv").read_bytes()
