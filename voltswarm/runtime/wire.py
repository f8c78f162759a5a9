"""The swarm's wire: every message on the bus, as one versioned msgpack schema, and the run's key expressions.

A message is a msgpack array `[VERSION, TYPE, field, ...]`, the fields in the order its class declares
them; `SCHEMA` gives every class its TYPE and the kind of each field. Messages are named tuples: they
cost the least to build, and the per-step path of a swarm builds a dozen every millisecond.
`encode(msg)` packs one; `decode(raw, expected, sender=...)` unpacks and validates one and returns
`(message, None)` or `(None, reason)`: malformed bytes, another schema version, a type the key does not
carry, a sender that is not who the key says, a value that is not finite or outside its physical range.
It never raises: a receiver counts the reason and drops the message. Checks that need
the receiver's state (a stale, future or duplicate step) are the receiver's, with the reasons below.

Keys live under one namespace per run, `voltswarm/<run-id>/...` (`Keys`), so two runs on one host never
see each other's traffic. A component reads what is addressed to it, `to/<component>/...`; the key
names the sender where there is one, and the message must agree. Who publishes what on which key is `ROUTES`,
how a component joins a run `JOIN`, what each rejection reason means `REASON_TEXT`: docs/reference/wire.md is generated
from them and from `SCHEMA` (`python -m voltswarm.commands.docgen`), the protocol a component written in any
language speaks.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple, TypeVar

import msgpack

from voltswarm.runtime.latency import HIGH_US

VERSION = 6

# rejection reasons (stable strings: they are the keys of summary.json comm.rejected_by)
MALFORMED = "malformed"
WRONG_VERSION = "version"
WRONG_TYPE = "type"
WRONG_SENDER = "sender"
NOT_FINITE = "not finite"
OUT_OF_RANGE = "out of range"
STALE = "stale"
FUTURE = "future"
DUPLICATE = "duplicate"
UNKNOWN_SENDER = "unknown sender"
UNPLANNED = "unplanned"  # a control message that asks for what the run plan does not have (a fault, a stop, link states)
ROLE = "role"  # a message its sender's role does not send: a remote put on a session-local signal's key
REASONS = (MALFORMED, WRONG_VERSION, WRONG_TYPE, WRONG_SENDER, NOT_FINITE, OUT_OF_RANGE, STALE, FUTURE, DUPLICATE,
           UNKNOWN_SENDER, UNPLANNED, ROLE)
REASON_TEXT = {
    MALFORMED: "not msgpack, not an array, the wrong number or type of fields, a name that is not a safe id",
    WRONG_VERSION: "another schema version",
    WRONG_TYPE: "a message type this key does not carry",
    WRONG_SENDER: "the message names someone other than its key does",
    NOT_FINITE: "NaN or ±inf where a value must be finite",
    OUT_OF_RANGE: "outside its physical range (a V_n outside the agent's limits, a step not on the trace grid, ...)",
    STALE: "for a step before the one the receiver is at (the link's delay taken into account)",
    FUTURE: "for a step after the one the receiver is at",
    DUPLICATE: "a second message for the same step, or a second final report",
    UNKNOWN_SENDER: "a key suffix that names no component of this run",
    UNPLANNED: "a control message asking for what the run plan does not have (a fault, a stop before the end, link "
               "states other than the plan's)",
    ROLE: "a message its sender cannot send: a put from another process on a component's own signals",
}

NAME = re.compile(r"[A-Za-z0-9_.-]{1,64}\Z")  # agent ids and run ids (used with .match): safe as key-expression chunks
MAX_STEP = 2**31 - 1

# field kinds: (python type, low, high, finite required)
STEP = ("step", 0, MAX_STEP)
STEPS = ("steps", 0, MAX_STEP)  # a list of steps
ID = ("id",)
TEXT = ("text",)
FLAG = ("flag",)
COUNT = ("count",)
NS = ("ns",)  # a wall-clock time in integer nanoseconds since the Unix epoch (time.time_ns())


def real(lo: float, hi: float, finite: bool = True, unit: str = "") -> tuple[Any, ...]:
    """A float field in [lo, hi] (finite unless finite=False), in `unit` (docs/reference/wire.md)."""
    return ("real", lo, hi, finite, unit)


def reals(lo: float, hi: float, finite: bool = True, unit: str = "") -> tuple[Any, ...]:
    """A list of floats, each in [lo, hi] (finite unless finite=False), in `unit`."""
    return ("reals", lo, hi, finite, unit)


def flags() -> tuple[Any, ...]:
    return ("flags",)


ANY = ("any",)  # a plain msgpack value, checked by the receiver (configs, link tables)

VOLT = real(0.0, 1e7, unit="V")  # line to line RMS
PU = real(0.0, 10.0, unit="pu")
Q_VARS, VOLTS, PUS = reals(-1e12, 1e12, unit="var"), reals(0.0, 1e7, unit="V"), reals(0.0, 10.0, unit="pu")
LATENCIES = reals(0.0, HIGH_US, unit="µs")
# x1 (pu), x2 (pu/s); an agent whose |x| passes 1e6 has diverged and stops the run
STATE1, STATE2 = real(-1e12, 1e12, unit="pu"), real(-1e12, 1e12, unit="pu/s")
def _loose(unit: str) -> tuple[Any, ...]:  # a diverged agent's last report may hold inf or nan
    return reals(-math.inf, math.inf, finite=False, unit=unit)


class Tick(NamedTuple):
    """The plant's clock for a plant without measurements (double integrator): do step k (sent at t_ns)."""

    k: int
    t_ns: int = 0


class Meas(NamedTuple):
    """The agents' local measurements at the start of step k, one entry per agent in the run's order: their
    IIDGs' filtered Q (var), terminal voltages (V) and held V_n (V); and the pilot-bus voltage (pu), which
    only the leaders use. One message for all (one publication per step instead of one per agent). t_ns:
    when it was sent (wall clock, ns), for the receivers' latency figures."""

    k: int
    q_var: list[float]
    v_term_v: list[float]
    vn_v: list[float]
    v_pilot_pu: float
    t_ns: int = 0


class Stop(NamedTuple):
    """The run ends at step k (steps 0..k−1 were done): reason end, diverged or interrupted."""

    k: int
    reason: str


STOP_REASONS = ("end", "diverged", "interrupted")


def stop_fits(m: Stop, n_steps: int) -> bool:
    """Whether a Stop can be the plant's in a run of n_steps: `end` only at the plan's end, the others (the run
    cut short) at or before it. Whether a short stop really happened is for who can see it (the recorder)."""
    return m.reason in STOP_REASONS and m.k <= n_steps and (m.reason != "end" or m.k == n_steps)


class SetPoint(NamedTuple):
    """An agent's answer to step k: its V_n (V; 0 on the double integrator) and whether its new state diverged
    (sent at t_ns)."""

    agent: str
    k: int
    vn_v: float
    diverged: bool
    t_ns: int = 0


class State(NamedTuple):
    """An agent's reference-model state x(k) = [x1 pu, x2 pu/s], sent to one neighbour at t_ns."""

    agent: str
    k: int
    x1: float
    x2: float
    t_ns: int = 0


class AgentTelemetry(NamedTuple):
    """What an agent reports for a batch of trace rows at the steps ks (increasing): x1 (pu), x2 (pu/s), ρ,
    u (pu/s²), its V_n (V) and the x1_ref it used (pu), one entry per row; final: the last row is its last
    report. Rows go in batches of about 0.1 s of simulated time, so that the recorder's traffic costs the
    lockstep little. With every batch, [median, largest] latency of the measurements (plant → this agent) and
    of the neighbours' states it received since the previous batch (µs, as timed into its `ProcessReport`
    histograms; empty if none came)."""

    agent: str
    ks: list[int]
    x1: list[float]
    x2: list[float]
    rho: list[float]
    u: list[float]
    vn_v: list[float]
    x1_ref: list[float]
    final: bool
    meas_latency_us: list[float]
    state_latency_us: list[float]


class AgentReport(NamedTuple):
    """An agent's link-layer counters at the end, and its rejections {reason: count}."""

    agent: str
    sent: int
    delivered: int
    dropped_loss: int
    dropped_down: int
    late: int
    rejected: dict[str, int]


class PlantTelemetry(NamedTuple):
    """The plant at the start of the steps ks (a batch of trace rows, like `AgentTelemetry`): every IIDG's
    filtered Q (var), terminal voltage magnitude (V, line to line RMS) and in-service flag, row after row
    (len(ks) × IIDGs entries), and the pilot voltage (pu) of each row; empty lists without a grid. With every
    batch, what the plant server saw of the control steps k_from ≤ k < k_to since the previous batch:
    `misses`, the agent-steps whose set point was not in by the deadline (at most (k_to − k_from) × agents),
    and `sp_latency_us`, [median, largest] of the latencies agent → plant of the set points it timed in them
    (µs; empty if none was). final: the last row is its last report, and rejected holds its rejections
    {reason: count}. q0_var: every IIDG's filtered Q at step 0 (var; empty without a grid), in every batch, so that
    the recorder can turn the rows into trace columns even if the batch of row 0 was lost."""

    ks: list[int]
    q_var: list[float]
    v_term_v: list[float]
    v_pilot_pu: list[float]
    alive: list[bool]
    k_from: int
    k_to: int
    misses: int
    sp_latency_us: list[float]
    final: bool
    rejected: dict[str, int]
    q0_var: list[float]


class ProcessReport(NamedTuple):
    """What a component (plant, topology, agent-<id>) measured of itself, at its end: the CPU time of its
    process (s), the wall time since its start (s) and its peak resident memory (MiB); the latencies of the
    messages it received, per topic (meas, sp, state), as `voltswarm.runtime.latency` histograms; `misses`
    {agent: count}: the plant server's deadline misses (set points that were not in at the deadline), an
    agent's skipped measurements (steps it fell behind on) under its own id; `late` {agent: count}: set
    points that came after their step was over; `absent` {agent: count}: the plant server's steps in which an
    agent's process was dead or paused by a scripted fault (its set point not awaited)."""

    component: str
    cpu_s: float
    wall_s: float
    rss_mib: float
    latency: dict[str, list[int]]
    misses: dict[str, int]
    late: dict[str, int]
    absent: dict[str, int]


class TopologyReport(NamedTuple):
    """The topology controller's rejections {reason: count}, at the end."""

    rejected: dict[str, int]


class LinkChanges(NamedTuple):
    """Link states: every change [step, directed link, up] with step < horizon; `horizon` also says no
    other change happens before it. Directed links are numbered as in `topology.links.LinkIndex`."""

    horizon: int
    changes: list[list[int]]


class LinkPlan(NamedTuple):
    """The link layer's configuration for one agent: the run's link index and channel plan (topology core)."""

    plan: dict[str, Any]


class LinkSync(NamedTuple):
    """Link states for a link layer that starts late (a restarted agent, or any agent after the topology
    controller restarted): at step k the directed links in `down` are down and all others up; the changes
    [step, directed link, up] with k < step < horizon follow, and nothing else changes before the horizon.
    It replaces whatever the link layer held for steps ≥ k."""

    k: int
    down: list[int]
    horizon: int
    changes: list[list[int]]


class FaultRequest(NamedTuple):
    """The plant server to the launcher: do a scripted fault's operation (`voltswarm.scenario.faults`: kill,
    restart, pause or resume) on the target process at the start of step k."""

    k: int
    target: str
    op: str


class FaultDone(NamedTuple):
    """The launcher's answer to a `FaultRequest`: done (error empty) or why not."""

    k: int
    target: str
    op: str
    error: str


class Clock(NamedTuple):
    """The plant's progress: step k has started."""

    k: int


class Hello(NamedTuple):
    """The plant server, before it announces itself: whoever hears this on `meas` answers `Ready`."""


class Ready(NamedTuple):
    """An agent's answer to `Hello`: it hears the plant server (and the plant hears it)."""

    agent: str


class Go(NamedTuple):
    """The coordinator: every component is up; start at step 0."""


class Halt(NamedTuple):
    """The coordinator: stop at the next step boundary (why: interrupted, or a component failed)."""

    reason: str


class Bye(NamedTuple):
    """The coordinator: everything is recorded; components that wait to leave may go."""


class Config(NamedTuple):
    """A component's configuration, served by the coordinator (plain msgpack data)."""

    component: str
    data: dict[str, Any]


Message = (Tick | Meas | Stop | SetPoint | State | AgentTelemetry | AgentReport | PlantTelemetry | ProcessReport
           | TopologyReport
           | LinkChanges | LinkPlan | LinkSync | FaultRequest | FaultDone | Clock | Hello | Ready | Go | Halt | Bye | Config)

SCHEMA: dict[type[Any], tuple[str, tuple[tuple[Any, ...], ...]]] = {
    # class: (its name on the wire, its field kinds in order)
    Tick: ("tick", (STEP, NS)),
    Meas: ("meas", (STEP, Q_VARS, VOLTS, VOLTS, PU, NS)),
    Stop: ("stop", (STEP, TEXT)),
    SetPoint: ("sp", (ID, STEP, VOLT, FLAG, NS)),
    State: ("st", (ID, STEP, STATE1, STATE2, NS)),
    AgentTelemetry: ("at", (ID, STEPS, _loose("pu"), _loose("pu/s"), _loose(""), _loose("pu/s²"), VOLTS,
                            reals(-1e12, 1e12, unit="pu"), FLAG, LATENCIES, LATENCIES)),
    AgentReport: ("ar", (ID, COUNT, COUNT, COUNT, COUNT, COUNT, ANY)),
    PlantTelemetry: ("pt", (STEPS, Q_VARS, VOLTS, PUS, flags(), STEP, STEP, COUNT, LATENCIES, FLAG, ANY, Q_VARS)),
    ProcessReport: ("pr", (TEXT, real(0.0, 1e9, unit="s"), real(0.0, 1e9, unit="s"), real(0.0, 1e9, unit="MiB"), ANY,
                           ANY, ANY, ANY)),
    TopologyReport: ("tr", (ANY,)),
    LinkChanges: ("lk", (STEP, ANY)),
    LinkPlan: ("lp", (ANY,)),
    LinkSync: ("ls", (STEP, ANY, STEP, ANY)),
    FaultRequest: ("fq", (STEP, TEXT, TEXT)),
    FaultDone: ("fd", (STEP, TEXT, TEXT, TEXT)),
    Clock: ("clk", (STEP,)),
    Hello: ("hello", ()),
    Ready: ("ready", (ID,)),
    Go: ("go", ()),
    Halt: ("halt", (TEXT,)),
    Bye: ("bye", ()),
    Config: ("cfg", (TEXT, ANY)),
}
MESSAGES: dict[str, type[Any]] = {name: cls for cls, (name, _) in SCHEMA.items()}
_TYPE_OF: dict[type[Any], str] = {cls: name for cls, (name, _) in SCHEMA.items()}
M = TypeVar("M", bound=Message)


_PACK = msgpack.Packer(use_bin_type=True)  # one packer (packb makes a new one every call); the GIL serializes it
def encode(msg: Message) -> bytes:
    """The message as bytes on the wire."""
    out: bytes = _PACK.pack((VERSION, _TYPE_OF[type(msg)], *msg))
    return out


# -- validation: every field kind becomes a check that returns the value or raises _Bad(reason) -----------


class _Bad(Exception):
    def __init__(self, reason: str) -> None:
        self.reason = reason


def _check_step(lo: int, hi: int) -> Callable[[Any], Any]:
    def check(v: Any) -> Any:
        if type(v) is int and lo <= v <= hi:
            return v
        raise _Bad(OUT_OF_RANGE if type(v) is int else MALFORMED)

    return check


def _check_real(lo: float, hi: float, finite: bool) -> Callable[[Any], Any]:
    def check(v: Any) -> Any:
        if type(v) is not float:
            if type(v) is not int:
                raise _Bad(MALFORMED)
            v = float(v)
        if lo <= v <= hi:
            return v
        if not math.isfinite(v):
            if finite:
                raise _Bad(NOT_FINITE)
            return v
        raise _Bad(OUT_OF_RANGE)

    return check


def _check_steps(lo: int, hi: int) -> Callable[[Any], Any]:
    one = _check_step(lo, hi)

    def check(v: Any) -> Any:
        if type(v) is not list:
            raise _Bad(MALFORMED)
        for x in v:
            one(x)
        return v

    return check


def _check_reals(lo: float, hi: float, finite: bool) -> Callable[[Any], Any]:
    one = _check_real(lo, hi, finite)

    def check(v: Any) -> Any:
        if type(v) is not list:
            raise _Bad(MALFORMED)
        for x in v:
            if type(x) is not float or not lo <= x <= hi:
                return [one(x) for x in v]  # the slow path: converts ints, or says what is wrong
        return v

    return check


def _check_is(test: Callable[[Any], bool]) -> Callable[[Any], Any]:
    def check(v: Any) -> Any:
        if test(v):
            return v
        raise _Bad(MALFORMED)

    return check


def _checker(kind: tuple[Any, ...]) -> Callable[[Any], Any]:
    name = kind[0]
    if name == "step":
        return _check_step(kind[1], kind[2])
    if name == "real":
        return _check_real(kind[1], kind[2], kind[3])
    if name == "reals":
        return _check_reals(kind[1], kind[2], kind[3])
    if name == "steps":
        return _check_steps(kind[1], kind[2])
    return _check_is({
        "flags": lambda v: type(v) is list and all(type(x) is bool for x in v),
        "id": lambda v: type(v) is str and NAME.match(v) is not None,
        "text": lambda v: type(v) is str and len(v) <= 200,
        "flag": lambda v: type(v) is bool,
        "count": lambda v: type(v) is int and v >= 0,
        "ns": lambda v: type(v) is int and 0 <= v < 2**63,
        "any": lambda v: True,
    }[name])


def _bounds_src(kind: tuple[Any, ...]) -> tuple[str, str]:
    """The [lo, hi] of a real or reals kind as source text for `_validator`."""
    lo, hi = (repr(x) if math.isfinite(x) else ("-inf" if x < 0 else "inf") for x in kind[1:3])
    return lo, hi


def _validator(cls: type[Any], spec: tuple[tuple[Any, ...], ...]) -> Callable[[list[Any]], Any]:
    """The check of one message type, compiled from its field kinds: validate(items) → the message, or raise
    _Bad(reason). Steps and floats in range, alone or in lists, are tested inline (the common case of every
    step); anything else goes through the kind's check, which converts or says what is wrong."""
    env: dict[str, Any] = {"_Bad": _Bad, "_make": cls._make, "MALFORMED": MALFORMED, "OUT_OF_RANGE": OUT_OF_RANGE,
                           "inf": math.inf,
                           "_name": NAME.match}
    body = []
    for i, kind in enumerate(spec):
        v, env[f"check{i}"] = f"v{i}", _checker(kind)
        body.append(f"    {v} = items[{i + 2}]")
        if kind[0] == "step":
            body.append(f"    if type({v}) is not int or not {kind[1]!r} <= {v} <= {kind[2]!r}: {v} = check{i}({v})")
        elif kind[0] == "real":
            lo, hi = _bounds_src(kind)
            body.append(f"    if type({v}) is not float or not {lo} <= {v} <= {hi}: {v} = check{i}({v})")
        elif kind[0] == "reals":
            lo, hi = _bounds_src(kind)
            body += [f"    if type({v}) is not list: {v} = check{i}({v})",
                     f"    for x in {v}:",
                     f"        if type(x) is not float or not {lo} <= x <= {hi}:",
                     f"            {v} = check{i}({v})",
                     "            break"]
        elif kind[0] == "id":
            body.append(f"    if type({v}) is not str or _name({v}) is None: raise _Bad(MALFORMED)")
        elif kind[0] == "flag":
            body.append(f"    if type({v}) is not bool: raise _Bad(MALFORMED)")
        elif kind[0] == "ns":
            body.append(f"    if type({v}) is not int or not 0 <= {v} < 9223372036854775808: raise _Bad(MALFORMED)")
        else:
            body.append(f"    {v} = check{i}({v})")
    names = "".join(f"v{i}, " for i in range(len(spec)))
    src = "def validate(items):\n" + "\n".join(body) + f"\n    return _make(({names}))\n"
    exec(src, env)  # our own source, built from the schema above
    out: Callable[[list[Any]], Any] = env["validate"]
    return out


_VALIDATORS: dict[type[Any], tuple[int, Callable[[list[Any]], Any]]] = {
    cls: (len(spec), _validator(cls, spec)) for cls, (_, spec) in SCHEMA.items()
}


def decode(raw: bytes, expected: type[M] | tuple[type[M], ...], sender: str | None = None
           ) -> tuple[M | None, str | None]:
    """Unpack and validate one message of an expected type (see the module docstring). `sender`: the agent
    the key names, which the message's agent field must be."""
    try:
        items = msgpack.unpackb(raw, raw=False, use_list=True, strict_map_key=True)
    except (ValueError, TypeError, msgpack.UnpackException, RecursionError):
        return None, MALFORMED
    if type(items) is not list or len(items) < 2:
        return None, MALFORMED
    if items[0] != VERSION:
        return None, WRONG_VERSION
    cls = MESSAGES.get(items[1]) if type(items[1]) is str else None
    if cls is None or not (cls is expected or (type(expected) is tuple and cls in expected)):
        return None, WRONG_TYPE
    n, validate = _VALIDATORS[cls]
    if len(items) != 2 + n:
        return None, MALFORMED
    try:
        msg = validate(items)
    except _Bad as bad:
        return None, bad.reason
    if sender is not None and getattr(msg, "agent", sender) != sender:
        return None, WRONG_SENDER
    return msg, None


ROUTES: tuple[tuple[str, str, str], ...] = (
    # (key under voltswarm/<run-id>/, from → to, what it carries): docs/reference/wire.md
    ("meas", "plant → agents", "`Hello` until every agent has answered; then `Meas` (grid) or `Tick` (no plant) of "
     "every step k"),
    ("meas/stop", "plant → agents", "`Stop` at the end"),
    ("to/plant/sp/<agent>", "agent → plant", "`Ready` (the answer to `Hello`); `SetPoint` of every step k"),
    ("to/agent-<i>/state/<j>", "agent j → agent i", "`State` x(k) of agent j at every communication step, for its "
     "neighbour i"),
    ("to/agent-<i>/links", "topology → agent i", "`LinkPlan` (once), then `LinkChanges` windows; `LinkSync` for an "
     "agent that starts late (restarted, resumed, or after the topology controller restarted)"),
    ("to/topology/join/<agent>", "agent → topology", "`Ready`: an agent that starts late asks for its link states"),
    ("to/<component>/ctl", "coordinator → component", "`Go` and `Halt` (to the plant); `Bye` (to everyone)"),
    ("to/launcher/fault", "plant → launcher", "`FaultRequest`: a scripted fault's operation at step k"),
    ("to/plant/fault", "launcher → plant", "`FaultDone`"),
    ("to/topology/clock", "plant → topology", "`Clock` every so many steps"),
    ("to/topology/sync", "plant → topology", "`Clock` of the step at which a restarted topology controller is back"),
    ("to/topology/end, to/recorder/end", "plant", "`Stop` at the end"),
    ("to/recorder/agent/<agent>", "agent → recorder", "`AgentTelemetry` batches of trace rows; `AgentReport` at the "
     "end (a zenoh-ext advanced publisher: the recorder recovers what it missed)"),
    ("to/recorder/plant", "plant → recorder", "`PlantTelemetry` batches of trace rows (advanced publisher)"),
    ("to/recorder/topology", "topology → recorder", "`TopologyReport` at the end (advanced publisher)"),
    ("to/recorder/process/<component>", "every component → recorder", "`ProcessReport` at the end (advanced "
     "publisher)"),
    ("config/<component>", "coordinator (queryable)", "`Config`, the answer to a query; an error reply (text) when the "
     "run has no such component"),
    ("alive/<component>", "every component", "its liveliness token (coordinator, plant, topology, agent-<id>)"),
)
"""Who publishes what on which key."""

JOIN: tuple[str, ...] = (
    "Open a Zenoh session (peer mode) that connects to the coordinator's endpoint, and in a secure run presents the "
    "component's certificate (docs/concepts/security.md).",
    "Query `config/<component>` until the coordinator answers (a `Config` with the component's configuration); "
    "an error reply says why it refuses (a wrong id or run id).",
    "Declare the subscriptions (an agent: `meas`, `meas/stop` and `to/agent-<i>/**`) and the publishers, and wait "
    "until each publisher has a subscriber.",
    "Watch `alive/coordinator`: a component whose coordinator is gone for 10 s stops.",
    "An agent answers every `Hello` on `meas` with `Ready` on `to/plant/sp/<agent>`; the plant server says `Hello` "
    "until every agent has answered, and the topology controller sends each agent its `LinkPlan` and first "
    "`LinkChanges`.",
    "Declare the liveliness token `alive/<component>`. The coordinator sends `Go` (on `to/plant/ctl`) once every "
    "token is there, and the plant server begins step 0.",
    "Every step k (lockstep): the plant publishes `Meas(k)` (or `Tick(k)`); each agent waits for it, for every "
    "neighbour state due at k and for the link states of step k, steps its controller, answers `SetPoint(k)`, and "
    "at a communication step sends `State` x(k+1) to each neighbour; the plant integrates once it has every set "
    "point. At the trace period the agent and the plant batch their trace rows to the recorder.",
    "At the end the plant publishes `Stop` (`meas/stop`, `to/recorder/end`, `to/topology/end`); each component "
    "sends its last telemetry (`final` true), its report and its `ProcessReport`, waits at most 10 s for `Bye` on "
    "`to/<component>/ctl`, and closes its session (its token goes).",
)
"""How a component joins a run and leaves it, in order."""


class Keys:
    """The key expressions of one run: everything under voltswarm/<run-id>/. A component reads what is
    addressed to it under to/<component>/ (its mailbox); the plant's measurements go to every agent at once."""

    def __init__(self, run_id: str) -> None:
        if not NAME.match(run_id):
            raise ValueError(f"run id {run_id!r}: use 1–64 letters, digits, '_', '.' or '-'")
        self.run_id = run_id
        self.root = f"voltswarm/{run_id}"

    def to(self, component: str, *parts: str) -> str:
        """What is addressed to a component (plant, topology, recorder, agent-<id>): to/<component>/<parts>."""
        return "/".join([f"{self.root}/to/{component}", *parts])

    @property
    def meas(self) -> str:
        return f"{self.root}/meas"

    def config(self, component: str) -> str:
        return f"{self.root}/config/{component}"

    def alive(self, component: str) -> str:
        return f"{self.root}/alive/{component}"

    @property
    def alive_all(self) -> str:
        return f"{self.root}/alive/**"


def component_name(kind: str, agent: str | None = None) -> str:
    """The name of a component in keys and messages: plant, topology, recorder, agent-<id>."""
    return f"agent-{agent}" if kind == "agent" else kind


def counts(reasons: Sequence[str]) -> dict[str, int]:
    """{reason: how many} of a list of rejection reasons."""
    out: dict[str, int] = {}
    for r in reasons:
        out[r] = out.get(r, 0) + 1
    return out
