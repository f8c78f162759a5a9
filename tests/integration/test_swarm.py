"""The swarm engine: the in-process engine's traces bit for bit, a rogue peer on the run's keys, signals to the
launcher, components that die or never come up, and the several-shells example of docs/reference/cli.md."""

from __future__ import annotations

import contextlib
import csv
import ctypes
import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import pytest
from support import cli, program

from voltswarm.engines import RunControl, inprocess
from voltswarm.engines import swarm as swarm_engine
from voltswarm.results.sinks import RunRecorder
from voltswarm.runtime import wire
from voltswarm.runtime.bus import Bus, BusConfig
from voltswarm.runtime.timeouts import SLOW_START_S
from voltswarm.scenario.file import load_scenario
from voltswarm.scenario.plan import load_plan
from voltswarm.scenario.timeline import timeline

ROOT = Path(__file__).resolve().parents[2]
IDENTITY = ["paper-s1", "paper-s2", "paper-s3", "paper-s4", "di-ring", "di-ring-paper", "di-small-step",
            "di-small-step-paper", "di-delays", "di-switching", "di-switching-paper"]


def _duration(path: Path) -> float:
    """Until the scenario's events are over (its last event, 0.25 s on: the longest delay of the shipped
    scenarios plus a trace period), and at most its duration: every row after is the same arithmetic again."""
    plan = load_plan(path)
    last = max(e.t_s for e in timeline(plan))
    return min(plan.n_steps * plan.dt, math.ceil((last + 0.25) * 10) / 10)


def _cut(path: Path, seconds: float) -> list[str]:
    """The overrides that run `path` for `seconds`: shorter than the scenario, without its expectations (they
    judge times it does not reach)."""
    full = float(load_scenario(path).meta["duration_s"])
    return [f"scenario.duration_s={seconds}", *(["expect=[]"] if seconds < full else [])]


def _reference(path: Path, seconds: float, out: Path) -> bytes:
    out.mkdir(parents=True, exist_ok=True)
    inprocess.run(load_plan(path, _cut(path, seconds)), [RunRecorder(out)], RunControl())
    return (out / "trace.csv").read_bytes()


def _readable_trace(path: Path) -> list[list[str]]:
    with path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows and rows[0][0] == "t"
    assert all(len(r) == len(rows[0]) for r in rows), "a trace row is cut short"
    return rows


# -- 1. the same bytes as the in-process engine -------------------------------------------------------------


@pytest.mark.parametrize("name", [n if n == "paper-s2" else pytest.param(n, marks=pytest.mark.slow) for n in IDENTITY])
def test_swarm_trace_is_the_inprocess_trace_byte_for_byte(name: str, tmp_path: Path):
    """Lockstep makes the swarm one deterministic discrete-time system: the scenario's trace.csv and its
    metrics must be the in-process engine's exactly, however the processes were scheduled. The swarm is the
    default engine: `voltswarm run` is given no --engine."""
    path = ROOT / "scenarios" / f"{name}.toml"
    seconds = _duration(path)
    ref = _reference(path, seconds, tmp_path / "inprocess")
    out = cli("run", str(path), *(a for o in _cut(path, seconds) for a in ("--set", o)), "--out", str(tmp_path / "swarm"),
              "-q")
    assert out.returncode in (0, 1), out.stdout + out.stderr
    assert (tmp_path / "swarm/trace.csv").read_bytes() == ref
    a = json.loads((tmp_path / "swarm/summary.json").read_text())
    b = json.loads((tmp_path / "inprocess/summary.json").read_text())
    assert a["engine"] == "swarm" and (a["completed"], a["stop"]) == (b["completed"], b["stop"])
    assert a["metrics"] == b["metrics"] and a["agents"] == b["agents"] and a["expect"] == b["expect"]
    assert {k: a["comm"][k] for k in ("sent", "delivered", "dropped")} == \
        {k: b["comm"][k] for k in ("sent", "delivered", "dropped")}
    assert a["comm"]["rejected"] == 0


# -- 2. a rogue peer -------------------------------------------------------------------------------------------


def _rogue_messages(k: int, n_steps: int, trace_every: int) -> list[tuple[str, bytes, str, int]]:
    """(key under the run's root, payload, the reason it must be rejected for, how many receivers reject it).
    None of them may be taken: each is invalid, for a step long past or far ahead, or asks for what the plan does
    not have (a fault, a stop before the end, a component's own signals)."""
    bad_version = b"\x94\x63\xa2sp\xa11\x00"  # [99, "sp", "1", 0]: another schema version
    sp = "to/plant/sp/1"
    st = "to/agent-2/state/1"  # agent 1 is a neighbour of agent 2 on paper-s2's ring
    ahead = [k - k % trace_every + trace_every * (j + 2) for j in range(31)]  # trace steps the run has not reached
    n = len(ahead)
    nan_rows = wire.AgentTelemetry("2", ahead, [math.nan] * n, [math.inf] * n, [10.0] * n, [0.0] * n, [20e3] * n,
                                   [0.0] * n, False, [], [])
    kv_rows = nan_rows._replace(x1=[0.1] * n, x2=[0.0] * n)  # finite, but V_n = 20 kV: outside agent 2's limits
    big = 150_000  # about 10 MB of rows of step 0, long out: one message, counted once
    flood = wire.AgentTelemetry("1", [0] * big, [0.0] * big, [0.0] * big, [10.0] * big, [0.0] * big, [630.0] * big,
                                [0.0] * big, False, [], [])
    return [
        (sp, b"\xc1 garbage \xff", wire.MALFORMED, 1),
        (sp, bad_version, wire.WRONG_VERSION, 1),
        (sp, wire.encode(wire.Tick(k)), wire.WRONG_TYPE, 1),
        (sp, wire.encode(wire.SetPoint("1", k + 1000, math.nan, False)), wire.NOT_FINITE, 1),
        (sp, wire.encode(wire.SetPoint("1", k + 1000, 1e9, False)), wire.OUT_OF_RANGE, 1),  # beyond any voltage
        (sp, wire.encode(wire.SetPoint("1", k + 1000, 20e3, True)), wire.FUTURE, 1),
        (sp, wire.encode(wire.SetPoint("1", 0, 20e3, True)), wire.STALE, 1),
        (sp, wire.encode(wire.SetPoint("2", k + 1, 20e3, True)), wire.WRONG_SENDER, 1),  # agent 2 on agent 1's key
        ("to/plant/sp/99", wire.encode(wire.SetPoint("99", k + 1, 20e3, True)), wire.UNKNOWN_SENDER, 1),
        (st, b"\x00\x01\x02", wire.MALFORMED, 1),
        (st, wire.encode(wire.State("1", k + 1, math.inf, 0.0)), wire.NOT_FINITE, 1),
        (st, wire.encode(wire.State("1", k + 1, 1e13, 0.0)), wire.OUT_OF_RANGE, 1),
        (st, wire.encode(wire.State("3", k + 1, 0.5, 0.0)), wire.WRONG_SENDER, 1),  # agent 3 under agent 1's key
        (st, wire.encode(wire.State("1", k + 500, 0.5, 0.0)), wire.FUTURE, 1),
        ("to/agent-2/state/4", wire.encode(wire.State("4", k + 1, 0.5, 0.0)), wire.UNKNOWN_SENDER, 1),  # no link 4→2
        ("meas", b"\xde\xad\xbe\xef", wire.MALFORMED, 4),  # every agent reads the plant's clock
        ("meas", wire.encode(wire.Meas(k + 1000, [1.0] * 4, [2e4] * 4, [2e4] * 4, 1.0)), wire.FUTURE, 4),
        ("to/recorder/agent/1", b"not msgpack \xc1", wire.MALFORMED, 1),
        ("to/recorder/plant", wire.encode(wire.Stop(3, "end")), wire.WRONG_TYPE, 1),
        ("to/topology/clock", b"\xc1", wire.MALFORMED, 1),
        # control messages that ask for what the plan does not have
        ("to/launcher/fault", wire.encode(wire.FaultRequest(k + 50, "agent-3", "kill")), wire.UNPLANNED, 1),
        ("to/launcher/fault", wire.encode(wire.FaultRequest(k + 50, "plant", "kill")), wire.UNPLANNED, 1),
        ("to/plant/fault", wire.encode(wire.FaultDone(k + 50, "agent-3", "kill", "forged")), wire.UNPLANNED, 1),
        ("to/recorder/end", wire.encode(wire.Stop(k + 10, "end")), wire.UNPLANNED, 1),  # an end before the end
        ("to/topology/end", wire.encode(wire.Stop(k + 10, "end")), wire.UNPLANNED, 1),
        ("meas/stop", wire.encode(wire.Stop(k + 10, "end")), wire.UNPLANNED, 4),
        ("to/topology/other", wire.encode(wire.Stop(n_steps, "end")), wire.UNKNOWN_SENDER, 1),
        # a link down that the plan does not have (the whole schedule is out already: a window can start at its end)
        ("to/agent-2/links", wire.encode(wire.LinkChanges(n_steps + 500, [[n_steps + 1, 0, False]])), wire.UNPLANNED,
         1),
        # a component's own signals, from outside: the old keys name nothing now, the new ones need its token
        ("to/plant/quit", b"forged", wire.UNKNOWN_SENDER, 1),
        ("to/plant/resend", str(k + 1).encode(), wire.UNKNOWN_SENDER, 1),
        ("to/plant/~quit", b"forged", wire.ROLE, 1),
        ("to/plant/~resend", str(k + 1).encode(), wire.ROLE, 1),
        ("to/plant/~deadline", str(k + 1).encode(), wire.ROLE, 1),
        ("to/agent-3/quit", b"forged", wire.UNKNOWN_SENDER, 1),
        ("to/agent-3/~quit", b"forged", wire.ROLE, 1),
        ("to/topology/~quit", b"forged", wire.ROLE, 1),
        ("meas/quit", b"forged", wire.MALFORMED, 4),
        ("meas/~quit", b"forged", wire.ROLE, 4),
        # trace rows no controller sends, under agent 2's key, for steps the run has not reached
        ("to/recorder/agent/2", wire.encode(nan_rows), wire.NOT_FINITE, 1),
        ("to/recorder/agent/2", wire.encode(kv_rows), wire.OUT_OF_RANGE, 1),
        ("to/recorder/agent/1", wire.encode(flood), wire.STALE, 1),
    ]


@pytest.mark.slow
def test_a_rogue_peer_changes_nothing_and_every_message_it_sends_is_counted(tmp_path: Path,
                                                                           monkeypatch: pytest.MonkeyPatch):
    """A peer on the run's keys sends garbage, another version, the wrong type, NaN/inf and out-of-range
    states and set points, states and set points under another agent's id, and stale and future steps; faults, stops
    and component signals the plan does not have; trace rows no controller sends, and a 10 MB message: no process
    crashes or stops, the trace is the in-process engine's, comm.rejected_by counts each message once by reason, and
    the summary warns."""
    path = ROOT / "scenarios/paper-s2.toml"
    seconds = 3.0  # past activation (0.55 s) and the first expectation's start (2.55 s)
    ref = _reference(path, seconds, tmp_path / "inprocess")
    plan = load_plan(path, [f"scenario.duration_s={seconds}"])
    well_in = round(1.0 / plan.dt)  # 1 s into the run: every component is up and subscribed
    run_id, port = f"rogue-{os.getpid()}", swarm_engine.free_port()
    monkeypatch.setattr(swarm_engine, "new_run_id", lambda: run_id)
    monkeypatch.setattr(swarm_engine, "free_port", lambda: port)
    root = f"voltswarm/{run_id}/"
    sent: Counter[str] = Counter()
    rogue_error: list[BaseException] = []

    def rogue() -> None:
        try:
            deadline = time.monotonic() + 120
            while True:  # the coordinator listens once the run starts
                try:
                    socket.create_connection(("127.0.0.1", port), timeout=1).close()
                    break
                except OSError:
                    if time.monotonic() > deadline:
                        raise
                    time.sleep(0.1)
            with Bus(BusConfig(connect=(f"tcp/127.0.0.1:{port}",))) as bus:
                clock = bus.mailbox(root + "meas")
                k = -1
                while k < well_in:
                    m, _ = wire.decode(clock.recv()[1], (wire.Meas, wire.Stop, wire.Hello))
                    if not isinstance(m, wire.Hello):  # the plant's start handshake
                        k = m.k if isinstance(m, wire.Meas) else 10**6
                msgs = _rogue_messages(k, plan.n_steps, plan.trace_every)
                pubs = {key: bus.publisher(root + key) for key in {key for key, *_ in msgs}}
                assert not bus.wait_matched(list(pubs.values()), 10.0)
                for key, payload, reason, receivers in msgs:
                    pubs[key].put(payload)
                    sent[reason] += receivers
        except BaseException as exc:  # reported by the test below
            rogue_error.append(exc)

    t = threading.Thread(target=rogue, daemon=True)
    t.start()
    out = tmp_path / "swarm"
    out.mkdir()
    summary = swarm_engine.run(plan, [RunRecorder(out)], RunControl())
    t.join(30)
    assert not rogue_error, rogue_error
    assert summary.completed and summary.stop == "end", summary.error
    assert (out / "trace.csv").read_bytes() == ref
    assert summary.comm.rejected_by == dict(sent)
    assert summary.comm.rejected == sum(sent.values())
    assert summary.comm.rejected_warning() in summary.warnings


@pytest.mark.slow
def test_in_the_default_secure_run_a_rogue_peer_delivers_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """The same forgeries against a run secured as `voltswarm run` is by default (mutual TLS with a throwaway CA held
    in memory): the rogue, without a certificate of the run's CA, never gets a link, so no component even sees them:
    nothing rejected, no warning, the in-process trace."""
    path = ROOT / "scenarios/paper-s2.toml"
    seconds = 3.0
    ref = _reference(path, seconds, tmp_path / "inprocess")
    plan = load_plan(path, [f"scenario.duration_s={seconds}"])
    run_id, port = f"rogue-tls-{os.getpid()}", swarm_engine.free_port()
    monkeypatch.setattr(swarm_engine, "new_run_id", lambda: run_id)
    monkeypatch.setattr(swarm_engine, "free_port", lambda: port)
    root = f"voltswarm/{run_id}/"
    tried: list[int] = []
    done = threading.Event()

    def rogue() -> None:
        with contextlib.suppress(Exception), Bus(BusConfig(connect=(f"tcp/127.0.0.1:{port}",))) as bus:
            msgs = _rogue_messages(100, plan.n_steps, plan.trace_every)
            pubs = {key: bus.publisher(root + key) for key in {key for key, *_ in msgs}}
            while not done.is_set():
                for key, payload, *_ in msgs:
                    pubs[key].put(payload)
                tried.append(sum(1 for p in pubs.values() if getattr(p.matching_status, "matching", False)))
                time.sleep(0.2)

    t = threading.Thread(target=rogue, daemon=True)
    t.start()
    out = tmp_path / "swarm"
    out.mkdir()
    try:
        summary = swarm_engine.run(plan, [RunRecorder(out)], RunControl(), secure=True)
    finally:
        done.set()
        t.join(30)
    assert len(tried) > 5 and max(tried) == 0, tried  # it kept trying, and never reached a subscriber
    assert summary.completed and summary.stop == "end", summary.error
    assert summary.security == "mutual TLS and access control, a throwaway CA held in memory"
    assert (out / "trace.csv").read_bytes() == ref
    assert summary.comm.rejected == 0 and summary.warnings == ()


# -- 3. signals and failures -------------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("when", ["mid-run", "at-start"])
def test_a_signal_to_the_launcher_stops_everything_within_5_s_and_keeps_the_trace(sig: signal.Signals, when: str,
                                                                                  tmp_path: Path, run_ids,
                                                                                  children_of):
    proc = subprocess.Popen([sys.executable, "-m", "voltswarm", "run", str(ROOT / "scenarios/paper-s2.toml"),
                             "--engine", "swarm", "--set", "scenario.duration_s=60", "--out", str(tmp_path), "-q"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    trace = tmp_path / "trace.csv"
    kids: dict[int, str] = {}
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        kids |= children_of(proc.pid)
        if when == "at-start" and kids:
            break
        if when == "mid-run" and trace.exists() and trace.read_text().count("\n") > 20:
            break
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    else:
        pytest.fail("the run did not get going within 120 s")
    ours = set(kids.values())
    assert len(ours) == 1
    t0 = time.monotonic()
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=15)
    took = time.monotonic() - t0
    assert took < 5.0, f"the launcher took {took:.1f} s to exit"
    assert proc.returncode == 3, err
    assert not ours & run_ids(), "a process of the run survived the launcher"
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["stop"] == "interrupted" and summary["completed"] is False
    rows = _readable_trace(trace)
    if when == "mid-run":
        assert len(rows) > 20 and float(rows[-1][0]) == pytest.approx(summary["sim_s"], abs=1e-9)


def _sitecustomize(tmp_path: Path, code: str) -> dict[str, str]:
    """An environment whose Python processes run `code` first (agent 2 misbehaving, for instance)."""
    d = tmp_path / "site"
    d.mkdir()
    (d / "sitecustomize.py").write_text(
        "import os, sys, time\n"
        "if 'VOLTSWARM_RUN_ID' in os.environ and sys.argv[1:2] == ['agent'] and '--id' in sys.argv and "
        "sys.argv[sys.argv.index('--id') + 1] == '2':\n" + "".join(f"    {line}\n" for line in code.splitlines()))
    return {**os.environ, "PYTHONPATH": str(d)}


@pytest.mark.parametrize("fault, code, words", [
    ("dies", "print('agent 2 fails to start', file=sys.stderr)\nsys.stderr.flush()\nos._exit(7)",
     "agent-2: exited with status 7"),
    pytest.param("hangs", "time.sleep(3600)", "agent-2 did not come up within 6 s", marks=pytest.mark.slow),
], ids=["dies", "never-comes-up"])
def test_a_component_that_fails_at_start_is_named_with_exit_3(fault: str, code: str, words: str, tmp_path: Path,
                                                              tagged):
    tag = f"fails-at-start-{os.getpid()}-{fault}"
    t0 = time.monotonic()
    out = program("run", str(ROOT / "scenarios/di-ring.toml"), "--engine", "swarm", "--timeout", "6", "--out",
                  str(tmp_path / "out"), env={**_sitecustomize(tmp_path, code), "VOLTSWARM_TEST_TAG": tag}, timeout=120)
    took = time.monotonic() - t0
    tagged.assert_gone(tag, "the launcher")
    assert out.returncode == 3, out.stdout + out.stderr
    assert words in out.stderr
    if fault == "dies":
        assert "agent 2 fails to start" in out.stderr  # its last lines are shown
    assert took < 6 + 15
    assert (tmp_path / "out/summary.json").exists()
    said = re.search(r"the components' logs are in (\S+?);", out.stderr)  # kept, and the error says where
    assert said is not None, out.stderr
    assert sorted(p.name for p in Path(said[1]).iterdir()) == [*(f"agent-{i}.log" for i in "1234"), "plant.log",
                                                              "topology.log"]
    if fault == "dies":
        assert "agent 2 fails to start" in (Path(said[1]) / "agent-2.log").read_text()


# -- 4. the several-shells example of docs/reference/cli.md ---------------------------------------------------------


def _readme_shells() -> list[str]:
    """The command lines of the several-shells example of docs/reference/cli.md (its first ```sh block after that
    heading)."""
    text = (ROOT / "docs/reference/cli.md").read_text()
    part = text[text.index("## Several shells"):]
    block = part[part.index("```sh") + 5:]
    block = block[:block.index("```")]
    return [ln.split("#")[0].strip() for ln in block.splitlines() if ln.strip().startswith("voltswarm ")]


@pytest.mark.slow
def test_the_several_shells_example_works_as_written(tmp_path: Path):
    """Each command of the example in its own process from the clone's root, as in separate shells; the port
    and run id are this test's own (so that runs can overlap), the rest is the page's text."""
    lines = _readme_shells()
    assert lines[0].startswith("voltswarm record ") and len(lines) >= 7
    port, run_id = swarm_engine.free_port(), f"readme-{os.getpid()}"
    procs = []
    for i, line in enumerate(lines):
        line = line.replace("7447", str(port)).replace("--run-id shells", f"--run-id {run_id}")
        line = line.replace("runs/shells", str(tmp_path / "runs/shells"))
        argv = [sys.executable, "-m", "voltswarm", *line.split()[1:]]
        procs.append(subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
        if i == 0:
            time.sleep(0.5)
    try:
        results = [p.communicate(timeout=300) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    assert [p.returncode for p in procs] == [0] * len(procs), results
    assert "PASS" in results[0][0]
    scenario = ROOT / "scenarios" / f"{lines[0].split()[2]}.toml"  # a shipped scenario's name
    ref = _reference(scenario, float(load_scenario(scenario).meta["duration_s"]), tmp_path / "inprocess")
    assert (tmp_path / "runs/shells/trace.csv").read_bytes() == ref


# -- 5. the benches run and report their baselines --------------------------------------------------------------


@pytest.mark.slow
def test_bench_bus_reports_round_trips_and_throughput_next_to_raw_zenoh():
    out = cli("bench", "bus", "--rounds", "1", "--trips", "50", "--json")
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout)
    assert 0 < res["raw_p50_us"] <= res["raw_p99_us"] and 0 < res["ours_p50_us"] <= res["ours_p99_us"]
    assert res["ratio"] == pytest.approx(res["ours_p50_us"] / res["raw_p50_us"])
    assert res["ours_msgs_per_s"] > 0 and res["raw_msgs_per_s"] > 0  # every message of the flood was counted
    assert res["throughput_ratio"] == pytest.approx(res["ours_msgs_per_s"] / res["raw_msgs_per_s"])


@pytest.mark.slow
def test_bench_swarm_reports_the_swarm_next_to_the_inprocess_engine_and_the_bare_exchange():
    out = cli("bench", "swarm", "--seconds", "0.6", "--agents", "4", "--di-seconds", "0.3", "--runs", "1", "--json")
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout)
    assert [g["dt_s"] for g in res["grid"]] == [0.01, 0.001]  # the scenario's own period, and 1 ms
    for r in (*res["grid"], res["di-4"]):
        assert r["swarm"] > 0 and r["bare"] > 0 and r["start"] > 0
        assert r["swarm_over_bare"] == pytest.approx(r["swarm"] / r["bare"])
    assert all(g["inprocess"] > 0 and g["comm_every"] == round(0.01 / g["dt_s"]) for g in res["grid"])


@pytest.mark.parametrize("args, words", [(["bus", "--rounds", "0"], "--rounds"),
                                         (["swarm", "--agents", "1"], "--agents"),
                                         (["swarm", "--scenario", "nope.toml"], "--scenario"),
                                         (["swarm", "--periods", "fast"], "--periods"),
                                         (["threads", "--window", "0"], "--window"),
                                         (["stress", "--runs", "-1"], "--runs"),
                                         (["stress", "--seconds", "0"], "--seconds"),
                                         (["stress", "--scenarios", "nope"], "no such scenario"),
                                         (["threads", "--period", "fast"], "--period")])
def test_bench_options_out_of_range_exit_2_naming_them(args: list[str], words: str):
    out = cli("bench", *args)
    assert out.returncode == 2 and words in out.stderr, out.stderr


@pytest.mark.parametrize("args,option", [
    (["agent", "--id", "1", "--run-id", "r", "--timeout", "inf"], "--timeout"),
    (["plant", "--run-id", "r", "--timeout", "1e308"], "--timeout"),
    (["topology", "--run-id", "r", "--timeout", "0"], "--timeout"),
    (["agent", "--id", "1", "--run-id", "r", "--connect", "tcp/127.0.0.1:99999"], "--connect"),
    (["agent", "--id", "1", "--run-id", "r", "--connect", "tcp/127.0.0.1:-1"], "--connect"),
    (["agent", "--id", "1", "--run-id", "r", "--connect", "tcp/127.0.0.1:0"], "--connect"),
    (["plant", "--run-id", "r", "--connect", "udp/127.0.0.1:7447"], "--connect"),
    (["plant", "--run-id", "r", "--listen", "quic/127.0.0.1:7447"], "--listen"),
    (["topology", "--run-id", "r", "--connect", "127.0.0.1:7447"], "--connect"),
    (["router", "--listen", "tcp/127.0.0.1"], "--listen"),
    (["record", "scenarios/paper-s2.toml", "--run-id", "r", "--timeout", "inf"], "--timeout"),
    (["record", "scenarios/paper-s2.toml", "--run-id", "r", "--listen", "tcp/127.0.0.1:70000"], "--listen"),
    (["run", "scenarios/paper-s2.toml", "--timeout", "inf"], "--timeout"),
    (["soak", "scenarios/paper-s2.toml", "--timeout", "nan"], "--timeout"),
])
def test_component_options_out_of_range_exit_2_naming_them(args: list[str], option: str):
    """A wait that never ends, a port that does not exist, a protocol voltswarm does not speak: refused before
    anything starts, naming the option (not, as before, accepted and then reported as no answer)."""
    out = cli(*args, cwd=ROOT)
    assert out.returncode == 2 and option in out.stderr, out.stderr


def test_a_component_whose_coordinator_never_answers_exits_3_saying_so():
    """Exit 1 means an expectation failed; a component that cannot join its run exits 3 with the cause."""
    port = swarm_engine.free_port()  # nothing listens there
    out = program("agent", "--id", "1", "--run-id", f"alone-{os.getpid()}", "--connect", f"tcp/127.0.0.1:{port}",
                  "--timeout", "2", timeout=60)
    assert out.returncode == 3, out.stderr
    assert "no answer" in out.stderr and "coordinator" in out.stderr


@pytest.mark.slow
def test_a_component_with_an_id_the_run_does_not_have_is_told_which_ids_it_has(tmp_path: Path):
    """A user's likely mistake in the several-shells setup: a wrong --id. The agent exits 2 at once with the
    run's components; the coordinator, which nobody joined, exits 3 at its timeout naming who is missing."""
    port, run_id = swarm_engine.free_port(), f"wrong-id-{os.getpid()}"
    rec = subprocess.Popen([sys.executable, "-m", "voltswarm", "record", str(ROOT / "scenarios/paper-s2.toml"),
                            "--run-id", run_id, "--listen", f"tcp/127.0.0.1:{port}", "--out", str(tmp_path / "o"),
                            "--timeout", "10", "-q"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        t0 = time.monotonic()
        out = program("agent", "--id", "9", "--run-id", run_id, "--connect", f"tcp/127.0.0.1:{port}", "--timeout",
                      "8", timeout=60)
        assert out.returncode == 2, out.stderr
        assert "has no component 'agent-9'" in out.stderr and "agent-1, agent-2, agent-3, agent-4" in out.stderr
        assert time.monotonic() - t0 < 8  # an answer, not the timeout
        _, err = rec.communicate(timeout=60)
    finally:
        if rec.poll() is None:
            rec.kill()
            rec.wait()
    assert rec.returncode == 3 and "did not come up within 10 s" in err and "plant" in err, err


@pytest.mark.slow
def test_an_agent_whose_peers_never_subscribe_says_so_in_its_log_before_it_gives_up(tmp_path: Path):
    """An agent alone with its coordinator: past SLOW_START_S its log names the keys nobody subscribed to and how
    many peers its session has (one: the coordinator), and at its timeout it exits 3 with the same."""
    port, run_id = swarm_engine.free_port(), f"alone-{os.getpid()}"
    rec = subprocess.Popen([sys.executable, "-m", "voltswarm", "record", str(ROOT / "scenarios/di-ring-paper.toml"),
                            "--run-id", run_id, "--listen", f"tcp/127.0.0.1:{port}", "--out", str(tmp_path / "o"),
                            "--timeout", "60", "-q"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           start_new_session=True)
    try:
        timeout = SLOW_START_S + 2
        out = program("agent", "--id", "1", "--run-id", run_id, "--connect", f"tcp/127.0.0.1:{port}", "--timeout",
                      f"{timeout:g}", timeout=120)
    finally:
        os.killpg(rec.pid, signal.SIGTERM)
        rec.communicate(timeout=60)
    keys = f"voltswarm/{run_id}/to/plant/sp/1, voltswarm/{run_id}/to/agent-2/state/1"
    assert out.returncode == 3, out.stderr
    assert f"after {SLOW_START_S:g} s still no subscriber to {keys}" in out.stderr, out.stderr
    assert f"nobody subscribed within {timeout:g} s to {keys}" in out.stderr, out.stderr
    assert out.stderr.count("(connected to 1 peer)") == 2, out.stderr


@pytest.mark.parametrize(("component", "sig"), [
    pytest.param("agent", signal.SIGTERM, id="agent-SIGTERM"),
    *(pytest.param(c, s, id=f"{c}-{s.name}", marks=pytest.mark.slow)
      for c, s in [("plant", signal.SIGINT), ("plant", signal.SIGTERM), ("topology", signal.SIGINT),
                   ("topology", signal.SIGTERM), ("agent", signal.SIGINT)])])
def test_a_component_still_starting_ends_cleanly_on_a_signal(component: str, sig: signal.Signals):
    """A component waiting for a coordinator that is not there (it would wait 30 s) stops at once on Ctrl-C
    or SIGTERM, with status 0: the launcher's SIGTERM during a run's start needs no SIGKILL."""
    args = ["--id", "1"] if component == "agent" else []
    proc = subprocess.Popen([sys.executable, "-m", "voltswarm", component, *args, "--run-id",
                             f"nobody-{os.getpid()}", "--timeout", "30"], stderr=subprocess.PIPE, text=True)
    try:
        _until(lambda: _sockets(proc.pid) > 0, proc)  # its session is open: it is asking for its configuration
        t0 = time.monotonic()
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=20)
        assert proc.returncode == 0 and "Traceback" not in err, err
        assert time.monotonic() - t0 < 5.0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.slow
def test_a_burst_of_signals_to_a_component_still_ends_it():
    """SIGTERM after SIGTERM (its launcher's death and the launcher's own stop can come together): the stop runs
    once, and a signal that comes while it runs does not re-enter it (a re-entered lock left a component hanging
    for good after its launcher was SIGKILLed, seen in CI)."""
    for attempt in range(5):
        proc = subprocess.Popen([sys.executable, "-m", "voltswarm", "topology", "--run-id", f"burst-{os.getpid()}",
                                 "--timeout", "30"], stderr=subprocess.PIPE, text=True)
        try:
            _until(lambda p=proc: _sockets(p.pid) > 0, proc)
            t0 = time.monotonic()
            for _ in range(200):
                if proc.poll() is not None:
                    break
                proc.send_signal(signal.SIGTERM)
            _, err = proc.communicate(timeout=20)
            assert proc.returncode == 0 and "Traceback" not in err, (attempt, err)
            assert time.monotonic() - t0 < 5.0
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()


@pytest.mark.parametrize("sig", [pytest.param(signal.SIGTERM, id="SIGTERM"),
                                 pytest.param(signal.SIGINT, id="SIGINT", marks=pytest.mark.slow)])
def test_a_signal_that_one_of_zenohs_threads_takes_still_stops_a_component_at_once(sig: signal.Signals):
    """A signal to the process (its launcher's death, PR_SET_PDEATHSIG; a terminal's Ctrl-C) goes to any one of its
    threads: given to one of Zenoh's, it must stop the component as it does when the main thread takes it (it used
    to wait until the coordinator had been gone 10 s: a component outlived its SIGKILLed launcher, seen in CI)."""
    proc = subprocess.Popen([sys.executable, "-m", "voltswarm", "agent", "--id", "1", "--run-id",
                             f"thread-{os.getpid()}", "--timeout", "30"], stderr=subprocess.PIPE, text=True)
    try:
        _until(lambda: _sockets(proc.pid) > 0 and _waiting(proc.pid), proc)  # its session open, its main thread waiting
        zenoh = [t for t in Path(f"/proc/{proc.pid}/task").iterdir()
                 if (t / "comm").read_text().strip().startswith(("rx-", "tx-", "app-", "net-", "acc-"))]
        assert zenoh, [(t / "comm").read_text() for t in Path(f"/proc/{proc.pid}/task").iterdir()]
        t0 = time.monotonic()
        tgkill = ctypes.CDLL(None, use_errno=True).syscall
        assert tgkill(234, proc.pid, int(zenoh[0].name), int(sig)) == 0, ctypes.get_errno()  # SYS_tgkill, x86_64
        _, err = proc.communicate(timeout=20)
        assert proc.returncode == 0 and "Traceback" not in err, err
        assert time.monotonic() - t0 < 5.0, err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def _until(ready: Callable[[], bool], proc: subprocess.Popen[str], within_s: float = 60.0) -> None:
    """Wait for a readiness marker of a process that must still be running."""
    deadline = time.monotonic() + within_s
    while not ready():
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate(timeout=5)
        time.sleep(0.02)


def _syscall(pid: int) -> str | None:
    """The system call process pid's main thread is in (Linux: /proc/PID/syscall), None if it cannot be read."""
    try:
        call = Path(f"/proc/{pid}/syscall").read_text().split()
    except OSError:
        return None
    return call[0] if call else None


def _reading_stdin(pid: int) -> bool:
    """Whether process pid's main thread is blocked waiting for its standard input: in select or pselect6, which a
    component standing by waits in for its stdin or a signal."""
    return _syscall(pid) in ("23", "270")


def _waiting(pid: int) -> bool:
    """Whether process pid's main thread is blocked in a wait (futex, select or pselect6)."""
    return _syscall(pid) in ("202", "23", "270")


def _sockets(pid: int) -> int:
    """How many sockets process pid has open."""
    n = 0
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        with contextlib.suppress(OSError):
            n += os.readlink(fd).startswith("socket:")
    return n


@pytest.mark.parametrize("end", [*(pytest.param(e, marks=pytest.mark.slow) for e in ("SIGTERM", "SIGINT", "stdin closed")),
                                 "go, then SIGTERM"])
def test_a_component_standing_by_joins_nothing_until_its_go_and_ends_cleanly(end: str):
    """--standby (what the launcher starts at a kill, to restart): the process loads and opens no socket until a
    line comes on stdin; a signal or the end of stdin meanwhile ends it with status 0. After the go it opens its
    session and asks for its configuration, as a component started without it does."""
    proc = subprocess.Popen([sys.executable, "-m", "voltswarm", "agent", "--id", "1", "--run-id",
                             f"standby-{os.getpid()}", "--timeout", "30", "--standby"], stdin=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        _until(lambda: _reading_stdin(proc.pid), proc)  # loaded, standing by
        assert _sockets(proc.pid) == 0, proc.communicate()
        assert proc.stdin is not None
        if end.startswith("go"):
            proc.stdin.write("go\n")
            proc.stdin.flush()
            deadline = time.monotonic() + 10
            while _sockets(proc.pid) == 0 and time.monotonic() < deadline:
                time.sleep(0.05)
            assert _sockets(proc.pid) > 0 and proc.poll() is None  # its session, waiting for a coordinator
        t0 = time.monotonic()
        if end == "stdin closed":
            proc.stdin.close()
        else:
            proc.send_signal(signal.SIGINT if end == "SIGINT" else signal.SIGTERM)
        proc.wait(timeout=20)  # stdin stays open until it has ended
        assert proc.stderr is not None
        err = proc.stderr.read()
        assert proc.returncode == 0 and "Traceback" not in err, err
        assert ("stdin ended before the go" in err) == (end == "stdin closed"), err
        assert time.monotonic() - t0 < 5.0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.slow
def test_the_launcher_stands_the_next_process_by_at_the_kill_and_lets_it_go_at_the_restart(tmp_path: Path):
    """Children: after a kill, `stand_by` starts the component's next process with --standby (loaded, no socket);
    `restart` lets it go (it opens its session); `stop_all` ends every process, and the one still standing by
    ends with status 0."""
    from voltswarm.engines.swarm.launcher import Children

    kids = Children(f"standby-{os.getpid()}", tmp_path)
    argv = ["agent", "--id", "1", "--run-id", f"standby-{os.getpid()}", "--timeout", "30"]
    try:
        kids.start("agent-1", argv)
        kids.start("agent-2", [*argv[:2], "2", *argv[3:]])
        kids.kill("agent-1")
        kids.kill("agent-2")
        kids.stand_by("agent-1")
        kids.stand_by("agent-2")
        one, two = kids.current("agent-1"), kids.current("agent-2")
        assert one.proc.args[-1] == "--standby" and one.log.name == "agent-1.2.log"
        for c in (one, two):
            _until(lambda c=c: _reading_stdin(c.proc.pid), c.proc)  # loaded, standing by
        assert _sockets(one.proc.pid) == 0 and _sockets(two.proc.pid) == 0
        kids.restart("agent-1")
        deadline = time.monotonic() + 10
        while _sockets(one.proc.pid) == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert _sockets(one.proc.pid) > 0 and _sockets(two.proc.pid) == 0  # only the one let go joins
    finally:
        kids.stop_all()
    assert all(c.proc.poll() is not None for c in kids.children)
    assert two.proc.returncode == 0 and one.proc.returncode == 0, (one.log.read_text(), two.log.read_text())


@pytest.mark.slow
def test_a_restart_raises_the_process_standing_by_to_its_real_time_priority_whether_it_loaded_or_not(
        tmp_path: Path):
    """`stand_by` starts the next process at the normal policy (its loading must not take a core from the swarm);
    `restart` raises every thread of it to the priority its command line asks for itself, so
    that a machine the swarm keeps busy cannot starve it: shown with the process stopped, so it cannot do it."""
    from voltswarm.engines.swarm.launcher import Children
    from voltswarm.runtime import rtsched

    if (why := rtsched.refusal(21)) is not None:
        pytest.skip(f"this process may not use SCHED_FIFO here: {why}")
    kids = Children(f"lift-{os.getpid()}", tmp_path)
    argv = ["agent", "--id", "1", "--run-id", f"lift-{os.getpid()}", "--timeout", "30", "--rt-priority", "21"]

    def priorities(pid: int) -> set[tuple[int, int]]:
        tids = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
        return {(os.sched_getscheduler(t), os.sched_getparam(t).sched_priority) for t in tids}

    try:
        with rtsched.lifted(21):
            kids.start("agent-1", argv)
            kids.kill("agent-1")
            kids.stand_by("agent-1")
        c = kids.current("agent-1")
        time.sleep(0.3)  # some of its imports, and the threads they start
        os.killpg(c.proc.pid, signal.SIGSTOP)
        assert priorities(c.proc.pid) == {(os.SCHED_OTHER, 0)}  # it loads on what the swarm leaves
        kids.restart("agent-1")
        assert priorities(c.proc.pid) == {(os.SCHED_FIFO, 21)}
        os.killpg(c.proc.pid, signal.SIGCONT)
        deadline = time.monotonic() + 10
        while _sockets(c.proc.pid) == 0 and time.monotonic() < deadline:  # it went on: its session is open
            time.sleep(0.05)
        assert _sockets(c.proc.pid) > 0
    finally:
        kids.stop_all()
    assert all(k.proc.returncode == 0 for k in kids.children if not k.killed), c.log.read_text()


def test_a_ring_mailbox_keeps_the_newest_messages_and_a_fifo_every_one():
    """An agent's real-time measurements go through a ring (voltswarm.runtime.bus): the newest `ring` messages, in order."""
    from voltswarm.runtime.bus import BusConfig, opened

    with opened(BusConfig(listen=("tcp/127.0.0.1:0",))) as bus:
        ring, fifo = bus.mailbox("test/ring", ring=4), bus.mailbox("test/fifo")
        for box in (ring, fifo):
            for i in range(10):
                box.wake("~m", str(i).encode())
        got = {name: [] for name in ("ring", "fifo")}
        for name, box in (("ring", ring), ("fifo", fifo)):
            while (m := box.poll(0.5)) is not None:
                got[name].append(int(m[1]))
    assert got == {"ring": [6, 7, 8, 9], "fifo": list(range(10))}


_BACKLOG = """
import json, os, sys, time
from voltswarm.runtime.bus import Bus, BusConfig, Topic
from voltswarm.soak.procwatch import read_rss_kib

def rss_mib():
    return read_rss_kib(os.getpid()) / 1024

port, n = int(sys.argv[1]), int(sys.argv[2])
end = f"tcp/127.0.0.1:{port}"
with Bus(BusConfig(listen=(end,))) as rx, Bus(BusConfig(listen=(), connect=(end,))) as tx:
    box = rx.mailbox("test/backlog")
    pub = tx.publisher("test/backlog/m", Topic.LOCKSTEP)
    assert not tx.wait_matched([pub], 10.0)
    time.sleep(0.5)
    before = rss_mib()
    for i in range(n):
        pub.put(b"s" * 150)  # about the size of a state message
    time.sleep(1.0)
    backlog = rss_mib()
    got = 0
    while box.poll(0.5) is not None:
        got += 1
    time.sleep(2.5)  # the trimming thread runs every second
    print(json.dumps({"got": got, "before": before, "backlog": backlog, "after": rss_mib()}))
"""


@pytest.mark.slow
def test_memory_held_for_a_backlog_of_unread_messages_goes_back_once_they_are_read():
    """Zenoh holds about 8.5 KiB per unread message; glibc kept those pages after the backlog was read (a soak's
    long-lived agent rose 12 % in an hour this way). The bus's process gives them back (voltswarm.runtime.heap): what the
    backlog added is at most a quarter still resident 2.5 s after reading it (without: all of it)."""
    if sys.platform != "linux":
        pytest.skip("reads VmRSS from /proc; malloc_trim is glibc's")
    out = subprocess.run([sys.executable, "-c", _BACKLOG, str(swarm_engine.free_port()), "5000"], capture_output=True,
                         text=True, timeout=60, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["got"] == 5000
    grew = r["backlog"] - r["before"]
    assert grew > 20, f"the backlog should hold > 20 MiB (8.5 KiB a message): {r}"
    assert r["after"] - r["before"] <= 0.25 * grew, r


@pytest.mark.slow
def test_bench_threads_gives_each_process_cpu_per_step_within_what_the_cores_can_give():
    """Per step and process, the interpreter's and Zenoh's threads, for the swarm and the bare exchange of its
    shape; a law that must hold: all of it together, over a second, is no more CPU than the machine's cores."""
    out = cli("bench", "threads", "--window", "2", "--json")
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout)
    assert res["agents"] == 4 and res["swarm"]["dt_s"] == 0.01
    for run, roles in (("swarm", {"plant", "agent", "topology", "launcher"}), ("bare", {"plant", "agent"})):
        r = res[run]
        assert roles <= set(r["by_role"]), r["by_role"]
        assert r["by_role"]["agent"]["processes"] == 4 and r["by_role"]["plant"]["processes"] == 1
        assert all(r["by_role"][k]["python_us"] > 0 and r["by_role"][k]["zenoh_us"] > 0 for k in ("plant", "agent"))
        cores = sum((d["python_us"] + d["zenoh_us"]) * d["processes"] for d in r["by_role"].values()) \
            * r["steps_per_s"] / 1e6
        assert 0 < cores <= (os.cpu_count() or 1) * 1.1, (run, cores)  # 10 %: the two ends of a window are not exact
