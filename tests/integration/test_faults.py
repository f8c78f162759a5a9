"""Scripted process faults on the swarm: the shipped fault scenario in lockstep (the same bytes every run) and in
real time, killing the plant server, and the engines that refuse faults."""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from support import calibrate, cli, held, not_held

from voltswarm.runtime.timeouts import FAULT_LATE_S, RESUME_GRACE_S
from voltswarm.scenario.plan import load_plan

ROOT = Path(__file__).resolve().parents[2]
FAULTS = ROOT / "scenarios/faults.toml"
PLANT_KILL = ROOT / "tests/data/plant-kill.toml"


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def _between(rows: list[dict[str, str]], t0: float, t1: float) -> list[dict[str, str]]:
    return [r for r in rows if t0 <= float(r["t"]) < t1]


def test_engines_that_cannot_run_faults_refuse_them_with_exit_2(tmp_path: Path):
    out = cli("run", str(FAULTS), "--engine", "inprocess", "--out", str(tmp_path))
    assert out.returncode == 2 and "[[faults]]" in out.stderr and "swarm only" in out.stderr, out.stderr
    out = cli("record", str(FAULTS), "--run-id", "r1", "--out", str(tmp_path))
    assert out.returncode == 2 and "need the launcher" in out.stderr, out.stderr
    assert not (tmp_path / "trace.csv").exists()


def _check_fault_results(summary: dict, realtime: bool) -> None:
    """summary.json `faults`: each fault of the scenario as the launcher did it, in the scenario's order; in real time
    each signal within the launcher's fallback (FAULT_LATE_S) of its time on the wall clock; a restarted process up."""
    got = [(f["target"], f["action"], f["t_s"], f["until_s"]) for f in summary["faults"]]
    assert got == [("topology", "kill", 2.0, 2.5), ("agent-3", "kill", 3.0, 4.5), ("agent-4", "pause", 6.0, 8.0)]
    walls = [t for f in summary["faults"] for t in (f["done_s"], f["back_s"])]
    assert all(t is not None for t in walls) and walls == sorted(walls)
    for f in summary["faults"]:
        assert (f["up_s"] is not None and 0 < f["up_s"] < 60) == (f["action"] == "kill"), f
        if realtime:  # the plant asks at the step's start; the launcher does it FAULT_LATE_S after at the latest
            assert 0 <= f["done_s"] - f["t_s"] <= FAULT_LATE_S + 0.5, f
            assert 0 <= f["back_s"] - f["until_s"] <= FAULT_LATE_S + 0.5, f


@pytest.mark.parametrize("runs", [1, pytest.param(2, marks=pytest.mark.slow)])
def test_the_fault_scenario_passes_in_lockstep_with_the_same_bytes_every_run(runs: int, tmp_path: Path):
    """A kill and restart of agent 3, of the topology controller, and a pause of agent 4, in lockstep: every
    expectation holds, the launcher did each fault at its step, and (slow tier) a second run has the same bytes."""
    traces = []
    for run in ("a", "b")[:runs]:
        for _attempt in range(2):
            out = cli("run", str(FAULTS), "--out", str(tmp_path / run), "-q")
            # a known, not yet fixed failure (docs/concepts/swarm.md, Process faults): once in about 30 lockstep runs the
            # recorder waits for a row of agent 4 from the step of its pause and the run ends with exit 3 after
            # 60 s; one retry
            if out.returncode == 0 or "no progress for 60 s" not in out.stderr:
                break
        assert out.returncode == 0, out.stdout + out.stderr
        traces.append((tmp_path / run / "trace.csv").read_bytes())
    assert traces[0] == traces[-1]
    summary = json.loads((tmp_path / "a/summary.json").read_text())
    assert summary["completed"] and all(e["passed"] for e in summary["expect"])
    _check_fault_results(summary, realtime=False)
    rows = _rows(tmp_path / "a/trace.csv")
    # agent 3's process is dead over [3, 4.5) s: no controller, so no state; its IIDG is still measured
    dead = _between(rows, 3.0, 4.5)
    assert dead and all(r["x1_3"] == "" and r["rho_3"] == "" and r["dq_3_mvar"] != "" for r in dead)
    assert all(r["x1_3"] != "" for r in _between(rows, 4.5, 10.01))
    # agent 4 hangs over [6, 8) s: its controller frozen, its rows hold its state
    hung = _between(rows, 6.0, 8.0)
    assert len({(r["x1_4"], r["x2_4"], r["rho_4"]) for r in hung}) == 1
    assert len({r["x1_4"] for r in _between(rows, 8.0, 10.01)}) > 1


@pytest.mark.realtime
def test_the_fault_scenario_passes_in_real_time(tmp_path: Path):
    """Judged when the machine, calibrated first with the bare exchange of as many agents at the same period, can
    hold the period: then every expectation holds and the restart's and the pause's timing add up."""
    plan = load_plan(FAULTS)
    floor = calibrate(len(plan.ids), plan.dt, plan.channel.comm_period)
    if not held(floor):
        pytest.skip(not_held(floor, "the fault scenario in real time"))
    for _retry in range(2):
        out = cli("run", str(FAULTS), "--clock", "realtime", "--out", str(tmp_path), "-q")
        # a known, not yet fixed failure (docs/concepts/swarm.md, Process faults): now and then the agent resumed after
        # its 2 s pause never hears the plant server again and the run ends with exit 3 after 60 s; one retry
        if out.returncode == 0 or "no progress for 60 s" not in out.stderr:
            break
    summary = json.loads((tmp_path / "summary.json").read_text())
    rows = _rows(tmp_path / "trace.csv")
    _check_realtime_accounting(summary, rows)
    assert out.returncode == 0, (out.stdout + out.stderr, summary["timing"]["deadline_miss_pct"], floor)
    _check_realtime_timing(summary, rows)


def _check_realtime_accounting(summary: dict, rows: list[dict[str, str]]) -> None:
    """The laws of a real-time fault run that hold however late the machine ran it."""
    assert summary["clock"] == "realtime" and summary["completed"], summary["stop"]
    _check_fault_results(summary, realtime=True)
    t, dt = summary["timing"], summary["control_period_s"]
    # every agent's set point of every step was timed on arrival, a miss, or not awaited because a fault had its
    # process dead (agent 3: 1.5 s, and its restart) or paused (agent 4: 2 s, until it answered the plant again)
    assert t["steps"] == round(10.0 / dt)
    assert t["latency_us"]["sp"]["n"] + t["deadline_misses"] + sum(t["absent_steps"].values()) == 4 * t["steps"]
    assert t["absent_steps"]["1"] == t["absent_steps"]["2"] == 0
    assert any(r["x1_3"] == "" for r in _between(rows, 3.0, 4.5))
    # agent 3 is absent from its kill (3 s) at least until its restart; agent 4 for its pause (from 6 s)
    assert t["absent_steps"]["3"] >= round(1.5 / dt) and t["absent_steps"]["4"] >= round(2.0 / dt)


def _check_realtime_timing(summary: dict, rows: list[dict[str, str]]) -> None:
    """What a real-time fault run shows when the machine kept its time: the expectations held, and the restarted
    and the resumed agent were awaited again as soon as they answered the plant."""
    assert all(e["passed"] for e in summary["expect"]), [e for e in summary["expect"] if not e["passed"]]
    t, dt = summary["timing"], summary["control_period_s"]
    # agent 3 is absent from its kill (3 s) until its restarted process answered the plant, just before its
    # controller's first step (its first row with a state, a row every 10 ms; a fresh process's first steps are
    # slow: up to 60 ms were seen), however long its start took
    back = next(round(float(r["t"]) / dt) for r in _between(rows, 4.5, 10.01) if r["x1_3"] != "")
    kill, row = round(3.0 / dt), max(1, round(0.01 / dt))
    assert back - kill - round(0.2 / dt) <= t["absent_steps"]["3"] <= back - kill + row, (back, t["deadline_miss_pct"])
    # agent 4 from its pause (6 s) until it answered again, within the launcher's grace for a resumed process
    assert t["absent_steps"]["4"] <= round((2.0 + RESUME_GRACE_S) / dt), t["deadline_miss_pct"]


@pytest.mark.realtime
def test_killing_the_plant_server_ends_the_run_with_exit_3_naming_it_within_5_s(tmp_path: Path, run_ids,
                                                                                children_of):
    proc = subprocess.Popen([sys.executable, "-m", "voltswarm", "run", str(PLANT_KILL), "--clock", "realtime",
                             "--out", str(tmp_path), "-q"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    kids: dict[int, str] = {}
    plant = None
    deadline = time.monotonic() + 120
    while plant is None and time.monotonic() < deadline:  # the plant server's process
        kids |= children_of(proc.pid)
        for pid in kids:
            try:
                if b"plant" in Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0"):
                    plant = pid
            except OSError:
                pass
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.02)
    assert plant is not None, "the plant server did not start within 120 s"
    while Path(f"/proc/{plant}").exists() and Path(f"/proc/{plant}/stat").read_text().split()[2] != "Z":
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.01)
    t_kill = time.monotonic()
    _, err = proc.communicate(timeout=30)
    took = time.monotonic() - t_kill
    assert proc.returncode == 3, err
    assert took < 5.0, f"the launcher took {took:.1f} s after the plant's kill to exit"
    assert "plant" in err and "killed by the scenario's fault at step" in err and "(t = 2 s)" in err, err
    assert not set(kids.values()) & run_ids(), "a process of the run survived the launcher"
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["stop"] == "error" and not summary["completed"] and "plant" in summary["error"]
    rows = _rows(tmp_path / "trace.csv")
    assert rows and float(rows[-1]["t"]) <= 2.0 + 1e-9 and len(rows) > 100
    plan = load_plan(PLANT_KILL)
    for a in plan.agents:  # every agent's last set point is one its IIDG may hold
        t = a.controller.tracker
        assert t is not None
        vn = float(rows[-1][f"vn_{a.id}_pu"])
        assert math.isfinite(vn) and t.vn_limits[0] / t.v_nom <= vn <= t.vn_limits[1] / t.v_nom


def test_a_run_interrupted_before_its_faults_lists_them_as_not_done(tmp_path: Path):
    """Ctrl-C while the swarm starts: summary.json still lists every planned fault, none done."""
    proc = subprocess.Popen([sys.executable, "-m", "voltswarm", "run", str(FAULTS), "--out", str(tmp_path), "-q"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.monotonic() + 120
    while not (tmp_path / "trace.csv").exists():  # readiness: the run has begun recording (its first fault is 2 s on)
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate(timeout=5)
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 3, err
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["stop"] == "interrupted"
    assert [(f["target"], f["done_s"], f["back_s"]) for f in summary["faults"]] == [
        ("topology", None, None), ("agent-3", None, None), ("agent-4", None, None)]


def _realtime_s2(seconds: float, out: Path) -> subprocess.Popen[str]:
    """paper-s2 for `seconds` in real time, started as a user does."""
    return subprocess.Popen([sys.executable, "-m", "voltswarm", "run", str(ROOT / "scenarios/paper-s2.toml"),
                             "--clock", "realtime", "--set", f"scenario.duration_s={seconds}", "--out", str(out), "-q"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _when_past(proc: subprocess.Popen[str], out: Path, t_s: float, find: Callable[[], int | None]
               ) -> tuple[int, float]:
    """Wait until the run's trace is past t_s (a row every 10 ms; the trace lags the run a little) and find() has
    found its process: (that pid, the simulated time the trace had reached)."""
    deadline = time.monotonic() + 120
    pid = None
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()
        pid = pid or find()
        trace = out / "trace.csv"
        rows = trace.read_text().count("\n") if trace.exists() else 0
        if pid is not None and rows > t_s / 0.01:
            return pid, rows * 0.01
        time.sleep(0.05)
    raise AssertionError(f"the run did not reach {t_s:g} s with its process found within 120 s")


def _agent_pid(launcher: int, agent: str, children_of: Callable[[int], dict[int, str]]) -> int | None:
    for pid in children_of(launcher):
        try:
            argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"agent" in argv and argv[argv.index(b"--id") + 1:argv.index(b"--id") + 2] == [agent.encode()]:
            return pid
    return None


@pytest.mark.slow
def test_an_agent_killed_from_outside_in_real_time_is_survived_to_the_end_then_named(tmp_path: Path, children_of):
    """The paper's point, without a scripted fault: SIGKILL agent 3 of a real-time paper-s2 run from outside at
    about 3 s. The run goes on to its planned end with the other three regulating (the pilot voltage within its
    ±0.5 % band at the end), agent 3's rows are empty from its death on, summary.json lists the crash, and the
    launcher exits 3 naming it (a harness still sees it)."""
    out = tmp_path / "run"
    proc = _realtime_s2(8.0, out)
    try:
        victim, _ = _when_past(proc, out, 3.0, lambda: _agent_pid(proc.pid, "3", children_of))
        t_kill = time.monotonic()
        os.kill(victim, signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 3, stdout + stderr
    assert "agent-3" in stderr and "died during the run" in stderr, stderr
    assert time.monotonic() - t_kill < 5.0 + 8.0  # it ran to the end (8 s of simulated time), not more
    s = json.loads((out / "summary.json").read_text())
    assert s["completed"] and s["stop"] == "end", s
    assert [(c["component"], c["status"]) for c in s["crashes"]] == [("agent-3", -9)]
    assert 2.5 < s["crashes"][0]["t_s"] < 8.0
    assert abs(s["metrics"]["v_pilot_final_pu"] - 1.0) * 100 <= 0.5  # the three others still regulate
    with (out / "trace.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert float(rows[-1]["t"]) == pytest.approx(8.0)
    dead = [r for r in rows if float(r["t"]) > s["crashes"][0]["t_s"] + 1.0]
    assert dead and all(r["x1_3"] == "" for r in dead)  # empty from its death on
    assert all(r["x1_1"] != "" and r["x1_2"] != "" and r["x1_4"] != "" for r in rows)
    assert any("died during the run" in w for w in s["warnings"])


def _component_pid(launcher: int, component: str, children_of: Callable[[int], dict[int, str]]) -> int | None:
    if component.startswith("agent-"):
        return _agent_pid(launcher, component.removeprefix("agent-"), children_of)
    for pid in children_of(launcher):
        try:
            argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if len(argv) > 3 and argv[3] == component.encode():  # python -m voltswarm <component> ...
            return pid
    return None


def _paused_for_3_s(proc: subprocess.Popen[str], out: Path, find: Callable[[], int | None], group: bool
                    ) -> tuple[str, str, float, float, float]:
    """Once the run's trace is past 2 s, SIGSTOP the process find() gives (its process group if `group`) for 3 s,
    then wait for the run's end: (stdout, stderr, when it was paused, the trace's time then, when the run ended)."""
    try:
        pid, t_rows = _when_past(proc, out, 2.0, find)
        t_stop = time.monotonic()
        signal_it = os.killpg if group else os.kill
        signal_it(pid, signal.SIGSTOP)
        time.sleep(3.0)
        signal_it(pid, signal.SIGCONT)
        stdout, stderr = proc.communicate(timeout=120)
        return stdout, stderr, t_stop, t_rows, time.monotonic()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.slow
@pytest.mark.parametrize("component", ["topology", "agent-3"])
def test_an_unscripted_pause_in_real_time_ends_as_a_run_not_as_a_hang(component: str, tmp_path: Path, children_of):
    """SIGSTOP the topology controller, or an agent, of a real-time paper-s2 run for 3 s from outside (no fault in
    the scenario): its peers drop it when its lease expires and it rejoins when it is back. The run ends within 5 s of
    its planned end with exit 0 or 1 (its expectations), never 3 (a 60 s hang, or 'left the run')."""
    out = tmp_path / "run"
    seconds = 8.0
    proc = _realtime_s2(seconds, out)
    stdout, stderr, t_stop, t_rows, ended = _paused_for_3_s(
        proc, out, lambda: _component_pid(proc.pid, component, children_of), group=True)
    assert proc.returncode in (0, 1), stdout + stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["completed"] and s["stop"] == "end", s
    assert ended <= t_stop + (seconds - t_rows) + 5.0, (ended - t_stop, seconds - t_rows, stderr)


@pytest.mark.slow
def test_rows_a_paused_launcher_missed_in_real_time_are_recovered_not_written_empty(tmp_path: Path):
    """SIGSTOP the launcher (coordinator and recorder) of a default (secure) real-time paper-s2 run for 3 s: the
    others keep running, their transports to it close when the lease (1 s) expires, and what they publish meanwhile
    never reaches it. The recorder gets every trace row back from the publishers' caches once it is back (zenoh-ext
    advanced publisher and subscriber): no row is lost, none is empty, and the components waited for their
    coordinator. Before the recovery, the 300 rows of the pause were written empty and counted as lost."""
    out = tmp_path / "run"
    seconds = 8.0
    proc = _realtime_s2(seconds, out)
    stdout, stderr, *_ = _paused_for_3_s(proc, out, lambda: proc.pid, group=False)  # the launcher alone
    assert proc.returncode in (0, 1), stdout + stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["completed"] and s["stop"] == "end" and s["security"].startswith("mutual TLS"), s
    assert s["timing"]["lost_rows"] == {}, s["timing"]
    with (out / "trace.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == round(seconds / 0.01) + 1
    cols = ["v_pilot_pu", *(f"x1_{a}" for a in "1234")]
    assert all(r[c] not in ("", "nan") for r in rows for c in cols)


@pytest.mark.slow
def test_bench_stress_lockstep_beside_hogs_with_an_agent_and_the_recorder_paused_keeps_the_inprocess_trace():
    """`voltswarm bench stress`, small: paper-s2 cut to 20 s in lockstep beside a CPU hog, agent 2 and then the
    launcher (coordinator and recorder) SIGSTOPped for 1.5 s mid-run, then a run in a row without pauses: each
    completes with the in-process engine's trace byte for byte (with the real-time lease of 1 s in lockstep, such
    pauses closed transports, lost queued messages and stalled the run)."""
    out = cli("bench", "stress", "--scenarios", "paper-s2", "--runs", "1", "--hogs", "1", "--pause", "1.5",
              "--seconds", "20", "--repeat", "1", "--json")
    assert out.returncode == 0, out.stdout + out.stderr
    res = json.loads(out.stdout)
    (run,) = res["scenarios"]["paper-s2"]
    assert run["identical"] and run["exit"] == 0 and run["paused"] == ["agent-2", "launcher"], run
    assert [(x["exit"], x["identical"]) for x in res["repeat"]["results"]] == [(0, True)]
