"""The `voltswarm` command line: one argparse parser with a subcommand per job.

Exit status everywhere: 0 success, 1 a check or expectation failed, 2 bad input (the message names the
file, key and what to do), 3 the job could not complete.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import shlex
import signal
import sys
import traceback
from pathlib import Path

from voltswarm import __version__, provenance
from voltswarm.errors import VoltswarmError
from voltswarm.runtime.timeouts import STARTUP_S

EXIT_OK, EXIT_FAILED, EXIT_INPUT, EXIT_CRASH = 0, 1, 2, 3


def _validate(args: argparse.Namespace) -> int:
    from voltswarm.plant.case import load_case
    from voltswarm.plant.validate import validate

    case = load_case(args.case)
    report = validate(case, settle_s=args.settle)
    if args.json:
        print(json.dumps(report.to_json(), indent=2))
    else:
        print(provenance.stamp(args.command_line))
        print(report.table())
    return EXIT_OK if report.passed else EXIT_FAILED


def _cases(args: argparse.Namespace) -> int:
    from voltswarm.plant.case import CASES_DIR, builtin_cases, load_case

    names = builtin_cases()
    width = max(map(len, names))
    for name in names:
        case = load_case(name)
        print(f"{name:<{width}} {len(case.buses):>3} buses {len(case.iidgs):>3} IIDGs  {CASES_DIR / (name + '.toml')}")
        if args.verbose:
            print(f"  {case.description}")
            for note in case.notes:
                print(f"  - {note}")
    return EXIT_OK


def _laws(args: argparse.Namespace) -> int:
    from voltswarm import lawplugins
    from voltswarm.errors import InputError
    from voltswarm.schema import REQUIRED, declaration_problems, reference_markdown

    try:
        found = [lawplugins.find(n, os.getcwd()) for n in (args.law or lawplugins.names())]  # module:Class from here
    except lawplugins.PluginError as exc:
        raise InputError("laws", str(exc)) from None
    for f in found:
        if bad := declaration_problems(f.cls.PARAMS):
            raise InputError("laws", f"law {f.name!r}: PARAMS: {'; '.join(bad)}")
        if args.markdown:  # the reference table the docs have for the built-in laws
            print(reference_markdown(f"[controller.params] of law = \"{f.name}\"", f.cls.PARAMS))
            continue
        doc = (f.cls.__doc__ or "").strip().splitlines()
        print(f"{f.name}: {doc[0] if doc else f.cls.__qualname__}")
        print(f"  from {f.origin}")
        for p in f.cls.PARAMS:
            default = "required" if p.default is REQUIRED else f"default {p.default!r}"
            unit = f" {p.unit}" if p.unit else ""
            rng = f", {p.range_text()}" if p.range_text() else ""
            print(f"  params.{p.name} ({p.kind.__name__ if isinstance(p.kind, type) else p.kind}{unit}{rng}, "
                  f"{default}): {p.doc}")
        if not f.cls.PARAMS:
            print("  (no parameters)")
    return EXIT_OK


def _scenarios(args: argparse.Namespace) -> int:
    from voltswarm import scenarios
    from voltswarm.errors import InputError

    if args.action == "show":
        path = scenarios.path_of(args.name or "")
        if path is None:
            hint = f" (did you mean {hit!r}?)" if args.name and (hit := scenarios.closest(args.name)) else ""
            raise InputError("scenarios show", f"no shipped scenario {args.name!r}{hint}; `voltswarm scenarios` lists "
                             "them")
        sys.stdout.write(path.read_text(encoding="utf-8"))
        return EXIT_OK
    names = scenarios.names()
    width = max(map(len, names))
    for name in names:
        print(f"{name:<{width}}  {scenarios.description(name)}")
    return EXIT_OK


def _certs(args: argparse.Namespace) -> int:
    from voltswarm.errors import InputError
    from voltswarm.runtime import security, wire

    if args.scenario is not None:
        from voltswarm.scenario.plan import load_plan

        ids = list(load_plan(args.scenario, []).ids)
    else:
        ids = [a.strip() for a in args.agents.split(",")]
        bad = [a for a in ids if not wire.NAME.match(a)]
        if bad or len(set(ids)) != len(ids):
            raise InputError("--agents", f"{args.agents!r}: give the agents' ids, distinct, comma-separated (e.g. "
                             "1,2,3,4), each 1–64 letters, digits, '_', '.' or '-'")
    if not 1 <= args.days <= 3650:
        raise InputError("--days", "must be 1 to 3650")
    names = security.component_names(ids) + ([security.ROUTER] if args.router else [])
    security.make_certs(args.dir, names, days=args.days)
    print(f"{args.dir}: a run CA (ca.pem; its key ca.key) and a certificate and key for {', '.join(names)}, valid "
          f"{args.days} days; keys are readable by their owner only. Give each host ca.pem, every <name>.pem and "
          "the keys of the components it runs; keep ca.key elsewhere (docs/concepts/security.md)")
    return EXIT_OK


BENCHES = {
    "plant": ("voltswarm.bench.plant", "real-time factor of the plant alone vs scipy solve_ivp"),
    "bus": ("voltswarm.bench.bus", "round trip through the bus vs raw zenoh-python"),
    "swarm": ("voltswarm.bench.swarm", "lockstep swarm speed vs the in-process engine and a bare exchange"),
    "realtime": ("voltswarm.bench.realtime", "real-time deadline misses and latencies vs a bare exchange"),
    "scale": ("voltswarm.bench.scale", "in-process speed against N on the agent model vs the per-agent path"),
    "viz": ("voltswarm.bench.viz", "CPU of the real-time swarm with the dashboard streaming vs without"),
    "holds": ("voltswarm.bench.holds", "whole scenarios in real time, run after run, with and without other load, each "
              "beside its bare exchange"),
    "stress": ("voltswarm.bench.stress", "lockstep whole scenarios beside CPU hogs, the recorder and an agent paused "
               "mid-run: each must give the in-process trace"),
    "threads": ("voltswarm.bench.threads", "a lockstep step's CPU by process and thread (Python, Zenoh) vs a bare "
                "exchange"),
}


def _bench(args: argparse.Namespace) -> int:
    if not getattr(args, "json", False):  # the stamp a table pasted into docs/results/ carries
        print(provenance.stamp(args.command_line), flush=True)
    code: int = importlib.import_module(BENCHES[args.what][0]).main(args=args)
    return code


TOOLS = {
    "demo": ("voltswarm.commands.demo", "the main job: a live story on the swarm in real time, with the dashboard"),
    "view": ("voltswarm.commands.view", "reopen a run's saved dashboard (RUN_DIR/recording.rrd)"),
    "report": ("voltswarm.viz.report", "a run's figures (PNG, like the paper's) and a Markdown summary"),
    "margin": ("voltswarm.analysis.margin", "the largest link delay a scenario's controller still holds, by search"),
    "compare": ("voltswarm.analysis.compare", "every scenario under every law or variant and seed: one table, two figures"),
    "loop": ("voltswarm.analysis.loop", "the leader's loop linearized: phase and delay margins of its PI, by "
             "identification"),
    "router": ("voltswarm.components.router", "a Zenoh router for a swarm whose hosts cannot all reach each other"),
    "soak": ("voltswarm.commands.soak", "hours on the swarm in real time with random kills, restarts and link churn, judged "
             "window by window, with every process's memory and CPU"),
}
COMPONENTS = {
    "plant": ("voltswarm.plant.server", "the plant server of a swarm run (the grid model and the lockstep clock)"),
    "agent": ("voltswarm.agents.node", "one agent of a swarm run (one IIDG's controller)"),
    "topology": ("voltswarm.topology.controller", "the topology controller of a swarm run (the emulated network)"),
}


def _bus_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--run-id", required=True, help="the run to join (1–64 letters, digits, '_', '.', '-')")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="a peer of the run to connect to first, e.g. tcp/127.0.0.1:7447 (repeatable)")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="where to listen for peers (default tcp/127.0.0.1:0: loopback, a free port; repeatable)")
    p.add_argument("--client", action="store_true", help="join through the router given by --connect (`voltswarm "
                   "router`) as a Zenoh client: for a host the other peers cannot reach; it listens nowhere")
    p.add_argument("--timeout", type=float, default=STARTUP_S, metavar="S",
                   help=f"how long to wait for the coordinator and the peers at start (default {STARTUP_S:g} s)")
    p.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep",
                   help="the run's clock, which sets how long a silent peer is kept: lockstep (default) 30 s, "
                   "realtime 1 s; it must be the run's (voltswarm run passes it)")
    p.add_argument("--standby", action="store_true",
                   help="load, then wait for a line on standard input before joining the run (what the launcher "
                   "does for a process it restarts: it starts the new one at the kill and sends the line at the "
                   "restart, so the restart does not wait for the interpreter and the imports)")
    p.add_argument("--rt-priority", type=int, default=None, metavar="N",
                   help="run this process under Linux's real-time scheduling (SCHED_FIFO) at priority N (default: "
                   "normal priority; `voltswarm run` gives the plant server 21, the others 20; docs/concepts/swarm.md)")
    from voltswarm.runtime.security import secure_arguments

    secure_arguments(p, "the run's certificate directory: ca.pem, every component's <name>.pem and this "
                            "component's <name>.key (`voltswarm certs`)")


def _component(sub: argparse._SubParsersAction[argparse.ArgumentParser], name: str) -> None:
    module, text = COMPONENTS[name]
    cp = sub.add_parser(name, help=text, description=f"Start {text}: it fetches its configuration from the run's "
                        "coordinator (`voltswarm run --engine swarm`, or `voltswarm record`) and runs until the run "
                        f"ends. The process is {module}.")
    if name == "agent":
        cp.add_argument("--id", required=True, dest="agent", help="the agent's id in the scenario")
    _bus_arguments(cp)
    cp.set_defaults(func=lambda a, m=module: importlib.import_module(m).main(a))


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The whole command line; `only` a component's name: that command alone (what the launcher starts, and
    restarts while the swarm runs, loads faster without every other command's modules)."""
    parser = argparse.ArgumentParser(
        prog="voltswarm",
        description="Runtime and testbed for distributed secondary voltage control of inverter-based microgrids.",
        epilog="Exit status: 0 ok, 1 a check failed, 2 bad input, 3 could not complete.",
    )
    parser.add_argument("--version", action="version", version=f"voltswarm {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    if only in COMPONENTS:
        _component(sub, only)
        return parser

    for name, (module, text) in TOOLS.items():  # commands whose module has build_parser, main and a docstring
        mod = importlib.import_module(module)
        p = sub.add_parser(name, help=text, description=mod.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
        mod.build_parser(p)
        p.set_defaults(func=mod.main)

    p = sub.add_parser("validate", help="run a case to steady state and compare every bus with pandapower",
                       description="Run the plant of CASE to its steady state and compare every bus voltage "
                       "(magnitude and angle) with pandapower's Newton-Raphson power flow of the same network "
                       "with the IIDGs' injections. Exit 1 beyond 0.1 % / 0.1 degrees.")
    p.add_argument("case", metavar="CASE", help="built-in case (`voltswarm cases` lists them) or a case .toml file")
    p.add_argument("--json", action="store_true", help="print max_vm_error_pct, max_va_error_deg and per-bus rows")
    p.add_argument("--settle", type=float, default=1.0, metavar="S",
                   help="seconds to run the plant after its start before comparing (default 1)")
    p.set_defaults(func=_validate)

    from voltswarm.commands import run as runcmd
    p = sub.add_parser("run", help="run a scenario: exit 0 if every expectation held, 1 if one failed",
                       description="Run a scenario and write DIR/summary.json and DIR/trace.csv. Exit 0 when the "
                       "run completed and every expectation held, 1 when one failed, 2 on bad input, 3 when the run "
                       "could not complete.")
    runcmd.add_arguments(p)
    p.set_defaults(func=runcmd.main)

    p = sub.add_parser("record", help="coordinate and record a swarm run whose processes you start yourself",
                       description="The coordinator and recorder of a swarm run, without its processes: it serves "
                       "their configurations, waits until the plant server, the topology controller and every agent "
                       "(`voltswarm plant|topology|agent --run-id ID --connect ENDPOINT`, in other shells or on other "
                       "hosts) have connected, runs the scenario in lockstep and writes DIR/summary.json and "
                       "DIR/trace.csv. Exit status as for run.")
    runcmd.add_record_arguments(p)
    p.set_defaults(func=runcmd.record_main)

    for name in COMPONENTS:
        _component(sub, name)

    p = sub.add_parser("certs", help="make a run CA and a certificate per component for --secure runs",
                       description="Make a certificate authority and one certificate and private key per component "
                       "(coordinator, plant, topology, agent-<id>) in DIR, for `voltswarm run --secure --certs DIR` and "
                       "the component commands' --secure --certs DIR. Keys are written readable by their owner only.")
    p.add_argument("dir", type=Path, metavar="DIR", help="a new or empty directory")
    who = p.add_mutually_exclusive_group(required=True)
    who.add_argument("--agents", metavar="ID,...", help="the run's agent ids, e.g. 1,2,3,4")
    who.add_argument("--scenario", metavar="SCENARIO.toml", help="take the agent ids from this scenario")
    p.add_argument("--days", type=int, default=30, metavar="N", help="validity of the certificates (default 30 days)")
    p.add_argument("--router", action="store_true", help="also a certificate for a router (`voltswarm router`)")
    p.set_defaults(func=_certs)

    p = sub.add_parser("cases", help="list the built-in cases", description="List the built-in cases.")
    p.add_argument("-v", "--verbose", action="store_true", help="also print each case's description and notes")
    p.set_defaults(func=_cases)

    p = sub.add_parser("scenarios", help="list the shipped scenarios, or print one to copy and edit",
                       description="List the scenarios shipped with voltswarm, with the first sentence of each one's "
                       "description; every command that takes a scenario takes one of these names as well as a "
                       ".toml file. `voltswarm scenarios show paper-s2 > my.toml` gives you a copy to edit.")
    p.add_argument("action", nargs="?", choices=["show"], help="show NAME: print that scenario's file")
    p.add_argument("name", nargs="?", metavar="NAME", help="the scenario to show")
    p.set_defaults(func=_scenarios)

    p = sub.add_parser("laws", help="list the control laws found (built-in and plugins) with their parameters",
                       description="List every law a scenario can name as controller.law: the built-in ones and "
                       "those installed packages register (entry-point group voltswarm.laws), where each comes from, "
                       "and its parameters (the keys of [controller.params]). A law given as package.module:Class "
                       "is listed when named: `voltswarm laws mypkg.laws:MyLaw` (docs/concepts/your-own-law.md).")
    p.add_argument("law", nargs="*", metavar="LAW", help="only these (a name or package.module:Class)")
    p.add_argument("--markdown", action="store_true", help="print each law's parameters as the Markdown reference "
                   "table of docs/reference/scenario.md (for your law's own docs)")
    p.set_defaults(func=_laws)

    p = sub.add_parser("bench", help="benchmarks measured against a baseline in the same call",
                       description="Benchmarks: each prints our figure next to a baseline run side by side.")
    bsub = p.add_subparsers(dest="what", metavar="WHAT", required=True)
    for name, (module, what) in BENCHES.items():
        mod = importlib.import_module(module)
        mod.build_parser(bsub.add_parser(name, help=what, description=mod.__doc__,
                                         formatter_class=argparse.RawDescriptionHelpFormatter))
    p.set_defaults(func=_bench)
    return parser


def _shipped_names(args: argparse.Namespace) -> None:
    """A scenario argument that names a shipped scenario (and is no file here) becomes that scenario's file, for
    every command alike (`voltswarm scenarios`)."""
    from voltswarm import scenarios

    def one(v: object) -> object:
        if isinstance(v, str | Path) and not Path(v).exists() and (p := scenarios.path_of(str(v))) is not None:
            return p if isinstance(v, Path) else str(p)
        return v

    if hasattr(args, "scenario"):
        args.scenario = one(args.scenario)
    if isinstance(getattr(args, "scenarios", None), list):
        args.scenarios = [one(v) for v in args.scenarios]


def _term_as_interrupt(_sig: int, _frame: object) -> None:
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    try:
        argv = sys.argv[1:] if argv is None else argv
        args = build_parser(argv[0] if argv else None).parse_args(argv)
        args.command_line = shlex.join(["voltswarm", *argv])  # as typed: the stamp of a measurement names it
        _shipped_names(args)
        if args.command in TOOLS:  # SIGTERM stops a tool as Ctrl-C does (run and the components handle it themselves)
            signal.signal(signal.SIGTERM, _term_as_interrupt)
        code: int = args.func(args)
        for sig in (signal.SIGINT, signal.SIGTERM):  # done: a signal while the interpreter shuts down (it restores the
            signal.signal(sig, signal.SIG_IGN)  # default action for Python handlers) would end it as killed
        return code
    except VoltswarmError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return exc.exit_code
    except BrokenPipeError:  # the reader went away (`voltswarm scenarios | head`): nothing more to say
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_OK
    except KeyboardInterrupt:
        run = (argv or [])[:1] == ["run"]
        print("interrupted before the run started; nothing was written" if run else "interrupted", file=sys.stderr)
        return 130
    except Exception:  # a bug: show exactly where, then exit like a run that could not complete
        traceback.print_exc()
        print("error: an internal error stopped voltswarm (the traceback above shows where); please report it",
              file=sys.stderr)
        return EXIT_CRASH


if __name__ == "__main__":
    sys.exit(main())
