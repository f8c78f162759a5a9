"""Where a run's samples go: the `Sink` protocol, and the recorder that writes trace.csv and summary.json.

An engine calls `on_start` once (the trace's layout and the summary as it stands before the first
step), `on_sample` for every trace sample, the swarm `on_timing` for every batch of the plant server's
deadline and latency figures and of the agents' latency figures, and `on_end` once with the final summary,
also when the run is interrupted or fails. The recorder streams: trace.csv grows as the run goes and is flushed at least
every second of simulated time, with summary.json rewritten then too (atomically, `stop = "running"`),
so memory does not grow with the duration and a run that is killed outright still leaves a readable
trace and summary. The Rerun dashboard and the swarm's recorder are further sinks.

trace.csv columns (`TRACE_COLUMNS`): numbers with 12 significant digits, so two identical runs give
identical files; a column the plant does not have (the double integrator has no voltages) is empty.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Protocol, TextIO

from voltswarm.results.metrics import Sample
from voltswarm.results.summary import Summary

TRACE_COLUMNS = (
    ("t", "s", "simulated time of the sample: k·dt, every trace_period_s and once more where the run stopped"),
    ("v_pilot_pu", "pu", "pilot-bus voltage magnitude (grid; empty on the double integrator)"),
    ("dq_ref", "pu", "the reference x1_ref = ΔQ_ref/α the pinned agents track: the first leader's PI output on "
     "the grid, x_r on the double integrator"),
    ("x1_<i>", "pu", "agent i's reference-model state x1 = ΔQ/α"),
    ("x2_<i>", "pu/s", "agent i's x2 = dx1/dt"),
    ("rho_<i>", "", "agent i's adaptive gain ρ (fixed law: its k; dapi and droop: 0)"),
    ("dq_<i>_mvar", "Mvar", "agent i's IIDG: measured ΔQ = Q − Q(0), Q(0) the dispatch at the start (grid)"),
    ("vn_<i>_pu", "pu", "agent i's voltage set point V_n over the IIDG's nominal voltage (grid)"),
    ("vt_<i>_pu", "pu", "agent i's IIDG terminal voltage magnitude over its nominal voltage, as the plant measured it "
     "at the sample (grid)"),
    ("link_<i>_<j>", "", "1 if the link between agents i and j is up in both directions at the sample, else 0"),
)
RECORDING = "recording.rrd"  # the dashboard's Rerun recording of a run, next to summary.json (voltswarm.viz)
FLUSH_EVERY_S = 1.0  # simulated seconds between flushes of trace.csv and rewrites of summary.json


@dataclass(frozen=True)
class TraceLayout:
    """What the samples of a run will hold: agent ids, undirected links (pairs of ids), grid or not."""

    ids: tuple[str, ...]
    links: tuple[tuple[str, str], ...]
    grid: bool

    def header(self) -> list[str]:
        cols = ["t", "v_pilot_pu", "dq_ref"]
        for a in self.ids:
            cols += [f"x1_{a}", f"x2_{a}", f"rho_{a}", f"dq_{a}_mvar", f"vn_{a}_pu", f"vt_{a}_pu"]
        return cols + [f"link_{a}_{b}" for a, b in self.links]


@dataclass(frozen=True)
class TimingBatch:
    """The timing of the control steps k_from ≤ k < k_to as the swarm's plant server recorded it (real time:
    about 0.1 s of them, one telemetry batch): the agent-steps whose set point missed its deadline (`slots` = steps ×
    agents), and the median and largest latency agent → plant of the set points timed in them (µs; None when
    none was). Only the swarm has it; the in-process engine never calls `on_timing`."""

    k_from: int
    k_to: int
    t_s: float  # k_to · dt: when these steps were over, simulated time
    slots: int
    misses: int
    sp_median_us: float | None
    sp_max_us: float | None

    @property
    def miss_pct(self) -> float:
        return 100.0 * self.misses / self.slots if self.slots else 0.0


@dataclass(frozen=True)
class LatencyBatch:
    """The latencies of the messages the swarm's agents received, pooled over the agents' telemetry batches
    that end at the same trace row k (real time: about 0.1 s of steps each; every agent's batches end at the
    same rows unless it was restarted): `agents`, how many batches were pooled, and per topic (meas: plant →
    agents, state: agent → agent) the median across those agents of each one's batch median, and the largest
    latency any of them received in its batch (µs, exact: send to receive on the wall clock); None when no
    agent received one. Sent through `on_timing`, like `TimingBatch`; only the swarm has it."""

    k: int
    t_s: float  # k · dt, simulated time
    agents: int
    meas_median_us: float | None
    meas_max_us: float | None
    state_median_us: float | None
    state_max_us: float | None


Timing = TimingBatch | LatencyBatch  # what on_timing receives


class Sink(Protocol):
    """Receives a run as it happens (see the module docstring); `on_timing` a swarm's timing per telemetry batch,
    between on_start and on_end: the plant server's `TimingBatch`es in step order, the agents' `LatencyBatch`es
    in row order (the two kinds interleaved)."""

    def on_start(self, layout: TraceLayout, head: Summary) -> None: ...
    def on_sample(self, sample: Sample) -> None: ...
    def on_timing(self, batch: Timing) -> None: ...
    def on_end(self, summary: Summary) -> None: ...


def write_json(path: Path, obj: object) -> None:
    """Write JSON atomically: a reader sees the old file or the new one, never half of one."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, path)


class RunRecorder:
    """The run's files in `out`: trace.csv streamed, summary.json kept current (see the module docstring)."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self.trace_path = out / "trace.csv"
        self.summary_path = out / "summary.json"
        self._fh: TextIO | None = None
        self._rows: list[str] = []
        self._head: Summary | None = None
        self._flushed_t = 0.0
        self._t = 0.0
        self._row_fmt: tuple[int, str] | None = None

    def on_start(self, layout: TraceLayout, head: Summary) -> None:
        self._fh = self.trace_path.open("w", encoding="utf-8", newline="\n")
        self._fh.write(",".join(layout.header()) + "\n")
        self._head = head
        self._flush()

    def on_sample(self, s: Sample) -> None:
        # agent by agent (x1, x2, ρ, ΔQ, V_n, V_t), in Python floats: numpy calls on a few numbers cost more than
        # the row's formatting (the recorder of a 10 ms swarm writes one every step)
        vals = [float(s.t), float(s.v_pilot_pu), float(s.dq_ref)]
        for agent in zip(s.x1.tolist(), s.x2.tolist(), s.rho.tolist(), s.dq_mvar.tolist(), s.vn_pu.tolist(),
                         s.vt_pu.tolist(), strict=True):
            vals += agent
        if self._row_fmt is None or self._row_fmt[0] != len(vals):
            self._row_fmt = (len(vals), ",".join(["%.12g"] * len(vals)))
        # one C-level format for the row, %.12g per value, NaN as an empty field (no number's text contains "nan")
        row = (self._row_fmt[1] % tuple(vals)).replace("nan", "")
        links = "".join([",1" if u else ",0" for u in s.links_up.tolist()])
        self._rows.append(row + links + "\n")
        self._t = s.t
        if s.t - self._flushed_t >= FLUSH_EVERY_S:
            self._flush()

    def on_timing(self, batch: Timing) -> None:
        """summary.json has the run's timing at the end (the components' own totals); trace.csv has none."""

    def _flush(self) -> None:
        assert self._fh is not None and self._head is not None
        self._fh.write("".join(self._rows))
        self._fh.flush()
        self._rows.clear()
        self._flushed_t = self._t
        write_json(self.summary_path, replace(self._head, sim_s=self._t).to_json())

    def on_end(self, summary: Summary) -> None:
        if self._fh is None:
            return
        self._fh.write("".join(self._rows))
        self._fh.close()
        self._fh = None
        self._rows.clear()
        write_json(self.summary_path, summary.to_json())
