"""`voltswarm soak`: the churn happens as planned, the windows say what the trace says, the memory samples are the
processes' own, restarted agents come back, an interrupted soak leaves readable files and no process, bad options
are named (exit 2); and in the soak tier (--run-soak) a 10-minute soak meets the acceptance: every process's resident
memory flat within 10 % after its warm-up, no window failed, every restarted agent back within 1 s of its restarted
controller's first step."""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pytest
from support import cli as _cli

if TYPE_CHECKING:
    from conftest import Tagged

from voltswarm.results.summary import OVERLOADED_PCT
from voltswarm.runtime.timeouts import FAULT_LATE_S
from voltswarm.scenario.plan import load_plan
from voltswarm.soak.procwatch import component_of

ROOT = Path(__file__).resolve().parents[2]
PAPER_S2 = ROOT / "scenarios/paper-s2.toml"
# a soak of 36 s: 10 s of warm-up (the scenario's story, 4 s, and its settling), then, with this seed, agent 2 killed
# at 18.9 s and restarted at 20.3 s, and links 1–4 and 1–2 down for 1.2 and 1 s, one disturbance at a time
SHORT = ["--hours", "0.01", "--window", "10", "--kill-every", "12", "--down", "1,1.5", "--link-every", "8",
         "--link-down", "1,1.5", "--grace", "1.5", "--sample-every", "1", "--seed", "10"]


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def _soak(out: Path, args: list[str], tagged: Tagged, timeout: float,
          watch: Callable[[int], None] | None = None) -> tuple[int, str]:
    """Run a soak in its own process with a tag; `watch(pid)` is called while it runs; (exit status, stderr).
    No process started with the tag may outlive it."""
    tag = uuid.uuid4().hex
    p = subprocess.Popen([sys.executable, "-m", "voltswarm", "soak", str(PAPER_S2), *args, "--out", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env={**os.environ, "VOLTSWARM_TEST_TAG": tag})
    deadline = time.monotonic() + timeout
    try:
        while p.poll() is None and time.monotonic() < deadline:
            if watch is not None:
                watch(p.pid)
            time.sleep(0.2)
        stdout, stderr = p.communicate(timeout=max(1.0, deadline - time.monotonic()))
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    tagged.assert_gone(tag, "the soak")
    return p.returncode, stdout + stderr


# -- bad input ----------------------------------------------------------------------------------------


BAD = [
    (["--hours", "0"], "--hours", "must be > 0"),
    (["--hours", "-1"], "--hours", "must be > 0"),
    (["--hours", "0.001"], "--hours", "leaves nothing after the warm-up"),
    (["--hours", "1", "--kill-every", "5"], "--kill-every", "give at least 20 s"),
    (["--hours", "1", "--link-every", "3", "--link-down", "1,2"], "--link-every", "give at least 8 s"),
    (["--hours", "1", "--down", "5,1"], "--down", "0 < MIN ≤ MAX"),
    (["--hours", "1", "--window", "0"], "--window", "must be > 0"),
    (["--hours", "1", "--warmup", "2"], "--warmup", "shorter than the scenario's own story"),
    (["--hours", "1", "--set", "scenario.duration_s=100"], "--set", "--hours"),
    (["--hours", "0.02"], "--hours", "leaves no room for a kill after the"),  # 72 s: a kill every 60 s on average
    (["--hours", "1", "--timeout", "inf"], "--timeout", "at most 3600"),
]


def test_bad_options_exit_2_naming_the_option(tmp_path: Path):
    for k, (args, opt, what) in enumerate(BAD):
        out = _cli("soak", str(PAPER_S2), *args, "--out", str(tmp_path / str(k)))
        assert out.returncode == 2, (args, out.stderr)
        assert opt in out.stderr and what in out.stderr, (args, out.stderr)
    assert not any((tmp_path / str(k)).exists() for k in range(len(BAD)))  # nothing written, nothing run


def test_a_scenario_the_windows_cannot_judge_or_that_is_missing_exits_2(tmp_path: Path):
    out = _cli("soak", str(ROOT / "scenarios/paper-s1.toml"), "--hours", "1", "--out", str(tmp_path / "s1"))
    assert out.returncode == 2 and "paper-s1.toml" in out.stderr and "no expectation a soak can judge" in out.stderr, \
        out.stderr
    out = _cli("soak", str(ROOT / "scenarios/no-such.toml"), "--hours", "1", "--out", str(tmp_path / "none"))
    assert out.returncode == 2 and "no-such.toml" in out.stderr and "no such scenario file" in out.stderr, out.stderr


# -- a short soak -------------------------------------------------------------------------------------


def _consensus(live: dict[str, bool], up: dict[tuple[str, str], bool], leaders: set[str]) -> set[str]:
    """The live agents connected to a live leader through links up between live agents."""
    reach = {a for a in leaders if live[a]}
    grew = True
    while grew:
        grew = False
        for (a, b), ok in up.items():
            if ok and live[a] and live[b] and (a in reach) != (b in reach):
                reach |= {a, b}
                grew = True
    return reach


def _check_windows_against_the_trace(out: Path, soak: dict) -> None:
    """Every window's samples, judged samples, largest pilot deviation and largest spread, recomputed from trace.csv
    and the disturbances soak.json lists."""
    plan = load_plan(out / "scenario.toml")
    alpha = {a.id: a.controller.tracker.alpha for a in plan.agents if a.controller.tracker is not None}
    leaders = {plan.ids[i] for i in plan.leaders}
    links = [tuple(k.split("_")[1:]) for k in _rows(out / "trace.csv")[0] if k.startswith("link_")]
    rows = _rows(out / "trace.csv")
    pauses: list[tuple[str, float, float]] = []
    dist = sorted(d["t_s"] for w in soak["windows"] for d in w["disturbances"])
    v_ref = plan.metrics.v_ref_pu
    for w in soak["windows"]:
        last = w["index"] == len(soak["windows"]) - 1
        mine = [r for r in rows if w["t0_s"] <= float(r["t"]) < w["t1_s"] or (last and float(r["t"]) == w["t1_s"])]
        assert w["samples"] == len(mine), w["index"]
        judged, dev, spread = 0, [], []
        for r in mine:
            t = float(r["t"])
            before = [d for d in dist if d <= t + 1e-9]
            if t < soak["judge_from_s"] - 1e-9 or (before and t - before[-1] < soak["grace_s"] - 1e-9):
                continue
            judged += 1
            live = {a: r[f"x1_{a}"] != "" and not any(p == a and t0 <= t < t1 for p, t0, t1 in pauses)
                    for a in plan.ids}
            cons = _consensus(live, {lk: r[f"link_{lk[0]}_{lk[1]}"] == "1" for lk in links}, leaders)
            dev.append(abs(float(r["v_pilot_pu"]) - v_ref) / v_ref * 100)
            share = np.array([float(r[f"dq_{a}_mvar"]) * 1e6 / alpha[a] for a in plan.ids if a in cons])
            if share.size >= 2:
                spread.append((share.max() - share.min()) / abs(share.mean()) * 100)
        assert w["judged"] == judged, w["index"]
        assert (w["pilot_dev_max_pct"] is None) == (not dev)
        if dev:  # the trace holds 12 significant digits
            assert w["pilot_dev_max_pct"] == pytest.approx(max(dev), rel=1e-6, abs=1e-9), w["index"]
            assert w["spread_max_pct"] == pytest.approx(max(spread), rel=1e-6, abs=1e-9), w["index"]
        assert w["status"] == ("fail" if w["failures"] else "pass" if judged else "not judged")
        assert (w["pilot_dev_max_pct"] or 0) <= 0.5 or any("pilot voltage" in f for f in w["failures"])


def _check_churn_against_the_faults_and_the_trace(out: Path, soak: dict, summary: dict) -> None:
    """The planned kills are the run's faults, done; the killed agent's rows are empty while it is dead, and its
    restarted controller's first row is where soak.json says it came back."""
    kills = [e for e in soak["churn"]["events"] if e["kind"] == "kill"]
    assert kills and len([e for e in soak["churn"]["events"] if e["kind"] == "link"]) >= 2
    faults = {(f["target"], round(f["t_s"], 6), round(f["until_s"], 6)): f for f in summary["faults"]}
    rows = _rows(out / "trace.csv")
    for e in kills:
        f = faults[(e["target"], round(e["t_s"], 6), round(e["until_s"], 6))]
        assert f["action"] == "kill" and f["done_s"] is not None and f["back_s"] is not None and 0 < f["up_s"] < 60
        # in real time the plant asks for it when the step begins, the launcher does it FAULT_LATE_S later at the latest
        assert 0 <= f["done_s"] - f["t_s"] <= FAULT_LATE_S + 0.5 and 0 <= f["back_s"] - f["until_s"] <= FAULT_LATE_S + 0.5, f
        agent = e["target"].removeprefix("agent-")
        out_rows = [r for r in rows if e["t_s"] <= float(r["t"]) < e["until_s"]]
        first = next(j for j, r in enumerate(out_rows) if r[f"x1_{agent}"] == "")  # its controller's rows stop ...
        assert float(out_rows[first]["t"]) <= e["t_s"] + FAULT_LATE_S + 0.5, e
        assert all(r[f"x1_{agent}"] == "" for r in out_rows[first:]), e  # ... until its restart, at least
        rj = next(r for r in soak["rejoins"] if r["agent"] == agent and r["restart_s"] == pytest.approx(e["until_s"]))
        first = next(float(r["t"]) for r in rows if float(r["t"]) >= e["until_s"] and r[f"x1_{agent}"] != "")
        assert rj["first_step_s"] == pytest.approx(first, abs=1e-9), (rj, first)
        assert rj["ok"] is True and rj["rejoin_s"] is not None and 0 <= rj["rejoin_s"] <= 1.0, json.dumps(rj)
    links = [e for e in soak["churn"]["events"] if e["kind"] == "link"]
    for e in links:  # a link outage is the link's column at 0 over its steps; the row at t shows the step before it
        col = f"link_{e['target'].replace('-', '_')}"
        assert all(r[col] == "0" for r in rows if e["t_s"] + 1e-9 < float(r["t"]) <= e["until_s"] + 1e-9), e


def _check_processes(soak: dict, launcher: int, seen: dict[int, str],
                     rss_seen: dict[int, list[tuple[float, int]]]) -> None:
    """The sampled pids are the launcher and the components the test saw as its children (a restarted agent a new
    pid, a new life), with the resident memory the test itself read from /proc for the same pid at the same moment."""
    procs = soak["processes"]
    by = {p["pid"]: p for p in procs}
    assert by[launcher]["name"] == "launcher"
    assert {pid: p["name"] for pid, p in by.items() if pid != launcher} == seen
    kills = [e for e in soak["churn"]["events"] if e["kind"] == "kill"]
    for name in {p["name"] for p in procs}:
        lives = sorted(p["life"] for p in procs if p["name"] == name)
        assert lives == list(range(1, 2 + sum(1 for e in kills if e["target"] == name))), (name, lives)
    t0, matched, total = soak["samples_t0_monotonic_s"], 0, 0
    for pid, readings in rss_seen.items():  # the watch's values are what the test read from /proc at the same moment
        s = by[pid]["samples"]
        for wall, mib in zip(s["wall_s"], s["rss_mib"], strict=True):
            total += 1
            near = [kib / 1024 for t, kib in readings if abs(t - (t0 + wall)) <= 0.25]  # one clock, system-wide
            if len(near) >= 2 and max(near) <= 1.05 * min(near):  # where it was steady (not while starting)
                matched += 1
                assert 0.95 * min(near) <= mib <= 1.05 * max(near), (by[pid]["name"], wall, mib, near)
    assert matched >= total / 3, (matched, total)  # the test reads every 0.2 s, the watch every 1 s
    for p in procs:
        s = p["samples"]
        assert s["cpu_s"] == sorted(s["cpu_s"]) and s["wall_s"] == sorted(s["wall_s"])
        # a life's first sample may come in the first milliseconds after its exec, before Python has loaded (VmRSS
        # then under 1 MiB); every later one is of a Python process that has imported voltswarm
        assert all(0 < v < 4000 for v in s["rss_mib"]) and all(v > 5 for v in s["rss_mib"][1:]), (p["name"], s)


def _watcher(seen: dict[int, str], rss: dict[int, list[tuple[float, int]]], pid: list[int]) -> Callable[[int], None]:
    """What the test itself reads from /proc while the soak runs: its launcher's pid, each child component's pid and
    name, and their VmRSS (KiB) with the time it was read (monotonic s)."""

    def watch(launcher: int) -> None:
        pid[:] = [launcher]
        for d in Path("/proc").iterdir():
            if not d.name.isdigit():
                continue
            try:
                stat = (d / "stat").read_text()
                if int(stat[stat.rfind(")") + 2:].split()[1]) != launcher:
                    continue
                status = (d / "status").read_text()
            except (OSError, ValueError):
                continue
            name = component_of(int(d.name))
            kib = next((int(x.split()[1]) for x in status.splitlines() if x.startswith("VmRSS:")), None)
            if name is not None and kib is not None:
                seen[int(d.name)] = name
                rss.setdefault(int(d.name), []).append((time.monotonic(), kib))
    return watch


def _not_real_time(code: int, summary: dict, soak: dict) -> str:
    """Why a soak that did not pass was not run in real time by the machine, or "": more than half of all deadlines
    missed, or every failing window missed more than half of its own (on these shared 2-core machines a burst of
    load does that, and the controller's timing then says nothing about the controller)."""
    if code == 0:
        return ""
    if summary["timing"]["deadline_miss_pct"] > OVERLOADED_PCT:
        return f"the machine missed {summary['timing']['deadline_miss_pct']:.0f} % of the deadlines: not real time"
    failing = [w for w in soak["windows"] if w["failures"]]
    if failing and all(w["overloaded"] for w in failing):
        return "the soak failed only in windows the machine did not run in real time: " + json.dumps(
            [(w["index"], round(w["deadline_miss_pct"]), w["failures"]) for w in failing])
    return ""


@pytest.mark.slow
def test_a_short_soak_kills_restarts_judges_and_samples_what_happened(tmp_path: Path, tagged):
    for attempt in range(2):
        out = tmp_path / f"a{attempt}"
        seen: dict[int, str] = {}
        rss: dict[int, list[tuple[float, int]]] = {}
        launcher: list[int] = []
        code, text = _soak(out, SHORT, tagged, 150, _watcher(seen, rss, launcher))
        summary = json.loads((out / "summary.json").read_text())
        assert code in (0, 1), text[-3000:]
        soak = json.loads((out / "soak.json").read_text())
        not_rt = _not_real_time(code, summary, soak)
        if not not_rt:
            break
        if attempt == 1:
            pytest.skip(not_rt)
    crit = {c["name"]: c["passed"] for c in soak["criteria"]}
    assert (code == 0) == all(crit.values()) == (soak["verdict"] == "pass"), (code, soak["criteria"])
    assert summary["completed"] and summary["clock"] == "realtime" and summary["sim_s"] == pytest.approx(36.0)
    assert len(soak["windows"]) == 4 and soak["windows"][0]["status"] == "not judged"  # the warm-up
    assert all(f"window {k}/4" in text for k in range(1, 5))  # a progress line per window
    _check_windows_against_the_trace(out, soak)
    _check_churn_against_the_faults_and_the_trace(out, soak, summary)
    _check_processes(soak, launcher[0], seen, rss)
    assert crit["rejoin"] and crit["windows"] and crit["completed"], soak["criteria"]
    assert soak["messages"]["sp"] > 0 and soak["comm"]["sent"] > 0
    assert sum(w["deadline_misses"] for w in soak["windows"]) == summary["timing"]["deadline_misses"]
    assert (out / "soak.md").read_text().startswith(f"# Soak of paper-s2: {soak['verdict'].upper()}")
    assert (out / "soak.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    again = load_plan(out / "scenario.toml")  # the soak as an ordinary scenario, its churn as ordinary faults
    assert [(f.target, f.action, round(f.k * again.dt, 6)) for f in again.faults] == \
        [(e["target"], "kill", round(e["t_s"], 6)) for e in soak["churn"]["events"] if e["kind"] == "kill"]


@pytest.mark.slow
@pytest.mark.parametrize("sig, after", [(signal.SIGINT, "window 2/"), (signal.SIGTERM, "")])
def test_an_interrupted_soak_leaves_what_it_recorded_and_no_process(sig: signal.Signals, after: str, tmp_path: Path,
                                                                    tagged):
    """SIGINT once the second window is under way (its first closed), SIGTERM while the swarm starts: exit 130,
    summary.json, trace.csv, soak.json and soak.md readable, and no process left."""
    tag = uuid.uuid4().hex
    out = tmp_path / "soak"
    p = subprocess.Popen([sys.executable, "-m", "voltswarm", "soak", str(PAPER_S2), *SHORT, "--out", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env={**os.environ, "VOLTSWARM_TEST_TAG": tag})
    try:
        assert p.stderr is not None
        if after:
            for line in p.stderr:  # the progress lines
                if line.startswith("window 1/"):
                    break
        else:  # readiness: the soak's run has written its first rows
            deadline = time.monotonic() + 120
            while not (out / "trace.csv").exists() or len((out / "trace.csv").read_text().splitlines()) < 2:
                assert p.poll() is None and time.monotonic() < deadline, p.communicate(timeout=5)
                time.sleep(0.05)
        p.send_signal(sig)
        stdout, stderr = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    tagged.assert_gone(tag, "the soak")
    assert p.returncode == 130, stdout + stderr
    assert "INTERRUPTED" in stdout
    summary = json.loads((out / "summary.json").read_text())
    soak = json.loads((out / "soak.json").read_text())
    assert summary["stop"] == "interrupted" and not summary["completed"]
    assert soak["verdict"] == "interrupted" and soak["sim_s"] == pytest.approx(summary["sim_s"], abs=1e-9)
    rows = _rows(out / "trace.csv")
    if after:
        assert 10.0 <= summary["sim_s"] < 36.0 and len(soak["windows"]) >= 1
        assert float(rows[-1]["t"]) == pytest.approx(summary["sim_s"], abs=1e-9)
        assert soak["windows"][-1]["partial"]
    assert (out / "soak.md").read_text().startswith("# Soak of paper-s2: INTERRUPTED")
    assert any(p["name"] == "launcher" for p in soak["processes"])


# -- the acceptance: 10 minutes -----------------------------------------------------------------------


@pytest.mark.soak
@pytest.mark.timeout(2400)
def test_a_10_minute_soak_holds_flat_memory_every_window_and_every_rejoin(tmp_path: Path, tagged):
    args = ["--hours", "0.1666667", "--window", "60", "--kill-every", "30", "--link-every", "20"]
    for attempt in range(2):
        out = tmp_path / f"a{attempt}"
        code, text = _soak(out, args, tagged, 1200)
        summary = json.loads((out / "summary.json").read_text())
        if code == 0 or summary["timing"]["deadline_miss_pct"] <= OVERLOADED_PCT:
            break  # a run that missed more than half its deadlines was not real time: once more
    soak = json.loads((out / "soak.json").read_text())
    assert code == 0, (text[-3000:], soak["criteria"])
    assert soak["verdict"] == "pass" and summary["completed"]
    # every process, restarted ones included, flat within 10 % after its warm-up; the long-lived ones all judged
    lives = soak["processes"]
    judged = [p for p in lives if p["memory"]["status"] != "not judged"]
    assert {"launcher", "plant", "topology", "agent-1"} <= {p["name"] for p in judged if p["life"] == 1}
    assert all(p["memory"]["drift_pct"] <= 10.0 for p in judged), [(p["name"], p["life"], p["memory"]) for p in judged]
    assert all(p["memory"]["lived_s"] < 2 * soak["warmup_s"] for p in lives if p not in judged)
    # no window failed, and the windows after the warm-up were judged
    assert not [w for w in soak["windows"] if w["failures"]]
    assert all(w["judged"] > 0 for w in soak["windows"][1:])
    # every killed agent came back, within 1 s of its restarted controller's first step
    kills = [e for e in soak["churn"]["events"] if e["kind"] == "kill"]
    assert len(kills) >= 10 and len(soak["rejoins"]) == len(kills)
    assert all(r["ok"] and r["rejoin_s"] <= 1.0 for r in soak["rejoins"]), soak["rejoins"]
    assert all(math.isfinite(r["first_step_after_restart_s"]) for r in soak["rejoins"])
