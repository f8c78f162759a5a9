"""A secure swarm (`--secure`): certificates made right, bad ones named, peers without a certificate of the run's CA
kept out, and a peer holding agent 2's certificate unable to put anything but agent 2's messages or to read
another component's mailbox, while the run's trace stays the in-process engine's."""

from __future__ import annotations

import json
import os
import socket
import stat
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
import zenoh
from support import calibrate, held, not_held
from support import cli as _cli

from voltswarm.engines import RunControl, inprocess
from voltswarm.engines import swarm as swarm_engine
from voltswarm.errors import InputError
from voltswarm.results.sinks import RunRecorder
from voltswarm.results.summary import OVERLOADED_PCT
from voltswarm.runtime import security, wire
from voltswarm.runtime.bus import BusConfig
from voltswarm.scenario.plan import load_plan

ROOT = Path(__file__).resolve().parents[2]
S2 = ROOT / "scenarios/paper-s2.toml"


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("certs") / "run"
    out = _cli("certs", str(d), "--agents", "1,2,3,4")
    assert out.returncode == 0, out.stderr
    return d


# -- the certificates ---------------------------------------------------------------------------------------------


def test_certs_makes_a_ca_and_one_certificate_per_component_that_openssl_verifies(certs: Path):
    names = ["coordinator", "plant", "topology", "agent-1", "agent-2", "agent-3", "agent-4"]
    assert sorted(p.name for p in certs.iterdir()) == sorted(["ca.pem", "ca.key", *(f"{n}{s}" for n in names
                                                                                    for s in (".pem", ".key"))])
    assert stat.S_IMODE(certs.stat().st_mode) == 0o700
    for key in certs.glob("*.key"):  # never readable by the group or others, whatever the umask
        assert stat.S_IMODE(key.stat().st_mode) == 0o600, key
    for n in names:  # an independent check of the chain, the name and the purposes
        out = subprocess.run(["openssl", "verify", "-CAfile", str(certs / "ca.pem"), "-purpose", "sslclient",
                              str(certs / f"{n}.pem")], capture_output=True, text=True)
        assert out.returncode == 0 and out.stdout.strip().endswith(": OK"), out.stdout + out.stderr
        out = subprocess.run(["openssl", "verify", "-CAfile", str(certs / "ca.pem"), "-purpose", "sslserver",
                              str(certs / f"{n}.pem")], capture_output=True, text=True)
        assert out.returncode == 0, out.stdout + out.stderr
        subject = subprocess.run(["openssl", "x509", "-noout", "-subject", "-in", str(certs / f"{n}.pem")],
                                 capture_output=True, text=True).stdout
        assert subject.strip().endswith(f"CN = {n}") or subject.strip().endswith(f"CN={n}"), subject
    assert security.identity(certs, "agent-3").roster == tuple(sorted(names))


def test_certs_refuses_a_directory_that_holds_a_set_and_bad_agent_ids(certs: Path, tmp_path: Path):
    again = _cli("certs", str(certs), "--agents", "1,2")
    assert again.returncode == 2 and "already holds" in again.stderr and "ca.pem" in again.stderr
    bad = _cli("certs", str(tmp_path / "x"), "--agents", "1,,2")
    assert bad.returncode == 2 and "--agents" in bad.stderr
    dup = _cli("certs", str(tmp_path / "y"), "--agents", "1,1")
    assert dup.returncode == 2 and "distinct" in dup.stderr


def _copy(src: Path, dst: Path) -> Path:
    dst.mkdir(mode=0o700)
    for f in src.iterdir():
        (dst / f.name).write_bytes(f.read_bytes())
        os.chmod(dst / f.name, stat.S_IMODE(f.stat().st_mode))
    return dst


def test_each_wrong_certificate_directory_is_named_with_what_to_do(certs: Path, tmp_path: Path):
    other = tmp_path / "other"
    security.make_certs(other, ["agent-2"])

    def problem(d: Path, name: str) -> str:
        with pytest.raises(InputError) as err:
            security.identity(d, name)
        return str(err.value)

    d = _copy(certs, tmp_path / "d1")
    os.chmod(d / "agent-2.key", 0o644)
    assert "chmod 600" in problem(d, "agent-2") and "agent-2.key" in problem(d, "agent-2")
    d = _copy(certs, tmp_path / "d2")
    (d / "agent-2.pem").write_bytes((other / "agent-2.pem").read_bytes())  # signed by another CA
    assert "not signed by" in problem(d, "agent-1") and "agent-2.pem" in problem(d, "agent-1")
    d = _copy(certs, tmp_path / "d3")
    (d / "agent-2.key").unlink()
    assert "agent-2.key" in problem(d, "agent-2") and "missing" in problem(d, "agent-2")
    security.identity(d, "agent-1")  # another component's key is not needed here
    d = _copy(certs, tmp_path / "d4")
    (d / "agent-2.key").write_bytes((other / "agent-2.key").read_bytes())
    assert "does not belong" in problem(d, "agent-2")
    d = _copy(certs, tmp_path / "d5")
    (d / "plant.pem").rename(d / "agent-9.pem")  # a certificate under another component's name
    assert "common name is 'plant'" in problem(d, "agent-1")
    assert "no such directory" in problem(tmp_path / "nowhere", "plant")


@pytest.mark.parametrize("args,words", [
    (["run", str(S2), "--secure", "--engine", "inprocess"], ["--secure", "swarm"]),
    (["run", str(S2), "--certs", "x"], ["x", "no such directory"]),  # secure by default: --certs alone will do
    (["run", str(S2), "--insecure", "--certs", "x"], ["--insecure", "contradict"]),
    (["run", str(S2), "--insecure", "--secure"], ["--insecure", "contradict"]),
    (["record", str(S2), "--run-id", "r", "--secure"], ["--secure", "needs --certs"]),
    (["plant", "--run-id", "r", "--secure"], ["--secure", "needs --certs"]),
    (["agent", "--id", "1", "--run-id", "r", "--certs", "x"], ["--certs", "add --secure"]),
    (["topology", "--run-id", "r", "--connect", "tls/127.0.0.1:1"], ["tls/127.0.0.1:1", "needs --secure"]),
    (["agent", "--id", "1", "--run-id", "r", "--client"], ["--client", "--connect"]),
    (["router", "--secure", "--certs", "x"], ["x", "no such directory"]),
])
def test_secure_options_in_the_wrong_place_exit_2_naming_them(args: list[str], words: list[str]):
    out = _cli(*args)
    assert out.returncode == 2, out.stderr
    assert all(w in out.stderr for w in words), out.stderr


def test_a_secure_run_refuses_endpoints_that_are_not_tls_and_certificates_it_lacks(certs: Path, tmp_path: Path):
    out = _cli("plant", "--run-id", "r", "--secure", "--certs", str(certs), "--listen", "tcp/127.0.0.1:0")
    assert out.returncode == 2 and "TLS endpoints only" in out.stderr, out.stderr
    d = _copy(certs, tmp_path / "few")
    (d / "agent-4.pem").unlink()
    out = _cli("run", str(S2), "--secure", "--certs", str(d), "--out", str(tmp_path / "run"))
    assert out.returncode == 2 and "agent-4" in out.stderr and "voltswarm certs" in out.stderr, out.stderr
    assert not (tmp_path / "run" / "summary.json").exists()


# -- the run -------------------------------------------------------------------------------------------------------


def _peer_config(port: int, run_id: str, identity: security.Identity | None, ca: Path) -> zenoh.Config:
    """A peer of our own making, with no access control of its own (an intruder need not apply any)."""
    if identity is not None:
        c = BusConfig(listen=("tls/127.0.0.1:0",), connect=(f"tls/127.0.0.1:{port}",), identity=identity,
                      run_id=run_id).zenoh_config()
        c.insert_json5("access_control", json.dumps({"enabled": False}))
        return c
    c = BusConfig(listen=(), connect=(f"tls/127.0.0.1:{port}",)).zenoh_config()  # TLS, no certificate of its own
    c.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(ca)))
    c.insert_json5("transport/link/tls/verify_name_on_connect", "false")
    return c


def _wait_listening(port: int) -> None:
    deadline = time.monotonic() + 120
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            return
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)


class Intruders(threading.Thread):
    """Once the run is well under way: a peer with agent 2's certificate puts agent 3's states, another agent's set
    point and the plant's measurements, subscribes to agent 3's and the plant's mailboxes, and (the control) puts
    one set point of its own, agent 2's, which the plant server must see; and peers without a certificate, with
    one of another CA, or on plain TCP try to join."""

    def __init__(self, port: int, run_id: str, certs: Path, stranger: Path) -> None:
        super().__init__(daemon=True)
        self.port, self.run_id, self.certs, self.stranger = port, run_id, certs, stranger
        self.root = f"voltswarm/{run_id}/"
        self.error: BaseException | None = None
        self.meas_seen = 0  # by the holder of agent 2's certificate: what agent 2 may read
        self.eavesdropped: list[str] = []  # what it must not read
        self.outsiders: dict[str, int] = {}  # per outsider: the run's messages it received
        self.outsider_peers: dict[str, int] = {}

    def run(self) -> None:
        try:
            self._run()
        except BaseException as exc:  # reported by the test
            self.error = exc

    def _run(self) -> None:
        _wait_listening(self.port)
        got: Counter[str] = Counter()
        sessions = {"no certificate": _peer_config(self.port, self.run_id, None, self.certs / "ca.pem"),
                    "another CA's agent-2": _peer_config(self.port, self.run_id,
                                                         security.identity(self.stranger, "agent-2"),
                                                         self.stranger / "ca.pem")}
        plain = BusConfig(listen=(), connect=(f"tcp/127.0.0.1:{self.port}",)).zenoh_config()
        sessions["plain TCP"] = plain
        outsiders = {n: zenoh.open(c) for n, c in sessions.items()}
        for n, s in outsiders.items():
            s.declare_subscriber(self.root + "**", lambda _s, n=n: got.update([n]))
        rogue = zenoh.open(_peer_config(self.port, self.run_id, security.identity(self.certs, "agent-2"),
                                        self.certs / "ca.pem"))
        try:
            self._intrude(rogue)
            for n, s in outsiders.items():
                self.outsider_peers[n] = len(list(s.info.peers_zid()))
            self.outsiders = {n: got[n] for n in outsiders}
        finally:
            for s in (rogue, *outsiders.values()):
                s.close()  # type: ignore[no-untyped-call]

    def _intrude(self, rogue: Any) -> None:
        ks: list[int] = []
        meas = rogue.declare_subscriber(self.root + "meas", zenoh.handlers.FifoChannel(1 << 16))
        for mailbox in ("to/agent-3/**", "to/plant/**", "to/recorder/**"):
            rogue.declare_subscriber(self.root + mailbox, lambda s: self.eavesdropped.append(str(s.key_expr)))
        deadline = time.monotonic() + 120
        while not ks or ks[-1] < 300:  # well into the run: every component is up and subscribed
            if time.monotonic() > deadline:
                raise TimeoutError("the holder of agent 2's certificate never saw step 300")
            sample = meas.try_recv()
            if sample is None:
                time.sleep(0.001)
                continue
            m, _ = wire.decode(sample.payload.to_bytes(), (wire.Meas, wire.Hello))
            if isinstance(m, wire.Meas):
                ks.append(m.k)
        k = ks[-1]
        # each of these would be counted by its receiver (a future step) if it got through
        forbidden = [("to/agent-4/state/3", wire.State("3", k + 500, 0.5, 0.0)),  # agent 3's state, to its neighbour
                     ("to/agent-2/state/3", wire.State("3", k + 500, 0.5, 0.0)),
                     ("to/plant/sp/1", wire.SetPoint("1", k + 1000, 20e3, True)),  # another agent's set point
                     ("to/plant/sp/3", wire.SetPoint("3", k + 1000, 20e3, True)),
                     ("meas", wire.Meas(k + 1000, [1.0] * 4, [2e4] * 4, [2e4] * 4, 1.0))]  # the plant's
        for key, msg in [*forbidden, ("to/plant/sp/2", wire.SetPoint("2", k + 1000, 20e3, True))]:  # its own: let in
            rogue.put(self.root + key, wire.encode(msg), allowed_destination=zenoh.Locality.REMOTE)
        time.sleep(0.5)
        while meas.try_recv() is not None:
            ks.append(0)
        self.meas_seen = len(ks)


@pytest.mark.slow
def test_a_secure_run_keeps_out_peers_without_a_certificate_and_holds_agent_2s_to_its_own_keys(
        certs: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    ref = tmp_path / "inprocess"
    ref.mkdir()
    inprocess.run(load_plan(S2), [RunRecorder(ref)], RunControl())
    run_id, port = f"secure-{os.getpid()}", swarm_engine.free_port()
    monkeypatch.setattr(swarm_engine, "new_run_id", lambda: run_id)
    monkeypatch.setattr(swarm_engine, "free_port", lambda: port)
    stranger = tmp_path / "stranger"
    security.make_certs(stranger, security.component_names(["1", "2", "3", "4"]))
    intruders = Intruders(port, run_id, certs, stranger)
    intruders.start()
    out = tmp_path / "swarm"
    out.mkdir()
    summary = swarm_engine.run(load_plan(S2), [RunRecorder(out)], RunControl(), secure=True, certs=certs)
    intruders.join(60)
    assert intruders.error is None, intruders.error
    assert summary.completed and summary.passed, summary.error
    assert (out / "trace.csv").read_bytes() == (ref / "trace.csv").read_bytes()
    # agent 2's own set point reached the plant server and was rejected there (its step is far ahead); of the
    # forbidden ones, which each receiver would have counted the same way, none arrived
    assert summary.comm.rejected_by == {wire.FUTURE: 1}
    assert intruders.meas_seen >= 300  # it was in the run and read what agent 2 reads
    assert intruders.eavesdropped == []  # and nothing of agent 3's, the plant server's or the recorder's mailbox
    assert intruders.outsiders == {"no certificate": 0, "another CA's agent-2": 0, "plain TCP": 0}
    assert intruders.outsider_peers == {"no certificate": 0, "another CA's agent-2": 0, "plain TCP": 0}


def test_a_holder_of_agent_2s_key_that_joins_a_busy_run_reads_nothing_meant_for_another(certs: Path):
    """A publisher sends to a peer that just joined before it knows that peer's subscriptions: each sender's own
    egress rules must keep those first messages from a peer not allowed to read them (ingress rules alone let a
    few through). Agent 4 streams its state to agent 3, which keeps receiving it (the control)."""
    run_id, port, root = f"egress-{os.getpid()}", swarm_engine.free_port(), f"voltswarm/egress-{os.getpid()}/"

    def session(name: str, listen: str, connect: tuple[str, ...]) -> Any:
        return zenoh.open(BusConfig(listen=(listen,), connect=connect, identity=security.identity(certs, name),
                                    run_id=run_id, lockstep=False).zenoh_config())

    sender = session("agent-4", f"tls/127.0.0.1:{port}", ())
    receiver = session("agent-3", "tls/127.0.0.1:0", (f"tls/127.0.0.1:{port}",))
    received = Counter[str]()
    receiver.declare_subscriber(root + "to/agent-3/**", lambda _s: received.update(["agent-3"]))
    publisher = sender.declare_publisher(root + "to/agent-3/state/4", express=True)
    stop = threading.Event()

    def stream() -> None:
        while not stop.is_set():
            publisher.put(b"state")
            time.sleep(0.0005)

    streamer = threading.Thread(target=stream, daemon=True)
    streamer.start()
    leaks = []
    try:
        for _ in range(20):
            rogue = zenoh.open(_peer_config(port, run_id, security.identity(certs, "agent-2"), certs / "ca.pem"))
            before = received["agent-3"]
            got = Counter[str]()
            rogue.declare_subscriber(root + "**", lambda s, got=got: got.update([str(s.key_expr)]))
            time.sleep(0.3)
            rogue.close()  # type: ignore[no-untyped-call]
            leaks.append(dict(got))
            assert received["agent-3"] > before, "agent 3 stopped receiving agent 4's state"
    finally:
        stop.set()
        streamer.join(5)
        for s in (receiver, sender):
            s.close()  # type: ignore[no-untyped-call]
    assert leaks == [{}] * 20


@pytest.mark.realtime
def test_paper_s2_holds_in_real_time_with_secure_links(tmp_path: Path):
    """A throwaway set of certificates, made for the run and deleted after it; judged after a calibration."""
    plan = load_plan(S2)
    floor = calibrate(len(plan.ids), plan.dt, plan.channel.comm_period)
    if not held(floor):
        pytest.skip(not_held(floor, "paper-s2 in real time with --secure"))
    before = set(Path(os.environ.get("TMPDIR", "/tmp")).glob("voltswarm-*-certs-*"))
    out = _cli("run", str(S2), "--clock", "realtime", "--secure", "--out", str(tmp_path), "-q")
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["completed"], out.stderr[-2000:]
    assert set(Path(os.environ.get("TMPDIR", "/tmp")).glob("voltswarm-*-certs-*")) == before
    assert s["timing"]["deadline_miss_pct"] <= OVERLOADED_PCT, (s["timing"]["deadline_miss_pct"], floor)
    assert out.returncode == 0, (out.stderr[-2000:], [e for e in s["expect"] if not e["passed"]], s["timing"])
    assert s["comm"]["rejected"] == 0 and s["timing"]["latency_us"]["sp"]["n"] > 0


@pytest.mark.slow
def test_scripted_faults_run_the_same_with_secure_links(certs: Path, tmp_path: Path):
    """A killed agent restarted (its join request), the topology controller restarted (the plant's sync), a paused
    agent, the plant server asking the launcher for each: every message of these paths is allowed, and the
    lockstep trace is the one of the same run without --secure."""
    scenario = str(ROOT / "scenarios/faults.toml")
    plain = _cli("run", scenario, "--out", str(tmp_path / "plain"), "-q")
    secure = _cli("run", scenario, "--secure", "--certs", str(certs), "--out", str(tmp_path / "secure"), "-q")
    assert plain.returncode == 0 and secure.returncode == 0, (plain.stderr[-2000:], secure.stderr[-2000:])
    assert (tmp_path / "secure/trace.csv").read_bytes() == (tmp_path / "plain/trace.csv").read_bytes()
    faults = json.loads((tmp_path / "secure/summary.json").read_text())["faults"]
    assert len(faults) == 3 and all(f["done_s"] is not None and f["back_s"] is not None for f in faults), faults


def test_an_operators_own_ca_made_with_openssl_as_documented_runs_a_secure_swarm(tmp_path: Path):
    """docs/concepts/security.md, "Your own CA": the CA and every component's certificate made by OpenSSL, not by us."""
    d = tmp_path / "own"
    d.mkdir(mode=0o700)

    def sh(cmd: str) -> None:
        r = subprocess.run(["bash", "-c", cmd], cwd=d, capture_output=True, text=True)
        assert r.returncode == 0, r.stderr

    sh("openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -subj '/CN=feeder CA' -days 2 "
       "-keyout ca.key -out ca.pem -addext basicConstraints=critical,CA:TRUE -addext keyUsage=critical,keyCertSign")
    for n in security.component_names(["1", "2", "3", "4"]):  # the commands of docs/concepts/security.md, for each name
        sh(f"openssl req -new -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -subj '/CN={n}' -keyout {n}.key "
           f"-out {n}.csr && openssl x509 -req -in {n}.csr -CA ca.pem -CAkey ca.key -days 30 -out {n}.pem -extfile "
           f"<(printf 'basicConstraints=critical,CA:FALSE\\nextendedKeyUsage=serverAuth,clientAuth\\n"
           f"subjectAltName=DNS:{n}') && chmod 600 {n}.key")
    out = _cli("run", str(S2), "--secure", "--certs", str(d), "--set", "scenario.duration_s=1", "--set", "expect=[]",
               "--out", str(tmp_path / "run"), "-q")
    s = json.loads((tmp_path / "run/summary.json").read_text())
    assert s["completed"] and s["stop"] == "end", out.stderr[-2000:]
    assert s["sim_s"] == pytest.approx(1.0)


def _key_files(root: Path) -> list[Path]:
    """Files under root that hold a private key (PEM)."""
    out = []
    for p in root.rglob("*"):
        try:
            if p.is_file() and b"PRIVATE KEY" in p.read_bytes():
                out.append(p)
        except OSError:
            pass
    return out


@pytest.mark.slow
def test_a_sigkilled_launcher_of_a_default_run_leaves_no_process_and_no_key_on_disk(tmp_path: Path, children_of,
                                                                                     run_ids):
    """voltswarm run is secure by default, with a throwaway CA that only ever lives in memory: SIGKILL its launcher
    mid-run, ten times, and every component is gone within 10 s (they die with their parent) and no private key was
    ever written under the temporary directory the run had (TMPDIR) or its output directory."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = {**os.environ, "TMPDIR": str(tmp)}
    for i in range(10):
        out = tmp_path / f"run{i}"
        proc = subprocess.Popen([sys.executable, "-m", "voltswarm", "run", str(S2), "--set", "scenario.duration_s=60",
                                 "--out", str(out), "-q"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
        try:
            kids: dict[int, str] = {}
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline:
                kids |= children_of(proc.pid)
                trace = out / "trace.csv"
                if len(kids) == 6 and trace.exists() and trace.read_text().count("\n") > 20:
                    break
                assert proc.poll() is None, proc.communicate()
                time.sleep(0.05)
            assert len(kids) == 6, kids
            proc.kill()
            proc.wait()
            ours = set(kids.values())
            gone_by = time.monotonic() + 10
            while ours & run_ids() and time.monotonic() < gone_by:
                time.sleep(0.1)
            assert not ours & run_ids(), f"run {i}: components outlived their launcher"
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        assert _key_files(tmp) == [] and _key_files(out) == [], (i, _key_files(tmp), _key_files(out))
