"""The swarm's wire: every message on the bus, as one versioned msgpack schema, and the run's key expressions.

A message is a msgpack array `[VERSION, TYPE, field, ...]`, the fields in the order its class declares
them. `encode(msg)` packs one; `decode(raw, expected, sender=...)` unpacks and validates one and
returns `(message, None)` or `(None, reason)`: malformed bytes, another schema version, a type the key
does not carry, a sender that is not who the key says, a value that is not finite or outside its
physical range. It never raises: a receiver counts the reason and drops the message. Checks that need
the receiver's state (a stale, future or duplicate step) are the receiver's, with the reasons below.

Keys live under one namespace per run, `voltswarm/<run-id>/...` (`Keys`), so two runs on one host never
see each other's traffic. A component reads what is addressed to it, `to/<component>/...`; the key
names the sender where there is one, and the message must agree. Who publishes what:

    meas                          plant → agents        Meas (grid) or Tick (no plant) of step k; at the end Stop
    to/plant/sp/<agent>           agent → plant         SetPoint of step k: V_n, and whether its state diverged
    to/agent-<i>/state/<j>        agent j → agent i     State x(k) at the communication period
    to/agent-<i>/links            topology → agent      LinkPlan (once), LinkChanges (windows of link states)
    to/recorder/agent/<agent>     agent → recorder      AgentTelemetry at the trace period and at the end, AgentReport
    to/recorder/plant             plant → recorder      PlantTelemetry at the trace period and at the end
    to/recorder/end, to/topology/end   plant            Stop
    to/topology/clock             plant → topology      Clock, every so many steps
    to/plant/ctl                  coordinator → plant   Go, Halt;  to/<component>/ctl: Bye, everyone may leave
    config/<component>            the coordinator's queryable: Config
    alive/<component>             liveliness tokens (plant, topology, agent-<id>, coordinator)
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from typing import Any, ClassVar, TypeVar

import msgpack

VERSION = 1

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
REASONS = (MALFORMED, WRONG_VERSION, WRONG_TYPE, WRONG_SENDER, NOT_FINITE, OUT_OF_RANGE, STALE, FUTURE, DUPLICATE,
           UNKNOWN_SENDER)

NAME = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")  # agent ids and run ids: safe as key-expression chunks
MAX_STEP = 2**31 - 1

# field kinds: (python type, low, high, finite required)
STEP = ("step", 0, MAX_STEP)
STEPS = ("steps", 0, MAX_STEP)  # a list of steps
ID = ("id",)
TEXT = ("text",)
FLAG = ("flag",)
COUNT = ("count",)


def real(lo: float, hi: float, finite: bool = True) -> tuple[Any, ...]:
    """A float field in [lo, hi] (finite unless finite=False)."""
    return ("real", lo, hi, finite)


def reals(lo: float, hi: float, finite: bool = True) -> tuple[Any, ...]:
    """A list of floats, each in [lo, hi] (finite unless finite=False)."""
    return ("reals", lo, hi, finite)


def flags() -> tuple[Any, ...]:
    return ("flags",)


ANY = ("any",)  # a plain msgpack value, checked by the receiver (configs, link tables)

Q_VAR = real(-1e12, 1e12)  # var
VOLT = real(0.0, 1e7)  # V, line to line RMS
PU = real(0.0, 10.0)  # pu
STATE = real(-1e12, 1e12)  # x1 (pu), x2 (pu/s); an agent whose |x| passes 1e6 has diverged and stops the run
LOOSE = real(-math.inf, math.inf, finite=False)  # a diverged agent's last report may hold inf or nan
LOOSES = reals(-math.inf, math.inf, finite=False)


@dataclass(frozen=True)
class Message:
    """Base of every message; SPEC holds one field kind per dataclass field, in order."""

    TYPE: ClassVar[str] = ""
    SPEC: ClassVar[tuple[tuple[Any, ...], ...]] = ()


@dataclass(frozen=True)
class Tick(Message):
    """The plant's clock for a plant without measurements (double integrator): do step k."""

    TYPE: ClassVar[str] = "tick"
    SPEC: ClassVar[tuple[tuple[Any, ...], ...]] = (STEP,)
    k: int


@dataclass(frozen=True)
class Meas(Message):
    """The agents' local measurements at the start of step k, one entry per agent in the run's order: their
    IIDGs' filtered Q (var), terminal voltages (V) and held V_n (V); and the pilot-bus voltage (pu), which
    only the leaders use. One message for all (one publication per step instead of one per agent)."""

    TYPE: ClassVar[str] = "meas"
    SPEC: ClassVar[tuple[tuple[Any, ...], ...]] = (STEP, reals(-1e12, 1e12), reals(0.0, 1e7), reals(0.0, 1e7), PU)
    k: int
    q_var: list[float]
    v_term_v: list[float]
    vn_v: list[float]
    v_pilot_pu: float


@dataclass(frozen=True)
class Stop(Message):
    """The run ends at step k (steps 0..k−1 were done): reason end, diverged or interrupted."""

    TYPE: ClassVar[str] = "stop"
    SPEC: ClassVar[tuple[tuple[Any, ...], ...]] = (STEP, TEXT)
    k: int
    reason: str


@dataclass(frozen=True)
class SetPoint(Message):
    """An agent's answer to step k: its V_n (V; 0 on the double integrator) and whether its new state diverged."""

    TYPE: ClassVar[str] = "sp"
    SPEC: ClassVar[tuple[tuple[Any, ...], ...]] = (ID, STEP, VOLT, FLAG)
    agent: str
    k: int
    vn_v: float
    diverged: bool


@dataclass(frozen=True)
class State(Message):
    """An agent's reference-model state x(k) = [x1 pu, x2 pu/s], sent to one neighbour."""

    TYPE: ClassVar[str] = "st"
    SPEC: ClassVar[tuple[tuple[Any, ...], ...]] = (ID, STEP, STATE, STATE)
    agent: str
    k: int
    x1: float
    x2: float


@dataclass(frozen=True)
class AgentTelemetry(Message):
    """What an agent reports for a batch of trace rows at the steps ks (increasing): x1 (pu), x2 (pu/s), ρ,
    u (pu/s²), its V_n (V) and the x1_ref it used (pu), one entry per row; final: the last row is its last
    report. Rows go in batches of about 0.1 s of simulated time, so that the recorder's traffic costs the
    lockstep little."""

    TYPE: ClassVar[str] = "at"
    SPEC: ClassVar[tuple[tuple[Any, ...], ...]] = (ID, STEPS, LOOSES, LOOSES, LOOSES, LOOSES, reals(0.0, 1e7),
                                                   reals(-1e12, 1e12), FLAG)
    agent: str
    ks: list[int]
    x1: list[float]
    x2: list[float]
    rho: list[float]
    u: list[float]
    vn_v: list[float]
    x1_ref: list[float]
    final: bool


@dataclass(frozen=True)
class AgentReport(Message):
    """An agent's link-layer counters at the end, and its rejections {reason: count}."""

    TYPE: ClassVar[str] = "ar"
    SPEC: ClassVar[tuple[tuple[Any, ...], ...]] = (ID, COUNT, COUNT, COUNT, COUNT, COUNT, ANY)
    agent: str
    sent: int
    delivered: int
    dropped_loss: int
    dropped_down: int
    late: int
    rejected: dict[str, int]


@dataclass(frozen=True)
class PlantTelemetry(Message):
    """The plant at the start of the steps ks (a batch of trace rows, like `AgentTelemetry`): every IIDG's
    filtered Q (var) and in-service flag, row after row (len(ks) × IIDGs entries), and the pilot voltage
    (pu) of each row; empty lists without a grid. final: the last row is its last report, and rejected
    holds its rejections {reason: count}."""

    TYPE: ClassVar[str] = "pt"
    SPEC: ClassVar[tuple[tuple[Any, ...], ...]] = (STEPS, reals(-1e12, 1e12), reals(0.0, 10.0), flags(), FLAG, ANY)
    ks: list[int]
    q_var: list[float]
    v_pilot_pu: list[float]
    alive: list[bool]
    final: bool
    rejected: dict[str, int]


@dataclass(frozen=True)
class LinkChanges(Message):
    """Link states: every change [step, directed link, up] with step < horizon; `horizon` also says no
    other change happens before it. Directed links are numbered as in `topology.links.LinkIndex`."""

    TYPE: ClassVar[str] = "lk"
    SPEC: ClassVar[tuple[tuple[Any, ...], ...]] = (STEP, ANY)
    horizon: int
    changes: list[list[int]]


@dataclass(frozen=True)
class LinkPlan(Message):
    """The link layer's configuration for one agent: the run's link index and channel plan (topology core)."""

    TYPE: ClassVar[str] = "lp"
    SPEC: ClassVar[tuple[tuple[Any, ...], ...]] = (ANY,)
    plan: dict[str, Any]


@dataclass(frozen=True)
class Clock(Message):
    """The plant's progress: step k has started."""

    TYPE: ClassVar[str] = "clk"
    SPEC: ClassVar[tuple[tuple[Any, ...], ...]] = (STEP,)
    k: int


@dataclass(frozen=True)
class Go(Message):
    """The coordinator: every component is up; start at step 0."""

    TYPE: ClassVar[str] = "go"


@dataclass(frozen=True)
class Halt(Message):
    """The coordinator: stop at the next step boundary (why: interrupted, or a component failed)."""

    TYPE: ClassVar[str] = "halt"
    SPEC: ClassVar[tuple[tuple[Any, ...], ...]] = (TEXT,)
    reason: str


@dataclass(frozen=True)
class Bye(Message):
    """The coordinator: everything is recorded; components that wait to leave may go."""

    TYPE: ClassVar[str] = "bye"


@dataclass(frozen=True)
class Config(Message):
    """A component's configuration, served by the coordinator (plain msgpack data)."""

    TYPE: ClassVar[str] = "cfg"
    SPEC: ClassVar[tuple[tuple[Any, ...], ...]] = (TEXT, ANY)
    component: str
    data: dict[str, Any]


MESSAGES: dict[str, type[Message]] = {c.TYPE: c for c in (Tick, Meas, Stop, SetPoint, State, AgentTelemetry,
                                                              AgentReport, PlantTelemetry, LinkChanges, LinkPlan,
                                                              Clock, Go, Halt, Bye, Config)}
M = TypeVar("M", bound=Message)


_PACK = msgpack.Packer(use_bin_type=True)  # one packer (packb makes a new one every call); the GIL serializes it
_FIELDS: dict[type[Message], tuple[str, ...]] = {}


def _names(cls: type[Message]) -> tuple[str, ...]:
    names = _FIELDS.get(cls)
    if names is None:
        names = _FIELDS[cls] = tuple(f.name for f in fields(cls))
    return names


def encode(msg: Message) -> bytes:
    """The message as bytes on the wire."""
    d = msg.__dict__
    out: bytes = _PACK.pack([VERSION, msg.TYPE, *[d[n] for n in _names(type(msg))]])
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
        "any": lambda v: True,
    }[name])


_CHECKERS: dict[type[Message], tuple[Callable[[Any], Any], ...]] = {
    cls: tuple(_checker(kind) for kind in cls.SPEC) for cls in MESSAGES.values()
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
    checks = _CHECKERS[cls]
    if len(items) != 2 + len(checks):
        return None, MALFORMED
    try:
        values = [check(v) for check, v in zip(checks, items[2:])]  # noqa: B905 (lengths checked above)
    except _Bad as bad:
        return None, bad.reason
    msg = object.__new__(cls)  # the fields were just checked: skip the frozen dataclass's __init__
    msg.__dict__.update(zip(_names(cls), values))  # noqa: B905
    if sender is not None and getattr(msg, "agent", sender) != sender:
        return None, WRONG_SENDER
    return msg, None


class Keys:
    """The key expressions of one run: everything under voltswarm/<run-id>/. A component reads what is
    addressed to it under to/<component>/ (its mailbox); the plant's measurements go to every agent at once."""

    def __init__(self, run_id: str) -> None:
        if not NAME.match(run_id):
            raise ValueError(f"run id {run_id!r}: use 1–64 letters, digits, '_', '.' or '-'")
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
