"""The swarm in real time: the paper's grid scenarios hold their expectations with the wall clock running, and
the timing figures of summary.json add up (every set point is either on time or a deadline miss).

A real-time run is judged after the machine has been calibrated in the same test: the bare zenoh-python exchange of
as many agents at the same period (`voltswarm bench realtime`'s baseline). Only a calibration that could not hold
the period skips the test (with its figures); a swarm that misses more deadlines than the machine allows fails."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from support import BUDGET_DT, CPU_BUDGET, calibrate, cli, held, not_held, within_budget

from voltswarm.results.summary import OVERLOADED_PCT
from voltswarm.runtime import rtsched
from voltswarm.scenario.plan import RunPlan, load_plan

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize(("name", "dt"), [("paper-s2", None), ("paper-s2", BUDGET_DT),
                                         *(pytest.param(n, None, marks=pytest.mark.realtime)
                                           for n in ("paper-s3", "paper-s4"))],
                         ids=["paper-s2", "paper-s2-1ms", "paper-s3", "paper-s4"])
def test_paper_scenarios_hold_in_real_time_and_account_for_every_set_point(name: str, dt: float | None,
                                                                           tmp_path: Path):
    """Judged if the calibration held its period: the swarm then keeps the run in real time (at most
    OVERLOADED_PCT of its deadlines missed) and every expectation holds, at the scenario's own period (dt None)
    or at dt; at BUDGET_DT its agents also cost at most CPU_BUDGET times the bare exchange's agents per step."""
    scenario = ROOT / "scenarios" / f"{name}.toml"
    period = [f"controller.control_period_s={dt!r}"] if dt is not None else []
    plan = load_plan(scenario, period)
    floor = calibrate(len(plan.ids), plan.dt, plan.channel.comm_period)
    if not held(floor):
        pytest.skip(not_held(floor, f"{name} in real time"))
    out = cli("run", str(scenario), "--clock", "realtime", "--out", str(tmp_path), "-q",
              *(a for p in period for a in ("--set", p)))
    s = json.loads((tmp_path / "summary.json").read_text())
    _check_accounting(plan, s)  # whatever the machine did
    assert s["timing"]["deadline_miss_pct"] <= OVERLOADED_PCT, (s["timing"]["deadline_miss_pct"], floor)
    if plan.dt == BUDGET_DT:
        cheap, figures = within_budget(s, plan.dt, floor)
        assert cheap, f"the swarm's agents cost more than {CPU_BUDGET:g} times the bare exchange's: {figures}"
    assert out.returncode == 0, (out.stderr[-2000:], [e for e in s["expect"] if not e["passed"]], s["timing"])
    # however many steps a slow moment of the machine made it miss (bench realtime measures how many), some set
    # points were on time and the expectations above held
    assert s["timing"]["latency_us"]["sp"]["n"] > 0


def _check_accounting(plan: RunPlan, s: dict) -> None:
    """The timing figures of one real-time run of plan add up."""
    t = s["timing"]
    assert s["clock"] == "realtime" and s["completed"], s["stop"]
    n, steps = len(plan.ids), plan.n_steps
    assert t["steps"] == steps
    # every agent's set point of every step was either in by its deadline (and timed) or a miss
    assert t["latency_us"]["sp"]["n"] + t["deadline_misses"] == steps * n
    assert sum(t["misses_by_agent"].values()) == t["deadline_misses"]
    assert t["late_setpoints"] <= t["deadline_misses"]  # a late one missed its deadline
    assert t["deadline_miss_pct"] == pytest.approx(100 * t["deadline_misses"] / (steps * n))
    # an overloaded run says so, and only such a run
    assert any("deadlines were missed" in w for w in s["warnings"]) == (t["deadline_miss_pct"] > OVERLOADED_PCT)
    # every measurement an agent did not read (DROP congestion control, or its ring of the newest 64 overwritten
    # while it was behind: seen in CI with 90 % of the deadlines missed) is of a step it skipped
    skipped = sum(t["skipped_steps"].values())
    assert steps * n - skipped <= t["latency_us"]["meas"]["n"] <= steps * n, (t["latency_us"]["meas"]["n"], skipped)
    for topic in ("meas", "sp", "state"):
        lat = t["latency_us"][topic]
        assert 1 <= lat["median_us"] <= lat["p99_us"] <= lat["max_us"] < 1e6, (topic, lat)
    components = {"plant", "topology", *(f"agent-{a}" for a in plan.ids)}
    assert set(t["cpu_share"]) == {*components, "launcher"}
    assert all(0 < c < 2.5 for c in t["cpu_share"].values())
    assert set(t["memory_mib"]) == components and all(20 < m < 2000 for m in t["memory_mib"].values())
    assert t["scheduling"].startswith("SCHED_FIFO 20" if rtsched.refusal(21) is None else "normal"), t["scheduling"]


def _sim_s(out: Path) -> float:
    with contextlib.suppress(OSError, ValueError):
        return float(json.loads((out / "summary.json").read_text())["sim_s"])
    return 0.0


def _policies(pid: int) -> dict[str, set[tuple[int, int]]]:
    """{thread name: {(policy, priority)}} of process pid (the main thread is the interpreter's name)."""
    out: dict[str, set[tuple[int, int]]] = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        with contextlib.suppress(OSError):
            name = Path(f"/proc/{pid}/task/{tid}/comm").read_text().strip()
            out.setdefault(name, set()).add((os.sched_getscheduler(int(tid)), os.sched_getparam(int(tid)).sched_priority))
    return out


@pytest.mark.realtime
@pytest.mark.skipif(not hasattr(os, "sched_setscheduler") or rtsched.refusal(21) is not None,
                    reason="this user may not use real-time scheduling (SCHED_FIFO): the swarm runs at normal priority")
def test_the_components_and_the_launcher_run_at_their_real_time_priorities(tmp_path: Path, children_of):
    p = subprocess.Popen([sys.executable, "-m", "voltswarm", "run", str(ROOT / "scenarios/paper-s2.toml"),
                          "--clock", "realtime", "--set", "scenario.duration_s=30", "--out", str(tmp_path), "-q"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline, seen = time.monotonic() + 60, {}
        while _sim_s(tmp_path) <= 0:  # readiness: every component is up, the run has begun
            assert p.poll() is None and time.monotonic() < deadline, p.communicate(timeout=5)
            time.sleep(0.1)
        for pid in children_of(p.pid):
            argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
            seen[argv[3].decode()] = _policies(pid)
        launcher = _policies(p.pid)
    finally:
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=30)
    assert set(seen) == {"plant", "topology", "agent"}, seen
    # Zenoh's receiving thread, started after the process chose its policy, has it; the launcher is at the agents'
    # priority (never starved by them)
    for who, threads in (*seen.items(), ("launcher", launcher)):
        assert threads["rx-0"] == {(os.SCHED_FIFO, 21 if who == "plant" else 20)}, (who, threads)
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["stop"] == "interrupted" and s["timing"]["scheduling"].startswith("SCHED_FIFO 20"), (s["timing"], err)


@pytest.mark.parametrize("component", [["agent", "--id", "1"], ["plant"], ["topology"]])
def test_a_component_refuses_a_priority_out_of_range(component: list[str]):
    out = cli(*component, "--run-id", "r1", "--rt-priority", "0")
    assert out.returncode == 2 and "--rt-priority" in out.stderr and "1–99" in out.stderr, out.stderr


def test_the_inprocess_engine_refuses_real_time_and_says_what_runs_it(tmp_path: Path):
    out = cli("run", str(ROOT / "scenarios/paper-s2.toml"), "--engine", "inprocess", "--clock", "realtime", "--out",
              str(tmp_path))
    assert out.returncode == 2
    assert "--clock" in out.stderr and "--engine swarm" in out.stderr
    assert not (tmp_path / "summary.json").exists()


@pytest.mark.realtime
def test_bench_realtime_reports_each_period_with_the_cpu_of_every_process_next_to_the_bare_exchange():
    out = cli("bench", "realtime", "--seconds", "1", "--periods", "default,0.001", "--rings", "3,4",
              "--ring-periods", "0.02", "--rt-priority", "off", "--json")
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout)
    assert [g["dt_s"] for g in res["grid"]] == [0.01, 0.001]
    for g in res["grid"]:
        sw, bare = g["swarm"], g["bare"]
        assert not sw["failed"] and 0 <= sw["miss_pct"] <= 100 and 0 <= bare["miss_pct"] <= 100
        assert 0 < bare["cpu_cores"] < sw["cpu_cores"] < 2.5  # the swarm does the bare exchange's work and more
    ring = res["rings"][0]
    assert ring["dt_s"] == 0.02 and ring["sizes"][0]["agents"] == 3
    held = [x["agents"] for x in ring["sizes"] if not x["swarm"]["failed"] and x["swarm"]["miss_pct"] <= 1.0]
    assert ring["largest_held"] == (held[-1] if held else None)
    text = cli("bench", "realtime", "--seconds", "1", "--periods", "0.001", "--rings", "3", "--ring-periods",
               "0.02", "--rt-priority", "off")
    assert text.returncode == 0 and "dt 1 ms" in text.stdout and "CPU" in text.stdout, text.stdout


@pytest.mark.parametrize(("args", "word"), [(["--rings", "2"], "--rings"), (["--runs", "0"], "--runs"),
                                           (["--seconds", "-1"], "--seconds"), (["--rings", "x"], "--rings"),
                                           (["--periods", "0"], "--periods"), (["--scenario", "nope.toml"], "--scenario")])
def test_bench_realtime_options_out_of_range_exit_2(args: list[str], word: str):
    out = cli("bench", "realtime", *args)
    assert out.returncode == 2 and "error:" in out.stderr and word in out.stderr, out.stderr


@pytest.mark.realtime
def test_bench_holds_runs_each_scenario_under_each_condition_beside_its_bare_exchange_and_leaves_no_hog():
    out = cli("bench", "holds", "--scenarios", "paper-s2", "--runs", "1", "--conditions", "hogs,off", "--hogs", "1",
              "--json")
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout)
    auto, _ = rtsched.resolve(rtsched.AUTO, realtime=True)
    assert res["conditions"] == {"hogs": auto.describe(), "off": "normal (--rt-priority off)"}
    for condition, rows in res["scenarios"]["paper-s2"].items():
        assert len(rows) == 1, rows
        sw = rows[0]["swarm"]
        # the whole scenario ran as a user runs it, under the condition's scheduling, its expectations judged
        assert sw["exit"] in (0, 1) and 0 <= sw["miss_pct"] <= 100 and 0 <= rows[0]["bare_miss_pct"] <= 100, sw
        assert sw["scheduling"] == res["conditions"][condition], sw
        assert sum(w[2] for w in sw["missed_at"]) == sw["misses"], sw  # when, for every miss (fewer than 50 batches)
        # the host's share of the CPU time, over the run, over each missed batch and over the bare exchange (Linux)
        assert 0 <= sw["steal_pct"] <= 100 and 0 <= rows[0]["bare_steal_pct"] <= 100, rows
        # (null for a batch that came within the same clock tick as the one before: the launcher took them together)
        assert all(w[3] is None or 0 <= w[3] <= 100 for w in sw["missed_at"]), sw
    hogs = [p for p in Path("/proc").iterdir() if p.name.isdigit() and b"voltswarm-bench-hog-" in _cmdline(p)]
    assert not hogs, hogs


def _cmdline(proc: Path) -> bytes:
    try:
        return (proc / "cmdline").read_bytes()
    except OSError:
        return b""


@pytest.mark.parametrize(("args", "word"), [(["--conditions", "calm"], "--conditions"), (["--runs", "0"], "--runs"),
                                           (["--hogs", "-1"], "--hogs"), (["--scenarios", "nope"], "--scenarios")])
def test_bench_holds_bad_options_exit_2_naming_them(args: list[str], word: str):
    out = cli("bench", "holds", *args)
    assert out.returncode == 2 and "error:" in out.stderr and word in out.stderr, out.stderr
