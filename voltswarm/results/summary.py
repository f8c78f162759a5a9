"""What a run reports: summary.json as typed objects, each field declared once with its unit and meaning.

The output reference (docs/reference/output.md) is generated from these declarations and from the
trace columns in `voltswarm.results.sinks`. `Summary.to_json()` is exactly what summary.json holds.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

STOP_REASONS = {
    "end": "ran to the end of the scenario",
    "diverged": "stopped because a state diverged (|x| > 1e6 pu or not finite): a result, not a failure",
    "interrupted": "stopped by Ctrl-C or SIGTERM; what was recorded is kept",
    "error": "a component failed; `error` says which and why",
    "running": "the run had not ended when this file was written (it is rewritten every simulated second; a "
    "run killed outright leaves it so)",
}
OVERLOADED_PCT = 50.0  # a real-time run (or a soak's window) that missed more of its deadlines was not run in real time
STEAL_WARN_PCT = 5.0  # an overloaded run's warning names the hypervisor's share of the CPU time from this much on (%)
MISSED_AT_MAX = 50  # the batches with misses summary.json lists (`TimingSummary.missed_at`)


def doc(text: str, unit: str = "", **default: Any) -> Any:
    """A declared field: its meaning and unit (for the generated output reference); default=... if it has one."""
    return field(metadata={"doc": text, "unit": unit}, **default)


@dataclass(frozen=True)
class Metrics:
    """The run's metrics, computed from the trace samples (definitions in docs/reference/output.md)."""

    v_ref_pu: float | None = doc("pilot voltage reference V_ref (grid; null on the double integrator)", "pu")
    v_pilot_final_pu: float | None = doc("pilot voltage at the last sample", "pu")
    v_pilot_error_pct: float | None = doc("|mean of v_pilot over the last 0.2 s − V_ref| / V_ref · 100", "%")
    settling_s: float | None = doc(
        "grid: time from the last disturbance (grid event or controller activation, whichever is later) until "
        "v_pilot stays inside ±band_pct of V_ref; double integrator: from the last change of the reference until "
        "every agent in the consensus stays within 2 % of the step; null if never", "s")
    sharing_spread_pct: float | None = doc(
        "(max − min) / |mean| · 100 of x1 = ΔQ/α (each averaged over the last 0.2 s) over the agents in the "
        "consensus at the end (grid: the measured ΔQ/α)", "%")
    rho_max: float | None = doc("largest adaptive gain ρ of any agent at any sample (inf if one was not finite)")
    overshoot_pct: float | None = doc(
        "grid: after the last disturbance, the largest excursion of v_pilot beyond V_ref on the side opposite to "
        "its first departure from the band, in % of V_ref (0 if it never left the band); double integrator: the "
        "largest excursion of an agent's x1 beyond the reference after its last change, in % of the step", "%")
    final_error_pct: float | None = doc("double integrator: largest |x1 − x_ref| at the last sample, % of the step", "%")
    diverged: bool = doc("whether a state diverged or stopped being finite")
    band_pct: float | None = doc("the settling band: ± this around V_ref (grid, % of V_ref) or around the "
                                 "reference (double integrator, % of the step)", "%", default=None)

    @staticmethod
    def unit(name: str) -> str:
        """The declared unit of a metric."""
        return str(next(f.metadata["unit"] for f in dataclasses.fields(Metrics) if f.name == name))


@dataclass(frozen=True)
class AgentSummary:
    """One agent at the end of the run."""

    rho_final: float = doc("its adaptive gain ρ")
    x1_final: float = doc("its reference-model state x1 = ΔQ/α", "pu")
    dq_final_mvar: float | None = doc("its IIDG's ΔQ = Q − Q(0) at the last sample (grid)", "Mvar")
    alive: bool = doc("its IIDG is in service (grid) / the agent runs")
    in_consensus: bool = doc("connected to a leader through links up in both directions at the end")
    q0_mvar: float | None = doc("its IIDG's reactive power Q(0) at the start, the dispatch ΔQ counts from (grid)",
                                "Mvar", default=None)


@dataclass(frozen=True)
class ExpectResult:
    """One `[[expect]]` of the scenario, judged."""

    name: str = doc("the claim, in the scenario's words")
    kind: str = doc("band, ratio, spread, rho_bounded, excluded, metric or diverged")
    status: str = doc("passed, failed, or not judged (the run stopped before the claim could be decided)")
    passed: bool | None = doc("true, false, or null when not judged")
    value: Any = doc("what was measured (a number, or for excluded {in_consensus, x1, x1_consensus})", "unit")
    limit: Any = doc("the bound it was held to: a number (≤), [min, max] (null = open), or a statement", "unit")
    unit: str = doc("the unit of value and limit")
    text: str = doc("the same, as a sentence")


@dataclass(frozen=True)
class EventRecord:
    """One planned event of the scenario, in time order."""

    t_s: float = doc("when, simulated time", "s")
    text: str = doc("what happens: controller activation, a grid event, a link event or a process fault")
    level: str = doc("INFO, or WARN for a disturbance or a failure (a load step, a link or agent down, a fault)",
                     default="INFO")


@dataclass(frozen=True)
class CommSummary:
    """Packet counts over all directed links: sent = delivered + dropped."""

    sent: int = doc("packets that reached their arrival step")
    delivered: int = doc("packets the receiver took")
    dropped: int = doc("packets lost (loss draw) or arriving on a link that was down")
    rejected: int = doc("messages a receiver dropped because they were malformed, of another version or type, "
                        "from a sender that is not who the key says, not finite, out of range, stale, from the "
                        "future, duplicated, unplanned or not its sender's role to send (swarm engine)")
    rejected_by: dict[str, int] = doc("the same by reason: {reason: count}, the reasons listed in docs/concepts/swarm.md")

    def rejected_warning(self) -> str:
        """What summary.json's warnings say of a run in which messages were rejected."""
        by = ", ".join(f"{n} {reason}" for reason, n in sorted(self.rejected_by.items()))
        return (f"{self.rejected} message{'s were' if self.rejected != 1 else ' was'} rejected ({by}): something on the "
                "bus sent what this run did not plan or a component cannot send; nothing of it was taken (summary.json "
                "comm.rejected_by; docs/concepts/swarm.md, Keys and messages)")


@dataclass(frozen=True)
class LatencySummary:
    """The latencies of one topic's messages, send to receive (wall clock; across hosts it includes their
    clock offset), read from a histogram to within ±6 %."""

    n: int = doc("messages timed")
    median_us: float | None = doc("median (null if none)", "µs")
    p99_us: float | None = doc("99th percentile", "µs")
    max_us: float | None = doc("largest", "µs")


@dataclass(frozen=True)
class TimingSummary:
    """How the swarm kept time (swarm engine; null for the in-process engine)."""

    steps: int = doc("control steps the plant server did")
    deadline_misses: int = doc("control steps of an agent whose set point was not at the plant server by the "
                               "step's deadline (when the next step begins); the IIDG kept its V_n. Real time "
                               "only: in lockstep nothing can miss")
    deadline_miss_pct: float = doc("deadline_misses / (steps × agents) · 100", "%")
    misses_by_agent: dict[str, int] = doc("the same per agent id")
    late_setpoints: int = doc("set points that came after their deadline (not used)")
    absent_steps: dict[str, int] = doc("per agent id: steps in which a scripted fault had its process dead or paused "
                                       "(in real time, until it answered the plant again): its set point was not "
                                       "awaited, and these are not misses")
    skipped_steps: dict[str, int] = doc("per agent id: steps it did not run on time (real time: it took a newer "
                                        "measurement and caught up, its controller stepped on that one; frozen in "
                                        "them if its process was paused)")
    lost_rows: dict[str, int] = doc("per agent id, and `plant` for the plant's: trace rows that never reached the "
                                    "recorder and could not be recovered from their publisher's cache (it holds "
                                    "its last 1024 batches); written empty in trace.csv, and the pilot-voltage "
                                    "expectations skip the plant's")
    late_states: int = doc("neighbour states that came after their arrival step (real time; delivered late)")
    latency_us: dict[str, LatencySummary] = doc("per topic: meas (plant → agents), sp (agent → plant), state "
                                                "(agent → agent)")
    cpu_share: dict[str, float] = doc("per component (plant, topology, agent-<id>): CPU time of its process "
                                      "(Zenoh's threads included) over wall time, from its first step to its "
                                      "end (1 = one core); `launcher`: the coordinator's own process, the recorder "
                                      "and the sinks included, from the go to the stop")
    memory_mib: dict[str, float] = doc("per component: the peak resident memory of its process", "MiB")
    scheduling: str = doc("how the components were scheduled: SCHED_FIFO and their real-time priorities, or normal "
                          "and why (run --rt-priority; docs/concepts/swarm.md, Real-time scheduling)", default="")
    load_avg: tuple[float, ...] = doc("the machine's load averages over 1, 5 and 15 minutes at the end of the run (the "
                                      "runnable processes, this run's included; compare with cpus)", default=())
    cpus: int = doc("the processors this machine has", default=0)
    steal_pct: float | None = doc("the share of all CPUs' time from the start of the run to its end that the "
                                  "hypervisor gave to other guests (Linux's steal time: a thread ready to run had "
                                  "no CPU); 0 on bare metal, null where not known", "%", default=None)
    missed_at: tuple[tuple[float, float, int, float | None], ...] = doc(
        "when the deadlines were missed: [from, to, misses, steal] for each telemetry batch of the plant server "
        f"(trace rows sent together) with a miss, in time order; the {MISSED_AT_MAX} with the most misses if more. "
        "steal: the share of the CPU time the hypervisor took between this batch's arrival at the launcher and the "
        "previous one's (about the batch's steps; null where not known: no /proc/stat, or no clock tick between the "
        "two arrivals, the launcher having taken them one right after the other)",
        "s, s, count, %", default=())

    @property
    def overloaded(self) -> bool:
        """Whether more than OVERLOADED_PCT % of the deadlines were missed: the machine did not run it in real time."""
        return self.deadline_miss_pct > OVERLOADED_PCT

    def overload_warning(self) -> str:
        """What summary.json's warnings say of an overloaded run."""
        return (f"{self.deadline_miss_pct:.0f} % of the deadlines were missed: this machine did not run the swarm in "
                "real time, so the expectations judged a controller whose set points mostly came too late; run it in "
                "lockstep, or where fewer processes share the cores (docs/concepts/swarm.md, Real-time scheduling)"
                + (f"; the hypervisor took {self.steal_pct:.0f} % of the CPU time meanwhile (steal): a virtual "
                   "machine's host was busy" if self.steal_pct is not None and self.steal_pct >= STEAL_WARN_PCT else ""))


@dataclass(frozen=True)
class FaultResult:
    """One `[[faults]]` entry of the scenario, as the launcher did it (swarm engine). Wall-clock times count from
    the start of the first step as the launcher sees it (lockstep: its go; real time: its go and the plant's lead
    of 50 ms; the plant server's clock starts a few ms later, which real-time lateness includes)."""

    target: str = doc("the process: agent-<id>, topology or plant")
    action: str = doc("kill (SIGKILL) or pause (SIGSTOP)")
    t_s: float = doc("when it was planned, simulated time", "s")
    until_s: float | None = doc("when the process was planned back (restarted or resumed), simulated; null: never", "s")
    done_s: float | None = doc("when the launcher signalled the process, wall clock (real time: t_s plus the plant "
                               "server's request on its way); null: the run ended before", "s")
    back_s: float | None = doc("when the launcher restarted or resumed the process, wall clock; null: not done", "s")
    up_s: float | None = doc("a restart: from the restart (the launcher letting go the process it started at the kill "
                             "with `--standby`, loaded meanwhile) until its liveliness token was up (session, "
                             "configuration; also the rest of the imports if the outage was shorter than they); "
                             "null otherwise", "s")


@dataclass(frozen=True)
class Crash:
    """A component of a swarm run whose process died without the plan having it (`voltswarm run --on-crash`)."""

    component: str = doc("agent-<id> or topology")
    t_s: float = doc("the simulated time of the last trace row recorded before the launcher saw it gone", "s")
    status: int = doc("its exit status (negative: the signal that ended it; -9: SIGKILL)")


@dataclass(frozen=True)
class Summary:
    """summary.json."""

    scenario: str = doc("the scenario's name")
    source: str = doc("the scenario file")
    engine: str = doc("the engine that ran it (inprocess)")
    clock: str = doc("lockstep (simulated time) or realtime")
    seed: int = doc("the seed of every random choice")
    law: str = doc("the secondary-control law")
    control_period_s: float = doc("the control period dt: the local loop's, and the plant exchange's", "s")
    sim_s: float = doc("simulated time reached", "s")
    planned_s: float = doc("simulated time the scenario asked for (duration_s rounded up to whole control periods)", "s")
    wall_s: float = doc("wall-clock time of the run, including its start", "s")
    startup_s: float = doc("of which the start: until the first step (the plant settling; for the swarm also "
                           "starting the processes and their handshake)", "s")
    completed: bool = doc("whether the run reached a verdict: it ran to the end or diverged (stop = end or diverged)")
    stop: str = doc("why it stopped: " + "; ".join(f"{k}: {v}" for k, v in STOP_REASONS.items()))
    error: str | None = doc("what failed, when stop = error")
    metrics: Metrics = doc("the metrics (below)")
    agents: dict[str, AgentSummary] = doc("per agent id (below)")
    expect: tuple[ExpectResult, ...] = doc("each expectation (below)")
    comm: CommSummary = doc("packet counts (below)")
    timing: TimingSummary | None = doc("swarm: deadlines, latencies and CPU (below); null for the in-process engine")
    warnings: tuple[str, ...] = doc("problems that did not stop the run: of the configuration (e.g. ρ(0) above the "
                                    f"cap), or a real-time run that missed more than {OVERLOADED_PCT:g} % of its "
                                    "deadlines (overloaded)")
    faults: tuple[FaultResult, ...] = doc("swarm: each scripted process fault, as it was done (below); empty without "
                                          "faults", default=())
    events: tuple[EventRecord, ...] = doc("the scenario's planned events in time order (below)", default=())
    security: str | None = doc("swarm: how its links were secured: mutual TLS with a throwaway CA held in memory (the "
                               "default of voltswarm run), with the certificates of a directory, or plain TCP "
                               "(--insecure, voltswarm record without --secure); null for the in-process engine",
                               default=None)
    crashes: tuple[Crash, ...] = doc("swarm, real time: each agent or topology controller that died unplanned while "
                                     "the run went on without it (below); the run then exits 3", default=())

    @property
    def passed(self) -> bool:
        """Completed, and every expectation passed."""
        return self.completed and all(r.passed for r in self.expect)

    def to_json(self) -> dict[str, Any]:
        """The JSON-ready dict of summary.json (non-finite numbers become null: JSON has no inf or NaN)."""
        out: dict[str, Any] = _clean(dataclasses.asdict(self))
        return out


def _clean(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    if hasattr(obj, "item") and callable(obj.item):  # numpy scalars
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def markdown_table(head: list[str], rows: list[list[str]]) -> list[str]:
    """A Markdown table's lines, a `|` inside a cell escaped."""
    def line(cells: list[str]) -> str:
        return "| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |"

    return [line(head), "|" + "---|" * len(head), *map(line, rows)]


def number(v: Any, unit: str = "") -> str:
    """A number as a person reads it: 4 significant digits and its unit."""
    if isinstance(v, bool) or not isinstance(v, int | float):
        return str(v)
    if math.isinf(v):
        return "∞"
    text = f"{v:.4g}"
    return f"{text} {unit}" if unit else text
