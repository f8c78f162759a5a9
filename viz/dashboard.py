"""The live dashboard: a sink that streams a run to Rerun, on the simulation-time timeline.

Fed by either engine with the trace's samples (the swarm's recorder feeds it from the bus). Entities,
one per quantity so that one blueprint panel covers each (the same colour for an agent everywhere):

- `/pilot/v`, `/pilot/ref`, `/pilot/band` (grid): the pilot-bus voltage, V_ref and its settling band, pu;
- `/pilot/vt` (grid): each IIDG's terminal voltage, pu of its nominal voltage (in the pilot panel);
- `/x1/agents` (one series per agent) and `/x1/ref`: x1 = ΔQ/α and the pinned agents' reference, pu;
- `/dq/agents` (grid): each IIDG's ΔQ = Q − Q(0), Mvar;
- `/rho/agents`: the adaptive gains ρ;
- `/vn/agents` (grid): the set points V_n, pu of the IIDG's nominal voltage;
- `/graph`: the communication graph, nodes = agents (grey: no link up, or its controller not running),
  edges = links up in both directions now, logged whenever they change;
- `/events`: the scenario's events as the run passes them (activation, grid events, link events,
  process faults), and at the end the verdict and each expectation's result;
- real-time runs only (`on_timing`, from the swarm's plant server, per telemetry batch of about 0.1 s):
  `/deadline/miss_pct`, the agent-steps of the batch whose set point missed its deadline, %, and
  `/deadline/misses`, their count (in no panel: for reports and tests); `/latency/sp`, the median and
  the largest latency agent → plant of the batch's set points, µs; from the agents' telemetry batches
  (`LatencyBatch`, pooled by the trace row they end at) `/latency/meas` (plant → agents) and
  `/latency/state` (agent → agent): the median across agents of each agent's batch median, and the largest
  latency any agent received in the batch, µs. In lockstep nothing can miss and the in-process engine has
  no messages: no panels.

Samples are buffered and sent as columns (`rr.send_columns`) every `batch_s` of simulated time, so a
stream costs little per sample. In real-time runs every batch also carries the wall-clock timeline.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from voltswarm.results.metrics import Sample
from voltswarm.results.sinks import RECORDING, LatencyBatch, Timing, TraceLayout
from voltswarm.results.summary import Summary
from voltswarm.scenario.plan import RunPlan
from voltswarm.scenario.timeline import timeline

APP_ID = "voltswarm"
TIMELINE = "sim_time"
WALL = "wall_time"
GREY = (128, 128, 128)
WHITE = (235, 235, 235)
# one colour per agent (cycled): the same in every panel and in the graph
PALETTE = np.array([(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75),
                    (227, 119, 194), (188, 189, 34), (23, 190, 207), (127, 127, 127)], dtype=np.uint8)


def colours(n: int) -> np.ndarray:
    """(n, 3) RGB, agent i's colour."""
    return PALETTE[np.arange(n) % len(PALETTE)]


def blueprint(grid: bool, v_ref_pu: float = 1.0, realtime: bool = False) -> rrb.Blueprint:
    """One panel per quantity, named with its unit; the pilot panel spans V_ref −5 % … +5 % (a sample of the
    load step's first millisecond can lie far below; the IIDGs' terminal voltages lie up to 3 % above V_ref in
    the paper's scenarios). Real-time runs also get the deadline and latency panels."""
    left: list[rrb.View] = []
    right: list[rrb.View] = []
    if grid:
        left.append(rrb.TimeSeriesView(origin="/pilot", name="pilot-bus and IIDG terminal voltages (pu), V_ref and band",
                                       axis_y=rrb.ScalarAxis(range=(0.95 * v_ref_pu, 1.05 * v_ref_pu))))
    left.append(rrb.TimeSeriesView(origin="/x1", name="x1 = ΔQ/α (pu) and the reference"))
    if grid:
        left.append(rrb.TimeSeriesView(origin="/dq", name="ΔQ per IIDG (Mvar)"))
    timing: list[rrb.View] = []  # real time: a row of their own under the rest, the run's quantities stay large
    if realtime:
        timing.append(rrb.TimeSeriesView(origin="/deadline", contents=["/deadline/miss_pct"],
                                         name="deadline misses (% of agent-steps, per 0.1 s batch)"))
        timing.append(rrb.TimeSeriesView(origin="/latency", name="message latencies (µs), per batch"))
    right.append(rrb.TimeSeriesView(origin="/rho", name="adaptive gain ρ"))
    if grid:
        right.append(rrb.TimeSeriesView(origin="/vn", name="set point V_n (pu)"))
    right.append(rrb.GraphView(origin="/graph", name="communication graph (links up now)"))
    right.append(rrb.TextLogView(origin="/events", name="events"))
    shares = [3, 2, 2] if grid else None  # the pilot panel, the one to watch, the tallest
    main: rrb.Container = rrb.Horizontal(rrb.Vertical(*left, row_shares=shares), rrb.Vertical(*right))
    if timing:
        main = rrb.Vertical(main, rrb.Horizontal(*timing), row_shares=[4, 1])
    return rrb.Blueprint(main,
                         rrb.TimePanel(timeline=TIMELINE, play_state="following", state="collapsed"),
                         rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"))


class Dashboard:
    """The sink (see the module docstring). `rec` is an unconnected RecordingStream: the caller chooses its
    sinks (a file, a viewer); `end` disconnects it, which writes the file's footer."""

    def __init__(self, plan: RunPlan, rec: rr.RecordingStream, batch_s: float = 0.1, wall: bool = False) -> None:
        self.plan, self.rec, self.wall = plan, rec, wall
        self.every = max(1, round(batch_s / (plan.trace_every * plan.dt)))
        self.events = timeline(plan)
        self._next_event = 0
        self._rows: list[Sample] = []
        self._walls: list[float] = []
        self._edges: bytes | None = None
        self._nodes: bytes | None = None
        self._layout: TraceLayout | None = None
        self._pairs: np.ndarray = np.zeros((0, 2), dtype=np.int64)
        self._timing = False  # a real-time run: deadline and latency panels
        self._ended = False

    # -- the Sink protocol ------------------------------------------------------------------------

    def on_start(self, layout: TraceLayout, head: Summary) -> None:
        self._layout = layout
        idx = {a: i for i, a in enumerate(layout.ids)}
        self._pairs = np.array([(idx[a], idx[b]) for a, b in layout.links], dtype=np.int64).reshape(-1, 2)
        rec, ids, col = self.rec, list(layout.ids), colours(len(layout.ids))
        self._timing = head.clock == "realtime"
        rec.send_blueprint(blueprint(layout.grid, self.plan.metrics.v_ref_pu or 1.0, self._timing))
        agents = rr.SeriesLines(colors=col, names=ids)
        for path in ("/x1/agents", "/rho/agents", *(("/dq/agents", "/vn/agents") if layout.grid else ())):
            rec.log(path, agents, static=True)
        rec.log("/x1/ref", rr.SeriesLines(colors=[WHITE], names=["reference"], widths=[2.0]), static=True)
        if layout.grid:
            rec.log("/pilot/v", rr.SeriesLines(colors=[WHITE], names=["V_pilot"], widths=[2.0]), static=True)
            rec.log("/pilot/ref", rr.SeriesLines(colors=[(44, 160, 44)], names=["V_ref"]), static=True)
            rec.log("/pilot/band", rr.SeriesLines(colors=[GREY, GREY], names=["band −", "band +"]), static=True)
            rec.log("/pilot/vt", rr.SeriesLines(colors=col, names=[f"V_t {a}" for a in ids]), static=True)
        if self._timing:
            rec.log("/deadline/miss_pct", rr.SeriesLines(colors=[(214, 39, 40)], names=["missed"]), static=True)
            rec.log("/deadline/misses", rr.SeriesLines(colors=[(214, 39, 40)], names=["missed agent-steps"]),
                    static=True)
            for path, what, cols in (("/latency/sp", "set point", [WHITE, (255, 127, 14)]),
                                     ("/latency/meas", "meas", [(31, 119, 180), (23, 190, 207)]),
                                     ("/latency/state", "state", [(44, 160, 44), (188, 189, 34)])):
                rec.log(path, rr.SeriesLines(colors=cols, names=[f"{what} median", f"{what} max"]), static=True)
        rec.set_time(TIMELINE, duration=0.0)
        rec.log("/events", rr.TextLog(f"{head.scenario}: {head.engine} engine, {head.clock}, seed {head.seed}, "
                                      f"law {head.law}, {head.planned_s:g} s planned"))

    def on_sample(self, s: Sample) -> None:
        self._rows.append(s)
        self._walls.append(time.time())
        if len(self._rows) >= self.every:
            self._flush()

    def on_timing(self, b: Timing) -> None:
        """One batch of the plant server's deadline misses and set-point latencies, at the end of its steps, or of
        the agents' latencies, at the row their batches end at (real time; ignored otherwise: in lockstep
        nothing can miss)."""
        if not self._timing or self._ended:
            return
        idx = [rr.TimeColumn(TIMELINE, duration=[b.t_s]), rr.TimeColumn(WALL, timestamp=[time.time()])]
        rec = self.rec
        if isinstance(b, LatencyBatch):
            for path, med, top in (("/latency/meas", b.meas_median_us, b.meas_max_us),
                                   ("/latency/state", b.state_median_us, b.state_max_us)):
                if med is not None and top is not None:
                    rec.send_columns(path, indexes=idx, columns=rr.Scalars.columns(scalars=np.array([[med, top]])))
            return
        rec.send_columns("/deadline/miss_pct", indexes=idx, columns=rr.Scalars.columns(scalars=[b.miss_pct]))
        rec.send_columns("/deadline/misses", indexes=idx, columns=rr.Scalars.columns(scalars=[float(b.misses)]))
        if b.sp_median_us is not None and b.sp_max_us is not None:
            rec.send_columns("/latency/sp", indexes=idx,
                             columns=rr.Scalars.columns(scalars=np.array([[b.sp_median_us, b.sp_max_us]])))

    def on_end(self, summary: Summary) -> None:
        self._ended = True
        try:
            self._flush()
            rec = self.rec
            rec.set_time(TIMELINE, duration=summary.sim_s)
            verdict = "passed" if summary.passed else ("did not complete" if not summary.completed else "FAILED")
            rec.log("/events", rr.TextLog(f"run {verdict} (stop: {summary.stop}) at t = {summary.sim_s:.3f} s",
                                          level="INFO" if summary.passed else "ERROR"))
            for r in summary.expect:
                rec.log("/events", rr.TextLog(f"[{r.status}] {r.name}: {r.text}",
                                              level="INFO" if r.passed else ("WARN" if r.passed is None else "ERROR")))
        finally:
            self.rec.flush()
            self.rec.disconnect()

    # -- streaming --------------------------------------------------------------------------------

    def _flush(self) -> None:
        rows, walls = self._rows, self._walls
        if not rows:
            return
        self._rows, self._walls = [], []
        layout = self._layout
        assert layout is not None
        t = np.array([r.t for r in rows])
        idx = [rr.TimeColumn(TIMELINE, duration=t)]
        if self.wall:
            idx.append(rr.TimeColumn(WALL, timestamp=np.array(walls)))
        rec = self.rec

        def send(path: str, values: np.ndarray) -> None:
            rec.send_columns(path, indexes=idx, columns=rr.Scalars.columns(scalars=values))

        send("/x1/agents", np.stack([r.x1 for r in rows]))
        send("/x1/ref", np.array([r.dq_ref for r in rows]))
        send("/rho/agents", np.stack([r.rho for r in rows]))
        if layout.grid:
            vref = self.plan.metrics.v_ref_pu or 1.0
            band = self.plan.metrics.band_pct / 100.0 * vref
            send("/pilot/v", np.array([r.v_pilot_pu for r in rows]))
            send("/pilot/ref", np.full(len(rows), vref))
            send("/pilot/band", np.tile([vref - band, vref + band], (len(rows), 1)))
            send("/dq/agents", np.stack([r.dq_mvar for r in rows]))
            send("/vn/agents", np.stack([r.vn_pu for r in rows]))
            send("/pilot/vt", np.stack([r.vt_pu for r in rows]))
        for r in rows:
            self._graph(r)
        self._log_events(rows[-1].t)

    def _graph(self, s: Sample) -> None:
        """The graph at sample s, logged when its edges or its nodes' marks change."""
        layout = self._layout
        assert layout is not None
        up = np.asarray(s.links_up, dtype=bool)
        key = up.tobytes()
        n = len(layout.ids)
        linked = np.zeros(n, dtype=bool)
        pairs = self._pairs[up]
        linked[pairs.reshape(-1)] = True
        grey = ~linked | np.isnan(s.rho)
        nkey = grey.tobytes()
        if key == self._edges and nkey == self._nodes:
            return
        rec = self.rec
        rec.set_time(TIMELINE, duration=s.t)
        if nkey != self._nodes:
            col = colours(n).copy()
            col[grey] = GREY
            rec.log("/graph", rr.GraphNodes(node_ids=list(layout.ids), labels=list(layout.ids), colors=col))
            self._nodes = nkey
        if key != self._edges:
            edges = [(layout.ids[a], layout.ids[b]) for a, b in pairs.tolist()]
            rec.log("/graph", rr.GraphEdges(edges=edges, graph_type="undirected"))
            self._edges = key

    def _log_events(self, t_now: float) -> None:
        while self._next_event < len(self.events) and self.events[self._next_event].t_s <= t_now + 1e-12:
            ev = self.events[self._next_event]
            self.rec.set_time(TIMELINE, duration=ev.t_s)
            self.rec.log("/events", rr.TextLog(ev.text, level=ev.level))
            self._next_event += 1


def make(plan: RunPlan, out: Path, recording_id: str, grpc_url: str | None = None, wall: bool = False) -> Dashboard:
    """A dashboard that saves the whole run to out/recording.rrd and, given a viewer's gRPC url, streams to it."""
    rec = rr.RecordingStream(APP_ID, recording_id=recording_id)
    file_sink = rr.FileSink(str(out / RECORDING))
    if grpc_url is None:
        rec.set_sinks(file_sink)
    else:
        rec.set_sinks(rr.GrpcSink(grpc_url), file_sink)
    return Dashboard(plan, rec, wall=wall)


def entities(grid: bool, realtime: bool = False) -> Sequence[str]:
    """The entity paths a recording of a run has (a test checks each)."""
    base = ["/x1/agents", "/x1/ref", "/rho/agents", "/graph", "/events"]
    base += ["/pilot/v", "/pilot/ref", "/pilot/band", "/pilot/vt", "/dq/agents", "/vn/agents"] if grid else []
    return base + (["/deadline/miss_pct", "/deadline/misses", "/latency/sp", "/latency/meas", "/latency/state"]
                   if realtime else [])


def read(path: Path) -> dict[str, dict[str, list[object]]]:
    """A saved recording's temporal rows by entity: {entity: {"t": [s, ...], component: [value, ...]}}
    (static rows under "static"), for tests and reports."""
    import rerun.chunk as rrc

    out: dict[str, dict[str, list[object]]] = {}
    for chunk in rrc.RrdReader(str(path)).store().stream():
        d = chunk.to_record_batch().to_pydict()
        ent = out.setdefault(chunk.entity_path, {})
        times = d.pop(TIMELINE, None)
        d.pop("rerun.controls.RowId", None)
        d.pop("log_time", None)
        d.pop(WALL, None)
        if times is None:
            for k, v in d.items():
                ent.setdefault("static:" + k, []).extend(v)
            continue
        ent.setdefault("t", []).extend(t.total_seconds() for t in times)
        n = len(times)
        for k in set(ent) - {"t"} - {c for c in ent if c.startswith("static:")} - set(d):
            ent[k].extend([None] * n)  # a component this chunk does not have
        for k, v in d.items():
            col = ent.setdefault(k, [None] * (len(ent["t"]) - n))
            col.extend(v)
    return out
