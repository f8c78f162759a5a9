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


def _namespaces(tag: str, pairs: list[tuple[str, str, str, str]]) -> Iterator[tuple[str, ...]]:
    """Network namespaces joined by veth pairs (ns1, addr1, ns2, addr2) with /24 addresses, their loopbacks up,
    nothing else in them; removed at teardown, which takes the veth pairs with them. Skips without root or `ip`."""
    if shutil.which("ip") is None or os.geteuid() != 0:
        pytest.skip("needs root and iproute2 (`ip`) to create network namespaces")
    names = list(dict.fromkeys(n for a, _, b, _ in pairs for n in (a, b)))
    made = []
    try:
        for n in names:
            r = _ip("netns", "add", f"{tag}{n}")
            if r.returncode != 0:
                pytest.skip(f"cannot create a network namespace here: {r.stderr.strip()}")
            made.append(f"{tag}{n}")
        steps = [("-n", m, "link", "set", "lo", "up") for m in made]
        for a, addr_a, b, addr_b in pairs:
            ends = ((f"{tag}{a}", f"{tag}{a}{b}", addr_a), (f"{tag}{b}", f"{tag}{b}{a}", addr_b))
            steps.append(("link", "add", ends[0][1], "type", "veth", "peer", "name", ends[1][1]))
            for ns, dev, addr in ends:
                steps += [("link", "set", dev, "netns", ns), ("-n", ns, "addr", "add", f"{addr}/24", "dev", dev),
                          ("-n", ns, "link", "set", dev, "up")]
        for s in steps:
            r = _ip(*s)
            assert r.returncode == 0, (s, r.stderr)
        yield tuple(made)
    finally:
        for n in made:
            _ip("netns", "del", n)


@pytest.fixture
def two_hosts() -> Iterator[tuple[str, ...]]:
    """Namespaces A and B, A's veth end at NET[0], B's at NET[1]."""
    yield from _namespaces(f"vs{os.getpid() % 100000}", [("a", NET[0], "b", NET[1])])


def _rx_bytes(ns: str, dev: str) -> int:
    """Bytes received by a namespace's veth end."""
    r = subprocess.run(["ip", "netns", "exec", ns, "cat", f"/sys/class/net/{dev}/statistics/rx_bytes"],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    return int(r.stdout)


HOST_A = ("coordinator", "plant", "agent-1", "agent-2")
HOST_B = ("agent-3", "agent-4", "topology")


def _host_certs(made: Path, host: Path, names: tuple[str, ...]) -> tuple[str, ...]:
    """What an operator gives one host: the CA's and every component's certificate, and the keys of its own
    components only (never ca.key); the --secure options that use it."""
    host.mkdir(mode=0o700)
    for f in made.iterdir():
        if f.suffix == ".pem" or (f.stem in names and f.suffix == ".key"):
            shutil.copy2(f, host / f.name)
    return ("--secure", "--certs", str(host))


CLI = [sys.executable, "-m", "voltswarm"]


class Hosts:
    """The processes started in the namespaces; every one still running is killed (its process group) at exit."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen[str]] = []

    def start(self, ns: str, *args: str) -> subprocess.Popen[str]:
        p = subprocess.Popen(["ip", "netns", "exec", ns, *CLI, *args], cwd=ROOT, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, start_new_session=True)
        self.procs.append(p)
        return p

    def __enter__(self) -> Hosts:
        return self

    def __exit__(self, *_exc: object) -> None:
        for p in self.procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()


def _certificates(tmp_path: Path, hosts: dict[str, tuple[str, ...]], *extra: str) -> dict[str, tuple[str, ...]]:
    """One set made by `voltswarm certs`, handed out per host as an operator would: {host: its --secure options}."""
    made = tmp_path / "certs"
    assert subprocess.run([*CLI, "certs", str(made), "--agents", "1,2,3,4", *extra], capture_output=True).returncode == 0
    return {h: _host_certs(made, tmp_path / h, names) for h, names in hosts.items()}


def _assert_one_host_trace(out: Path, tmp_path: Path) -> None:
    ref = tmp_path / "one-host"
    one = subprocess.run([*CLI, "run", str(SCENARIO), "--engine", "inprocess", "--out", str(ref), "-q"],
                         capture_output=True, text=True, timeout=300)
    assert one.returncode == 0, one.stderr
    assert (out / "trace.csv").read_bytes() == (ref / "trace.csv").read_bytes()


@pytest.mark.slow
@pytest.mark.parametrize("secure", [False, True], ids=["tcp", "secure"])
def test_paper_s2_across_two_hosts_gives_the_one_host_trace(two_hosts: tuple[str, ...], tmp_path: Path,
                                                            secure: bool):
    """Host A: the coordinator and recorder, the plant server, agents 1 and 2; host B: agents 3 and 4 and the
    topology controller. Each listens on its own host's address only (nothing on B listens on A's); B's
    components know only A's coordinator endpoint and find the rest through it. The run passes, its
    trace.csv is the one-host (in-process) trace byte for byte, and the states crossed the veth. Secure: TLS
    links, each host holding the certificates and only its own components' keys."""
    a, b = two_hosts
    scheme, sec = ("tls", _certificates(tmp_path, {"a": HOST_A, "b": HOST_B})) if secure else ("tcp", {"a": (), "b": ()})
    run_id, coord = f"mh-{os.getpid()}", f"{scheme}/{NET[0]}:7447"
    out = tmp_path / "run"
    rx0 = _rx_bytes(b, f"{b}a")
    with Hosts() as hosts:
        hosts.start(a, "record", str(SCENARIO), "--run-id", run_id, "--listen", coord, "--out", str(out), *sec["a"])
        join = ("--run-id", run_id, "--connect", coord)
        hosts.start(a, "plant", *join, "--listen", f"{scheme}/{NET[0]}:0", *sec["a"])
        for i in ("1", "2"):
            hosts.start(a, "agent", "--id", i, *join, "--listen", f"{scheme}/{NET[0]}:0", *sec["a"])
        for i in ("3", "4"):
            hosts.start(b, "agent", "--id", i, *join, "--listen", f"{scheme}/{NET[1]}:0", *sec["b"])
        hosts.start(b, "topology", *join, "--listen", f"{scheme}/{NET[1]}:0", *sec["b"])
        results = [p.communicate(timeout=300) for p in hosts.procs]
    assert [p.returncode for p in hosts.procs] == [0] * len(hosts.procs), results
    assert "PASS" in results[0][0], results[0]
    _assert_one_host_trace(out, tmp_path)
    # 4 s of 10 ms steps: host B's agents received hundreds of measurements and states over the veth
    assert _rx_bytes(b, f"{b}a") - rx0 > 200_000


@pytest.fixture
def routed_hosts() -> Iterator[tuple[str, ...]]:
    """Namespaces A and B, which cannot reach each other, and R, which both reach: A at ROUTED[0] facing R's
    ROUTED[1], B at ROUTED[2] facing R's ROUTED[3]; R does not forward IP (a namespace's default)."""
    yield from _namespaces(f"vr{os.getpid() % 100000}", [("a", ROUTED[0], "r", ROUTED[1]),
                                                           ("b", ROUTED[2], "r", ROUTED[3])])


ROUTED = ("10.78.0.1", "10.78.0.254", "10.79.0.2", "10.79.0.254")


@pytest.mark.slow
@pytest.mark.parametrize("secure", [False, True], ids=["tcp", "secure"])
def test_a_router_joins_hosts_that_cannot_reach_each_other(routed_hosts: tuple[str, ...], tmp_path: Path,
                                                           secure: bool):
    """`voltswarm router` on host R, which both A and B reach while A and B have no route to each other: the
    router connects to the coordinator on A, A's components connect to both, B's join through the router as
    clients, and paper-s2 passes with the one-host trace byte for byte; everything B received came through R.
    Secure: the router has a certificate of its own and applies the run's access control."""
    a, r, b = routed_hosts
    assert _ip("-n", b, "route", "get", ROUTED[0]).returncode != 0  # B has no way to A but through the router
    run_id = f"rt-{os.getpid()}"
    scheme, sec = "tcp", {"a": (), "b": (), "r": ()}
    if secure:
        scheme, sec = "tls", _certificates(tmp_path, {"a": HOST_A, "b": HOST_B, "r": ("router",)}, "--router")
        sec["r"] += ("--run-id", run_id)
    coord, router_a, router_b = (f"{scheme}/{ROUTED[0]}:7447", f"{scheme}/{ROUTED[1]}:7448",
                                 f"{scheme}/{ROUTED[3]}:7448")
    out = tmp_path / "run"
    rx0 = _rx_bytes(b, f"{b}r")
    with Hosts() as hosts:
        hosts.start(a, "record", str(SCENARIO), "--run-id", run_id, "--listen", coord, "--out", str(out), "--timeout",
                    "60", *sec["a"])
        router = hosts.start(r, "router", "--listen", router_a, "--listen", router_b, "--connect", coord, *sec["r"])
        assert router.stderr is not None and "listening" in router.stderr.readline()  # clients need it up first
        on_a = ("--run-id", run_id, "--timeout", "60", "--connect", coord, "--connect", router_a,
                "--listen", f"{scheme}/{ROUTED[0]}:0")
        on_b = ("--run-id", run_id, "--timeout", "60", "--connect", router_b, "--client")  # through the router only
        hosts.start(a, "plant", *on_a, *sec["a"])
        for i in ("1", "2"):
            hosts.start(a, "agent", "--id", i, *on_a, *sec["a"])
        for i in ("3", "4"):
            hosts.start(b, "agent", "--id", i, *on_b, *sec["b"])
        hosts.start(b, "topology", *on_b, *sec["b"])
        run = [p for p in hosts.procs if p is not router]
        results = [p.communicate(timeout=300) for p in run]
        os.killpg(router.pid, signal.SIGTERM)  # it ends cleanly on SIGTERM
        router_out = router.communicate(timeout=30)
    assert [p.returncode for p in run] == [0] * len(run), results
    assert router.returncode == 0, router_out
    assert "PASS" in results[0][0], results[0]
    _assert_one_host_trace(out, tmp_path)
    assert _rx_bytes(b, f"{b}r") - rx0 > 200_000  # B's only link is to the router
