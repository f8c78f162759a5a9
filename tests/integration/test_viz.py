"""The Rerun dashboard: a saved recording of a run holds every panel's data, equal to trace.csv."""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from voltswarm.runtime import latency
from voltswarm.viz import dashboard

ROOT = Path(__file__).resolve().parents[2]
NO_ANALYTICS = {**os.environ, "CI": "1"}  # the rerun CLI sends no usage data on CI


def _trace(path: Path) -> dict[str, np.ndarray]:
    with path.open() as fh:
        rows = list(csv.reader(fh))
    head, body = rows[0], rows[1:]
    return {h: np.array([float(r[i]) if r[i] else np.nan for r in body]) for i, h in enumerate(head)}


@pytest.mark.slow
@pytest.mark.parametrize("engine", ["inprocess", "swarm"])
def test_a_saved_recording_holds_every_panel_equal_to_the_trace(engine: str, tmp_path: Path):
    """paper-s2 with --viz save: `rerun rrd verify` accepts recording.rrd; every entity of the dashboard is
    there with one row per trace row and the trace's values (to 1e-9), the IIDG terminal voltages among them
    (each IIDG's own series); no deadline or latency entity, of the set points, measurements or states (lockstep:
    nothing can miss); the graph's edges change exactly
    where the trace's link 2–3 does (down from 0.55 s, every 0.1 s), and the event log has the load step,
    the activation, the toggling link and each expectation's result."""
    out = tmp_path / "run"
    run = subprocess.run([sys.executable, "-m", "voltswarm", "run", str(ROOT / "scenarios/paper-s2.toml"),
                          "--engine", engine, "--viz", "save", "--out", str(out), "-q"],
                         capture_output=True, text=True, timeout=240)
    assert run.returncode == 0, run.stderr
    rrd = out / dashboard.RECORDING
    rerun = shutil.which("rerun", path=str(Path(sys.executable).parent)) or "rerun"
    verify = subprocess.run([rerun, "rrd", "verify", str(rrd)], capture_output=True, text=True, env=NO_ANALYTICS,
                            timeout=120)
    assert verify.returncode == 0, verify.stderr
    rec, tr = dashboard.read(rrd), _trace(out / "trace.csv")
    n = tr["t"].size
    ids = ["1", "2", "3", "4"]
    assert set(dashboard.entities(grid=True)) <= set(rec)
    for ent, cols in {"/x1/agents": [f"x1_{a}" for a in ids], "/rho/agents": [f"rho_{a}" for a in ids],
                      "/dq/agents": [f"dq_{a}_mvar" for a in ids], "/vn/agents": [f"vn_{a}_pu" for a in ids],
                      "/pilot/vt": [f"vt_{a}_pu" for a in ids], "/x1/ref": ["dq_ref"],
                      "/pilot/v": ["v_pilot_pu"]}.items():
        got = rec[ent]
        assert len(got["t"]) == n, ent
        np.testing.assert_allclose(got["t"], tr["t"], atol=2e-6)  # Rerun stores durations in ns, read back in µs
        vals = np.array([v for v in got["Scalars:scalars"]], dtype=float).reshape(n, -1)
        np.testing.assert_allclose(vals, np.column_stack([tr[c] for c in cols]), rtol=1e-9, atol=1e-12, err_msg=ent)
        assert len(got.get("static:SeriesLines:colors", [])) == 1
    assert not set(rec) & {"/deadline/miss_pct", "/deadline/misses", "/latency/sp", "/latency/meas", "/latency/state"}
    vt = np.column_stack([tr[f"vt_{a}_pu"] for a in ids])
    assert np.all((vt > 0.9) & (vt < 1.1)) and np.ptp(vt, axis=0).min() > 1e-3  # live voltages, not a constant
    band = np.array(rec["/pilot/band"]["Scalars:scalars"], dtype=float)
    assert np.allclose(band, [[0.995, 1.005]] * n)
    # the graph: edges logged at the rows where link 2-3 changes, and at the start
    g = rec["/graph"]
    edge_t = [t for t, e in zip(g["t"], g["GraphEdges:edges"], strict=True) if e is not None]
    link = tr["link_2_3"]
    changes = [float(tr["t"][i]) for i in range(1, n) if link[i] != link[i - 1]]
    np.testing.assert_allclose(edge_t, [0.0, *changes], atol=2e-6)
    assert changes[0] == pytest.approx(0.56) and len(changes) >= 30
    down = [e for e in g["GraphEdges:edges"] if e is not None][1]
    assert {(d["first"], d["second"]) for d in down} == {("1", "2"), ("1", "4"), ("3", "4")}
    text = " | ".join(x for row in rec["/events"]["TextLog:text"] for x in row)
    for needed in ("load 5 MVA", "secondary control on", "link 2–3 starts toggling", "run passed", "[passed]"):
        assert needed in text


BIN = 10 ** (1 / (2 * latency.PER_DECADE))  # summary.json's latencies are histogram bin centres: exact to ×/÷ this


@pytest.mark.slow
def test_a_real_time_recording_has_the_deadline_misses_and_latencies_of_the_summary(tmp_path: Path):
    """paper-s2 on the swarm in real time for 1.5 s with --viz save: the deadline and latency entities have one
    row per telemetry batch (about 0.1 s), the last at the end of the run; the batches' misses add up to
    summary.json's timing.deadline_misses exactly, each batch's percentage is its count over its agent-steps (at
    most 100 steps × 4 agents); every batch's median ≤ its largest set-point latency, the largest of them is
    the summary's max_us and the summary's median lies between the batches' medians, both to the summary's
    histogram bin (±6 %). The agents' latencies of the measurements and states, likewise per batch: every figure in
    [0, the summary's max_us × 1.07], median ≤ largest, and the largest of them the summary's max_us to 7 %."""
    out = tmp_path / "run"
    run = subprocess.run([sys.executable, "-m", "voltswarm", "run", str(ROOT / "scenarios/paper-s2.toml"),
                          "--clock", "realtime", "--viz", "save", "--out", str(out), "-q",
                          "--set", "scenario.duration_s=1.5", "--set", "expect=[]"],
                         capture_output=True, text=True, timeout=240)
    assert run.returncode == 0, run.stderr
    rec, summary = dashboard.read(out / dashboard.RECORDING), json.loads((out / "summary.json").read_text())
    timing = summary["timing"]
    assert set(dashboard.entities(grid=True, realtime=True)) <= set(rec)
    t = rec["/deadline/misses"]["t"]
    assert 14 <= len(t) <= 17 and t == sorted(t) and t[-1] == pytest.approx(summary["sim_s"], abs=2e-6)
    misses = np.array(rec["/deadline/misses"]["Scalars:scalars"], dtype=float).ravel()
    pct = np.array(rec["/deadline/miss_pct"]["Scalars:scalars"], dtype=float).ravel()
    assert rec["/deadline/miss_pct"]["t"] == t
    assert int(misses.sum()) == timing["deadline_misses"]
    assert np.all((pct >= 0) & (pct <= 100))
    hit = pct > 0
    np.testing.assert_allclose(misses[~hit], 0)
    slots = misses[hit] * 100 / pct[hit]
    np.testing.assert_allclose(slots, np.round(slots), atol=1e-6)  # a whole number of agent-steps
    assert np.all((np.round(slots) % 4 == 0) & (slots <= 400 + 1e-6))
    lat = np.array(rec["/latency/sp"]["Scalars:scalars"], dtype=float).reshape(-1, 2)
    assert 1 <= len(lat) <= len(t)  # a batch in which no set point was in time has no latency row
    sp = timing["latency_us"]["sp"]
    assert np.all((lat[:, 0] >= 0) & (lat[:, 0] <= lat[:, 1]))
    assert sp["max_us"] / BIN <= lat[:, 1].max() <= sp["max_us"] * BIN
    assert lat[:, 0].min() / BIN <= sp["median_us"] <= lat[:, 0].max() * BIN
    for topic in ("meas", "state"):
        got = rec[f"/latency/{topic}"]
        figs = np.array(got["Scalars:scalars"], dtype=float).reshape(-1, 2)
        top = timing["latency_us"][topic]["max_us"]
        assert 10 <= len(figs) <= 17 and got["t"] == sorted(got["t"]), topic  # a batch of about 0.1 s, 1.5 s
        assert np.all((figs >= 0) & (figs <= top * 1.07)) and np.all(figs[:, 0] <= figs[:, 1]), topic
        assert figs[:, 1].max() == pytest.approx(top, rel=0.07), topic


def _session_pids(sid: int) -> set[int]:
    out = subprocess.run(["pgrep", "-s", str(sid)], capture_output=True, text=True).stdout
    return {int(p) for p in out.split()}


def _listening(pids: set[int]) -> list[str]:
    """Local addresses on which these processes listen (TCP), from `ss -ltnpH`."""
    lines = subprocess.run(["ss", "-ltnpH"], capture_output=True, text=True).stdout.splitlines()
    return [ln.split()[3] for ln in lines if any(f"pid={p}," in ln for p in pids)]


def _start(args: list[str]) -> tuple[subprocess.Popen[str], str]:
    """A voltswarm command in a session of its own; its stderr up to the line saying the viewer is open."""
    p = subprocess.Popen([sys.executable, "-m", "voltswarm", *args], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, start_new_session=True, env=NO_ANALYTICS)
    err = ""
    assert p.stderr is not None
    while True:
        line = p.stderr.readline()
        if not line:
            break
        err += line
        if "press Ctrl-C to close it" in line:
            break
    return p, err


@pytest.mark.slow
@pytest.mark.parametrize("how", ["run", "view"])
def test_the_web_viewer_listens_on_loopback_only_and_leaves_no_process(how: str, tmp_path: Path):
    """`run --viz serve` streams live to the web viewer and keeps it open after the run; `view DIR --web` reopens
    the recording. Each prints the viewer's URL on 127.0.0.1, every socket of the command's processes listens
    on 127.0.0.1 only, and Ctrl-C (SIGINT) or SIGTERM ends it with status 0 and no process left."""
    out = tmp_path / "run"
    if how == "run":
        p, err = _start(["run", str(ROOT / "scenarios/paper-s2.toml"), "--engine", "inprocess", "--viz", "serve",
                         "--out", str(out)])
    else:
        prep = subprocess.run([sys.executable, "-m", "voltswarm", "run", str(ROOT / "scenarios/paper-s1.toml"),
                               "--engine", "inprocess", "--viz", "save", "--out", str(out), "-q"], capture_output=True,
                              text=True, timeout=120)
        assert prep.returncode == 0, prep.stderr
        p, err = _start(["view", str(out), "--web"])
    try:
        assert "http://127.0.0.1:" in err, err
        port = int(err.split("http://127.0.0.1:")[1].split("/")[0])
        addresses = _listening(_session_pids(p.pid))
        assert f"127.0.0.1:{port}" in addresses
        assert addresses and all(a.startswith("127.0.0.1:") for a in addresses), addresses
        os.killpg(p.pid, signal.SIGINT if how == "run" else signal.SIGTERM)
        assert p.wait(timeout=30) == 0
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    for _ in range(50):
        if not _session_pids(p.pid):
            break
        time.sleep(0.1)
    assert not _session_pids(p.pid)
    assert (out / dashboard.RECORDING).stat().st_size > 0


VULKAN_ICDS = list(Path("/usr/share/vulkan/icd.d").glob("*.json")) if Path("/usr/share/vulkan/icd.d").is_dir() else []


@pytest.mark.slow
@pytest.mark.skipif(not VULKAN_ICDS, reason="no Vulkan driver for the headless viewer (.ci/run installs Debian's "
                    "mesa-vulkan-drivers; apt-get install mesa-vulkan-drivers)")
def test_the_headless_viewer_draws_every_panel(tmp_path: Path):
    """paper-s2's recording rendered by the headless native viewer: each agent's colour is drawn in the time
    series (left column) and in the communication graph (right column, third panel)."""
    from PIL import Image

    from voltswarm.viz import viewer

    out = tmp_path / "run"
    run = subprocess.run([sys.executable, "-m", "voltswarm", "run", str(ROOT / "scenarios/paper-s2.toml"),
                          "--engine", "inprocess", "--viz", "save", "--out", str(out), "-q"], capture_output=True,
                         text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    png = tmp_path / "dashboard.png"
    viewer.screenshot(out / dashboard.RECORDING, png)
    im = np.asarray(Image.open(png).convert("RGB")).astype(int)
    h, w, _ = im.shape
    regions = {"time series": im[:, : w // 2], "graph": im[int(0.52 * h):int(0.73 * h), w // 2:]}
    for name, region in regions.items():
        for agent, colour in enumerate(dashboard.colours(4), start=1):
            count = int((np.abs(region - colour).max(axis=2) <= 16).sum())
            assert count >= (200 if name == "time series" else 20), f"agent {agent}'s colour in the {name}: {count} px"


@pytest.mark.slow
def test_bench_viz_reports_the_swarm_cpu_with_and_without_the_dashboard():
    out = subprocess.run([sys.executable, "-m", "voltswarm", "bench", "viz", "--runs", "1", "--seconds", "1",
                          "--json"], capture_output=True, text=True, timeout=300, cwd="/")
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout)
    assert res["cpu_per_sim_s_with"] > 0 and res["cpu_per_sim_s_without"] > 0
    assert res["extra_pct"] == pytest.approx(100 * (res["cpu_per_sim_s_with"] / res["cpu_per_sim_s_without"] - 1))
    assert res["with"][0]["sim_s"] == pytest.approx(1.0)
