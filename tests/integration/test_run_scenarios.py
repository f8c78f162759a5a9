"""`voltswarm run` as users and scripts call it: every shipped scenario, the contract's files, determinism."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from support import cli

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = sorted((ROOT / "scenarios").glob("*.toml"))
IN_PROCESS = [p for p in SCENARIOS if "[[faults]]" not in p.read_text()]  # process faults are for the swarm only
SUMMARY_KEYS = {"scenario", "engine", "clock", "seed", "sim_s", "wall_s", "metrics", "agents", "expect", "comm"}
METRIC_KEYS = {"v_ref_pu", "v_pilot_final_pu", "v_pilot_error_pct", "settling_s", "sharing_spread_pct", "rho_max"}
AGENT_KEYS = {"rho_final", "x1_final", "dq_final_mvar", "alive", "in_consensus"}


def run(*args: str) -> subprocess.CompletedProcess[str]:
    """`voltswarm run ARGS`, in this process."""
    return cli("run", *args)


def test_the_shipped_scenarios_are_there():
    names = {p.stem for p in SCENARIOS}
    assert {"paper-s1", "paper-s2", "paper-s3", "paper-s4"} <= names
    assert {"di-ring", "di-switching", "di-switching-paper", "di-delays", "di-100", "faults"} <= names


@pytest.mark.slow
@pytest.mark.parametrize("scenario", IN_PROCESS, ids=[p.stem for p in IN_PROCESS])
def test_scenario_passes_its_expectations(scenario: Path, tmp_path: Path):
    out = run(str(scenario), "--engine", "inprocess", "--out", str(tmp_path))
    assert out.returncode == 0, out.stdout + out.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert set(summary) >= SUMMARY_KEYS and set(summary["metrics"]) >= METRIC_KEYS
    assert summary["engine"] == "inprocess" and summary["expect"]
    assert all(e["passed"] for e in summary["expect"]) and {"name", "passed", "value", "limit"} <= set(summary["expect"][0])
    assert set(summary["comm"]) == {"sent", "delivered", "dropped", "rejected", "rejected_by"}
    for agent in summary["agents"].values():
        assert set(agent) >= AGENT_KEYS
    with (tmp_path / "trace.csv").open() as fh:
        rows = list(csv.reader(fh))
    head = rows[0]
    assert head[:3] == ["t", "v_pilot_pu", "dq_ref"]
    ids = list(summary["agents"])
    assert head[3:9] == [f"x1_{ids[0]}", f"x2_{ids[0]}", f"rho_{ids[0]}", f"dq_{ids[0]}_mvar", f"vn_{ids[0]}_pu",
                         f"vt_{ids[0]}_pu"]
    assert all(h.startswith("link_") for h in head[3 + 6 * len(ids):])
    assert all(len(r) == len(head) for r in rows)
    vt = [r[head.index(f"vt_{a}_pu")] for r in rows[1:] for a in ids]  # empty on the double integrator
    assert all(0.5 < float(v) < 1.5 for v in vt) if summary["metrics"]["v_ref_pu"] is not None else not any(vt)
    assert float(rows[-1][0]) == pytest.approx(summary["sim_s"])


@pytest.mark.slow
def test_paper_figures(tmp_path: Path):
    """The figures quoted in the README: pilot error, settling and sharing of the paper's scenarios."""
    out = {}
    for k in (2, 3, 4):
        d = tmp_path / f"s{k}"
        assert run(str(ROOT / f"scenarios/paper-s{k}.toml"), "--out", str(d), "-q").returncode == 0
        out[k] = json.loads((d / "summary.json").read_text())["metrics"]
    for k in (2, 3, 4):
        assert out[k]["v_pilot_error_pct"] < 0.1 and out[k]["settling_s"] < 2.0


def test_same_seed_same_trace(tmp_path: Path):
    """Identical trace.csv twice for the same scenario and seed (noise, toggling, delays), another with another
    seed: on the in-process engine, the reference the swarm equals byte for byte (test_swarm), over the first
    second, where paper-s3's events and its link toggling are."""
    scen = ROOT / "scenarios/paper-s3.toml"
    a, b = tmp_path / "a", tmp_path / "b"
    short = ("--engine", "inprocess", "--set", "scenario.duration_s=1.0", "--set", "expect=[]", "-q")
    for d in (a, b):
        res = run(str(scen), "--out", str(d), "--seed", "7", *short)
        assert res.returncode == 0, res.stderr
    assert (a / "trace.csv").read_bytes() == (b / "trace.csv").read_bytes()
    c = tmp_path / "c"
    run(str(scen), "--out", str(c), "--seed", "8", *short)
    assert (c / "trace.csv").read_bytes() != (a / "trace.csv").read_bytes()  # the seed matters (noise)


def test_failed_expectation_exits_1(tmp_path: Path):
    res = run(str(ROOT / "scenarios/paper-s2.toml"), "--out", str(tmp_path), "--set", "controller.law=droop", "-q",
              "--engine", "inprocess")
    assert res.returncode == 1 and "FAIL" in res.stdout
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert not all(e["passed"] for e in summary["expect"])


BAD = [
    ("[scenario]\nname='x'\nduration_s=1.0\ncolour='red'\n", "scenario.colour", "unknown key"),
    ("[scenario]\nname='x'\nduration_s='long'\n", "scenario.duration_s", "must be a number"),
    ("network.delay_s=-0.1", "network.delay_s", "must be ≥ 0"),
    ("network.loss=1.5", "network.loss", "must be"),
    ("controller.law=safegarded", "controller.law", "no law 'safegarded' (did you mean 'safeguarded'?)"),
    ("controller.deadzone=0.1", "controller.deadzone", "give it as controller.params.deadzone"),
    ("controller.params.deadzone=-1", "controller.params.deadzone", "must be ≥ 0"),
    ("controller.params.dedzone=0.1", "controller.params.dedzone", "did you mean 'deadzone'"),
    ("controller.law=mylaws:Nothing", "controller.law", "module 'mylaws' does not import"),
    ("controller.comm_period_s=0.0015", "controller.comm_period_s", "whole multiple"),
    ("agents.1.iidg=IIDG9", "agents[1].iidg", "no IIDG 'IIDG9'"),
    ("grid_events.0.bus=Bus 99", "grid_events[0].bus", "no bus 'Bus 99'"),
    ("plant.case=no-such-case", "plant.case", "no such case file"),
    ("controller.params.gain=[60.0, 5.0]", "controller.params", "k2"),
]


@pytest.mark.parametrize(("edit", "key", "text"), BAD, ids=[b[1] for b in BAD])
def test_bad_scenario_exits_2_naming_the_key(edit: str, key: str, text: str, tmp_path: Path):
    base = ROOT / "scenarios/paper-s2.toml"
    if edit.startswith("["):
        path = tmp_path / "bad.toml"
        path.write_text(edit + "[plant]\nmodel='grid'\ncase='cigre-mv'\n")
        res = run(str(path), "--out", str(tmp_path / "o"))
    else:
        res = run(str(base), "--out", str(tmp_path / "o"), "--set", edit)
    assert res.returncode == 2, res.stdout + res.stderr
    assert key in res.stderr and text in res.stderr, res.stderr
    assert "Traceback" not in res.stderr


def _edited(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


def test_link_to_a_missing_agent_and_an_empty_graph(tmp_path: Path):
    base = (ROOT / "scenarios/paper-s2.toml").read_text()
    bad_link = base.replace('link = ["2", "3"]', 'link = ["2", "7"]')
    res = run(str(_edited(tmp_path, bad_link)), "--out", str(tmp_path / "o"))
    assert res.returncode == 2 and "network.events[0].link" in res.stderr and "'7'" in res.stderr, res.stderr
    empty = base.replace('graph = "ring"', 'graph = "edges"\nedges = []')
    res = run(str(_edited(tmp_path, empty)), "--out", str(tmp_path / "o"))
    assert res.returncode == 2 and "network.edges" in res.stderr and "non-empty" in res.stderr, res.stderr
    unknown = base.replace('graph = "ring"', 'graph = "edges"\nedges = [["1", "2"], ["2", "9"]]')
    res = run(str(_edited(tmp_path, unknown)), "--out", str(tmp_path / "o"))
    assert res.returncode == 2 and "network.edges" in res.stderr and "'9'" in res.stderr, res.stderr


def test_every_problem_at_once(tmp_path: Path):
    """Key problems and cross-reference problems (an IIDG the case does not have, a link to an agent that
    does not exist) in one pass, each named once."""
    res = run(str(ROOT / "scenarios/paper-s2.toml"), "--out", str(tmp_path), "--set", "network.delay_s=-1",
              "--set", "controller.law=x", "--set", "scenario.seeds=3", "--set", "agents.1.iidg=IIDG9",
              "--set", 'network.events.0.link=["2", "9"]')
    assert res.returncode == 2
    for key in ("network.delay_s", "controller.law", "scenario.seeds", "agents[1].iidg", "network.events[0].link"):
        assert res.stderr.count(f"({key})") == 1 or res.stderr.count(f"{key}:") == 1, (key, res.stderr)
    assert "did you mean 'seed'" in res.stderr and "the following 5 errors occurred" in res.stderr


def test_missing_file_and_bad_option(tmp_path: Path):
    res = run(str(tmp_path / "nope.toml"))
    assert res.returncode == 2 and "no such scenario file" in res.stderr
    res = run(str(ROOT / "scenarios/paper-s1.toml"), "--engine", "warp")
    assert res.returncode == 2 and "--engine" in res.stderr
    res = run(str(ROOT / "scenarios/paper-s1.toml"), "--set", "nonsense")
    assert res.returncode == 2 and "KEY=VALUE" in res.stderr


def _stepping(out: Path) -> Callable[[], bool]:
    """Readiness: the run has written its first simulated step (a trace row after the header)."""
    def ready() -> bool:
        try:
            with (out / "trace.csv").open() as fh:
                return sum(1 for _ in fh) >= 2
        except OSError:
            return False
    return ready


def _loaded(out: Path) -> Callable[[], bool]:
    """Readiness: the run has loaded its plan and made its output directory (its signal handlers are in place)."""
    return out.is_dir


def _stopped_run(tmp_path: Path, sig: int, ready: Callable[[], bool], scenario: str = "paper-s2.toml",
                 duration: str = "100", engine: str = "swarm",
                 kids: Callable[[int], dict[int, str]] | None = None) -> tuple[subprocess.CompletedProcess[str], set[str]]:
    """Start a long run as a user would from a shell (SIGINT delivered as by Ctrl-C), wait until `ready()`, and
    signal it; the result, and the run ids of its swarm processes just before the signal (if `kids` is given).
    engine: swarm, inprocess, or swarm:realtime (the swarm with --clock realtime)."""
    engine, _, clock = engine.partition(":")
    proc = subprocess.Popen([sys.executable, "-m", "voltswarm", "run", str(ROOT / "scenarios" / scenario),
                             "--out", str(tmp_path), "--set", f"scenario.duration_s={duration}", "--engine", engine,
                             "--clock", clock or "lockstep"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 120
        while not ready():
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate(timeout=5)
            time.sleep(0.02)
        ids = set(kids(proc.pid).values()) if kids is not None else set()  # the run ids of its processes
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err), ids


STOPS = [  # (engine, signal, when): when the run has loaded its plan (the swarm still starting), or is stepping
    pytest.param("swarm", signal.SIGINT, "stepping", id="int-stepping"),
    pytest.param("swarm", signal.SIGTERM, "loaded", id="term-loaded"),
    pytest.param("inprocess", signal.SIGTERM, "stepping", id="inprocess-term-stepping"),
    pytest.param("swarm", signal.SIGINT, "loaded", id="int-loaded", marks=pytest.mark.slow),
    pytest.param("swarm", signal.SIGTERM, "stepping", id="term-stepping", marks=pytest.mark.slow),
    pytest.param("inprocess", signal.SIGINT, "stepping", id="inprocess-int-stepping", marks=pytest.mark.slow),
    pytest.param("swarm:realtime", signal.SIGINT, "stepping", id="realtime-int-stepping", marks=pytest.mark.slow),
    pytest.param("swarm:realtime", signal.SIGTERM, "stepping", id="realtime-term-stepping", marks=pytest.mark.slow),
]


@pytest.mark.parametrize(("engine", "sig", "when"), STOPS)
def test_a_stopped_run_keeps_what_it_recorded(engine: str, sig: int, when: str, tmp_path: Path):
    """Ctrl-C or SIGTERM in a long paper-s2 run, on either engine, once it has loaded (the swarm's processes still
    starting) or once it steps: exit 3, summary.json says completed false with the planned and reached times, the
    expectations it could not decide are 'not judged', trace.csv holds every row up to the stop. A signal that
    comes between the output directory's making and the run's start may still give 130 (then it says so)."""
    tmp_path /= "out"  # made by the run: its making is the "loaded" readiness
    res, _ = _stopped_run(tmp_path, sig, (_loaded if when == "loaded" else _stepping)(tmp_path), engine=engine)
    if res.returncode == 130 and when == "loaded":
        assert "before the run started" in res.stderr, res.stderr
        return
    assert res.returncode == 3, res.stdout + res.stderr
    assert "Traceback" not in res.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["completed"] is False and summary["stop"] == "interrupted"
    assert summary["planned_s"] == pytest.approx(100.0) and 0 <= summary["sim_s"] < 100
    assert summary["sim_s"] > 0 or when == "loaded"
    assert summary["expect"] and {e["status"] for e in summary["expect"]} <= {"not judged", "failed"}
    assert all(e["passed"] is None for e in summary["expect"] if e["status"] == "not judged")
    with (tmp_path / "trace.csv").open() as fh:
        rows = list(csv.reader(fh))
    assert rows[0][:3] == ["t", "v_pilot_pu", "dq_ref"] and all(len(r) == len(rows[0]) for r in rows)
    if summary["sim_s"] > 0:
        assert float(rows[-1][0]) == pytest.approx(summary["sim_s"])
    assert f"INTERRUPTED at t = {summary['sim_s']:.3f} of 100.000 s" in res.stdout


def test_a_signal_before_the_run_starts_exits_130_and_writes_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """Ctrl-C while the plan loads (here: a real SIGINT to this process, from inside the load): exit 130, and it
    says that nothing was written."""
    from voltswarm.scenario import plan

    real = plan.load_plan

    def interrupted_load(*args: object, **kwargs: object) -> plan.RunPlan:
        os.kill(os.getpid(), signal.SIGINT)
        return real(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(plan, "load_plan", interrupted_load)
    res = run(str(ROOT / "scenarios/paper-s2.toml"), "--out", str(tmp_path / "o"), "--engine", "inprocess")
    assert res.returncode == 130, res.stdout + res.stderr
    assert "before the run started; nothing was written" in res.stderr
    assert not (tmp_path / "o" / "trace.csv").exists()


@pytest.mark.slow
def test_a_run_killed_outright_still_leaves_a_readable_summary_and_trace(tmp_path: Path, run_ids, children_of):
    """SIGKILL gives no chance to finish: what was flushed (every simulated second) stays readable, and the
    swarm's processes, told by the kernel that their parent died, are all gone within 5 s."""
    def flushed() -> bool:  # the first simulated second is on disk
        try:
            return json.loads((tmp_path / "summary.json").read_text())["sim_s"] >= 1.0
        except (OSError, ValueError):
            return False

    res, ours = _stopped_run(tmp_path, signal.SIGKILL, flushed, "di-ring.toml", "3600", kids=children_of)
    assert res.returncode == -signal.SIGKILL
    assert len(ours) == 1  # the swarm was running when the launcher was killed
    deadline = time.monotonic() + 5
    while ours & run_ids() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not ours & run_ids(), "a process of the killed launcher's run survived it"
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["stop"] == "running" and summary["completed"] is False and summary["sim_s"] >= 1.0
    rows = (tmp_path / "trace.csv").read_text().splitlines()
    assert all(len(r.split(",")) == len(rows[0].split(",")) for r in rows)
    assert float(rows[-1].split(",")[0]) >= summary["sim_s"]


UNBOUNDED = [
    ("di-100.toml", "plant.n_agents=1000000000", "plant.n_agents"),
    ("di-100.toml", "plant.n_agents=100000", "plant.n_agents"),
    ("di-100.toml", "network.graph=complete", None),  # 100 agents: fine, checked below with 10 000
    ("paper-s2.toml", "scenario.duration_s=1e15", "scenario.duration_s"),
    ("paper-s2.toml", "controller.control_period_s=1e-300", "controller.control_period_s"),
    ("paper-s2.toml", "network.delay_s=1e9", "network.delay_s"),
    ("di-100.toml", "network.mean_degree=150", "network.mean_degree"),
    ("paper-s2.toml", "network.events.0.period_s=0.0002", "network.events[0].period_s"),
]


LIMITED = (  # run in a process of its own under a 4 GB address-space limit: each case's code, message and time
    "import json, sys, time\n"
    "from support import cli\n"
    "out = []\n"
    "for scenario, edit, key in json.loads(sys.argv[1]):\n"
    "    t0 = time.perf_counter()\n"
    "    res = cli('run', scenario, '--out', sys.argv[2], '--set', edit)\n"
    "    out.append([res.returncode, res.stdout + res.stderr, time.perf_counter() - t0])\n"
    "print(json.dumps(out))\n"
)


def test_what_one_machine_cannot_run_exits_2_at_once_naming_the_key(tmp_path: Path):
    """Under a 4 GB address-space limit, within 5 s each, without a traceback, and before anything is written."""
    cases = [(str(ROOT / "scenarios" / s), edit, key) for s, edit, key in UNBOUNDED if key]
    res = subprocess.run(["bash", "-c", 'ulimit -v 4000000 && exec "$@"', "run", sys.executable, "-c", LIMITED,
                          json.dumps(cases), str(tmp_path / "o")], capture_output=True, text=True, timeout=120,
                         env={**os.environ, "PYTHONPATH": str(ROOT / "tests")})
    assert res.returncode == 0, res.stderr
    for (_, edit, key), (code, text, elapsed) in zip(cases, json.loads(res.stdout), strict=True):
        assert code == 2, (edit, text)
        assert key in text and f"--set {edit}" in text and "Traceback" not in text, (edit, text)
        assert elapsed < 5.0, (edit, elapsed)
    assert not (tmp_path / "o").exists()


def test_a_complete_graph_of_ten_thousand_agents_is_refused_by_its_link_count(tmp_path: Path):
    res = run(str(ROOT / "scenarios/di-100.toml"), "--out", str(tmp_path), "--set", "plant.n_agents=10000",
              "--set", "network.graph=complete")
    assert res.returncode == 2 and "network.graph" in res.stderr and "49995000 links" in res.stderr


@pytest.mark.slow
def test_memory_does_not_grow_with_the_duration(tmp_path: Path):
    """A 30-minute double-integrator run of 4 agents on the swarm (a trace row every 50 ms step, 36 000 rows):
    the launcher and recorder stay under 300 MB resident, and within 20 MB of a 3-minute run of the same
    scenario (holding every sample, about 1 kB each, would add 35 MB)."""
    peak = {}
    for hours in (0.05, 0.5):
        code = (
            "import sys\n"
            "from voltswarm.commands.cli import main\n"
            f"rc = main(['run', {str(ROOT / 'scenarios/di-ring.toml')!r}, '--out', {str(tmp_path / str(hours))!r}, '-q',"
            f" '--set', 'scenario.duration_s={hours * 3600}', '--set', 'controller.control_period_s=0.05',"
            " '--set', 'controller.comm_period_s=0.05', '--set', 'scenario.trace_period_s=0.05',"
            " '--set', 'expect=[]'])\n"
            # VmHWM: this process's peak resident set (ru_maxrss would carry over the forking parent's)
            "print(next(ln.split()[1] for ln in open('/proc/self/status') if ln.startswith('VmHWM')))\n"
            "sys.exit(rc)\n"
        )
        res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
        assert res.returncode == 0, res.stdout + res.stderr
        peak[hours] = int(res.stdout.split()[-1]) / 1024  # kB → MiB
        rows = sum(1 for _ in (tmp_path / str(hours) / "trace.csv").open())
        assert rows == round(hours * 3600 / 0.05) + 2
    assert peak[0.5] < 300, peak
    assert peak[0.5] - peak[0.05] < 20, peak


def test_input_messages_read_as_a_person_would(tmp_path: Path):
    """A --set value is blamed on the --set, a directory is called a directory, validate --help has no %%."""
    res = run(str(ROOT / "scenarios/paper-s2.toml"), "--out", str(tmp_path), "--set", "controller.law=magic")
    assert res.returncode == 2 and "--set controller.law=magic (controller.law): no law 'magic'" in res.stderr
    res = run(str(ROOT / "scenarios"), "--out", str(tmp_path))
    assert res.returncode == 2 and "is a directory" in res.stderr and "paper-s2.toml" in res.stderr
    res = cli("validate", "--help")
    assert "0.1 % / 0.1 degrees" in res.stdout and "%%" not in res.stdout


@pytest.mark.slow
def test_the_help_example_works(tmp_path: Path):
    from voltswarm.commands.run import EXAMPLE

    res = run(str(ROOT / "scenarios/paper-s2.toml"), "--out", str(tmp_path), *EXAMPLE.split())
    assert res.returncode == 0, res.stdout + res.stderr


def test_expectation_lines_are_sentences_with_units(tmp_path: Path):
    res = run(str(ROOT / "scenarios/paper-s4.toml"), "--out", str(tmp_path), "--set", "scenario.duration_s=3.0",
              "--engine", "inprocess")
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("  [")]
    assert lines and all("limit" in ln or "consensus" in ln or "diverge" in ln for ln in lines), res.stdout
    text = "\n".join(lines)
    for raw in ("(limit [", "False (limit False)", "{'in_consensus'", "0000000"):
        assert raw not in text, text
    assert "%" in text and "agent 3 is out of the consensus" in text


def test_a_users_own_case_file_next_to_the_scenario(tmp_path: Path):
    """A scenario names its case by a path relative to itself; the user's case is validated and run."""
    from voltswarm.plant.case import load_case, save_case

    case = load_case("pogaku-4dg")
    save_case(case, tmp_path / "mygrid.toml")
    scen = tmp_path / "s.toml"
    scen.write_text(
        '[scenario]\nname = "mine"\nduration_s = 3.0\n'
        '[plant]\nmodel = "grid"\ncase = "mygrid.toml"\n'
        '[[grid_events]]\nkind = "load_step"\nt_s = 0.3\nbus = "Bus 2"\ns_mva = 0.02\npf = 0.9\n'
        '[controller]\nactivation_s = 0.35\n'
        '[controller.leader]\nv_ref_pu = 0.95\n'
        + "".join(f'[[agents]]\nid = "{k}"\niidg = "DG{k}"\nleader = {"true" if k == 1 else "false"}\n' for k in range(1, 5))
        + '[network]\ngraph = "line"\n'
        '[[expect]]\nname = "runs to the end without diverging"\nkind = "diverged"\nexpected = false\n'
    )
    res = run(str(scen), "--out", str(tmp_path / "o"), "-q", "--engine", "inprocess")
    assert res.returncode == 0, res.stdout + res.stderr
    summary = json.loads((tmp_path / "o/summary.json").read_text())
    assert summary["sim_s"] == pytest.approx(3.0) and summary["metrics"]["v_pilot_final_pu"] > 0.8
    bad = scen.read_text().replace('iidg = "DG3"', 'iidg = "DG7"')
    scen.write_text(bad)
    res = run(str(scen), "--out", str(tmp_path / "o"), "-q")
    assert res.returncode == 2 and "agents[2].iidg" in res.stderr and "DG7" in res.stderr
