"""The swarm across two hosts: two network namespaces joined by a veth pair stand for two machines, and the
components started in them with --connect/--listen run paper-s2 as on one host, byte for byte."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "scenarios/paper-s2.toml"
NET = ("10.77.0.1", "10.77.0.2")  # inside the two namespaces only


def _ip(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)


@pytest.fixture
def two_hosts() -> Iterator[tuple[str, str]]:
    """Namespaces A and B, A's veth end at NET[0], B's at NET[1], nothing else in either (and their
    loopbacks up); removed at teardown, which takes their veth pair with them."""
    if shutil.which("ip") is None or os.geteuid() != 0:
        pytest.skip("needs root and iproute2 (`ip`) to create network namespaces")
    tag = f"vs{os.getpid() % 100000}"
    ns = (f"{tag}a", f"{tag}b")
    made = []
    try:
        for n in ns:
            r = _ip("netns", "add", n)
            if r.returncode != 0:
                pytest.skip(f"cannot create a network namespace here: {r.stderr.strip()}")
            made.append(n)
        steps = [("link", "add", f"{tag}a", "type", "veth", "peer", "name", f"{tag}b")]
        for n, addr in zip(ns, NET, strict=True):
            steps += [("link", "set", n, "netns", n), ("-n", n, "addr", "add", f"{addr}/24", "dev", n),
                      ("-n", n, "link", "set", n, "up"), ("-n", n, "link", "set", "lo", "up")]
        for s in steps:
            r = _ip(*s)
            assert r.returncode == 0, (s, r.stderr)
        yield ns
    finally:
        for n in made:
            _ip("netns", "del", n)


def _rx_bytes(ns: str) -> int:
    """Bytes received by the namespace's veth end (its only way out)."""
    r = subprocess.run(["ip", "netns", "exec", ns, "cat", f"/sys/class/net/{ns}/statistics/rx_bytes"],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    return int(r.stdout)


@pytest.mark.slow
def test_paper_s2_across_two_hosts_gives_the_one_host_trace(two_hosts: tuple[str, str], tmp_path: Path):
    """Host A: the coordinator and recorder, the plant server, agents 1 and 2; host B: agents 3 and 4 and the
    topology controller. Each listens on its own host's address only (nothing on B listens on A's); B's
    components know only A's coordinator endpoint and find the rest through it. The run passes, its
    trace.csv is the one-host (in-process) trace byte for byte, and the states crossed the veth."""
    a, b = two_hosts
    run_id, coord = f"mh-{os.getpid()}", f"tcp/{NET[0]}:7447"
    cli = [sys.executable, "-m", "voltswarm.cli"]
    procs: list[subprocess.Popen[str]] = []

    def start(ns: str, *args: str) -> None:
        procs.append(subprocess.Popen(["ip", "netns", "exec", ns, *cli, *args], cwd=ROOT, stdout=subprocess.PIPE,
                                      stderr=subprocess.PIPE, text=True, start_new_session=True))

    out = tmp_path / "run"
    rx0 = _rx_bytes(b)
    try:
        start(a, "record", str(SCENARIO), "--run-id", run_id, "--listen", coord, "--out", str(out))
        join = ("--run-id", run_id, "--connect", coord)
        start(a, "plant", *join, "--listen", f"tcp/{NET[0]}:0")
        for i in ("1", "2"):
            start(a, "agent", "--id", i, *join, "--listen", f"tcp/{NET[0]}:0")
        for i in ("3", "4"):
            start(b, "agent", "--id", i, *join, "--listen", f"tcp/{NET[1]}:0")
        start(b, "topology", *join, "--listen", f"tcp/{NET[1]}:0")
        results = [p.communicate(timeout=300) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
    assert [p.returncode for p in procs] == [0] * len(procs), results
    assert "PASS" in results[0][0], results[0]
    ref = tmp_path / "one-host"
    one = subprocess.run([*cli, "run", str(SCENARIO), "--engine", "inprocess", "--out", str(ref), "-q"],
                         capture_output=True, text=True, timeout=300)
    assert one.returncode == 0, one.stderr
    assert (out / "trace.csv").read_bytes() == (ref / "trace.csv").read_bytes()
    # 4 s of 1 ms steps: host B's agents received thousands of measurements and states over the veth
    assert _rx_bytes(b) - rx0 > 1_000_000
