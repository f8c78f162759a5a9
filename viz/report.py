"""`voltswarm report RUN_DIR`: a run's figures as PNG files, like the paper's Figs. 3–10, and a Markdown summary.

Reads RUN_DIR/summary.json and RUN_DIR/trace.csv, of either engine, of a complete run or of the part an
interrupted one recorded, and writes into --out (default RUN_DIR/report):

- pilot.png (grid): the pilot-bus voltage with V_ref and its settling band, and each IIDG's terminal
  voltage where the trace has it (pu);
- reactive.png (grid): each IIDG's injected reactive power Q = Q(0) + ΔQ, and its ΔQ (Mvar);
- x1.png: x1 = ΔQ/α per agent with the reference the pinned agents track (pu);
- rho.png: each agent's adaptive gain ρ;
- links.png: each link of the communication graph, up or down, over time;
- report.md: the run, its metrics, every expectation's result, the scenario's events, the agents at the end,
  the packet counts and (swarm) the timing, with the figures.

Every figure marks the scenario's events (dotted lines) and draws an agent in the same colour as the
dashboard does. Exit 0, 2 on bad input (a missing or malformed file, named with what to do).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import textwrap
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from voltswarm.errors import InputError
from voltswarm.results.summary import Metrics, markdown_table, number

F64 = NDArray[np.float64]
FIG_SIZE = (8.0, 4.2)  # in
DPI = 120
LEGEND_MAX = 16  # agents named in a legend; beyond, the colours alone
EVENTS_LABELLED_MAX = 12


@dataclass(frozen=True)
class Trace:
    """trace.csv as arrays: t (s) and each column by name ((rows,), NaN where the cell is empty)."""

    t: F64
    columns: dict[str, F64]
    ids: tuple[str, ...]
    links: tuple[tuple[str, str], ...]

    def agent(self, what: str, unit: str = "") -> F64:
        """(rows, N) of a per-agent column: what = x1, x2, rho, dq, vn or vt (unit: "_mvar", "_pu")."""
        cols = [self.columns.get(f"{what}_{a}{unit}") for a in self.ids]
        if any(c is None for c in cols):
            return np.full((self.t.size, len(self.ids)), np.nan)
        return np.stack([c for c in cols if c is not None], axis=1)

    def has(self, name: str) -> bool:
        c = self.columns.get(name)
        return c is not None and bool(np.isfinite(c).any())


def read_trace(path: Path, ids: tuple[str, ...] = ()) -> Trace:
    """Read a trace.csv (docs/reference/output.md); `ids` the agents in order (from summary.json), else from
    the header."""
    if not path.is_file():
        raise InputError(str(path), "no such file; give the directory of a run (its --out), which holds trace.csv")
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            reader = csv.reader(fh)
            names = next(reader, [])
            rows = [[float(v) if v != "" else math.nan for v in row] for row in reader if row]
    except (ValueError, csv.Error, UnicodeDecodeError) as exc:
        raise InputError(str(path), f"not a trace.csv of voltswarm ({str(exc).splitlines()[0]}); run the scenario "
                          "again to write it") from None
    if any(len(r) != len(names) for r in rows):
        raise InputError(str(path), "a row has not as many values as the header: not a whole trace.csv of voltswarm "
                          "(run the scenario again to write it)")
    if names[:3] != ["t", "v_pilot_pu", "dq_ref"]:
        raise InputError(str(path), f"its header starts {', '.join(names[:3])}, not t, v_pilot_pu, dq_ref: not a "
                          "trace.csv of voltswarm")
    if not rows:
        raise InputError(str(path), "has a header but no sample: the run stopped before its first trace row")
    found = tuple(n[3:] for n in names if n.startswith("x1_"))
    ids = ids or found
    missing = [f"x1_{a}" for a in ids if f"x1_{a}" not in names]
    if missing:
        raise InputError(str(path), f"has no column {missing[0]} of the run's agents: it belongs to another run")
    links = []
    known = set(ids)
    for n in names:
        if n.startswith("link_"):  # link_<a>_<b>; an id may hold '_', so try every split (not every pair of ids)
            rest = n[5:]
            pair = next(((rest[:i], rest[i + 1:]) for i, c in enumerate(rest)
                         if c == "_" and rest[:i] in known and rest[i + 1:] in known), None)
            if pair is None:
                raise InputError(str(path), f"column {n} names no link between the run's agents")
            links.append(pair)
    table = np.array(rows, dtype=np.float64).reshape(len(rows), len(names))
    cols = {n: table[:, i] for i, n in enumerate(names)}
    return Trace(cols["t"], cols, tuple(ids), tuple(links))


def read_summary(path: Path) -> dict[str, Any]:
    """summary.json as written by a run."""
    if not path.is_file():
        raise InputError(str(path), "no such file; give the directory of a run (its --out), which holds summary.json")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(str(path), f"not valid JSON ({exc}); run the scenario again to write it") from None
    need = ("scenario", "metrics", "expect", "agents", "stop")
    if not isinstance(data, dict) or any(k not in data for k in need):
        raise InputError(str(path), f"not a voltswarm summary.json (it needs {', '.join(need)})")
    return data


# -- figures ------------------------------------------------------------------------------------------


def _colours(n: int) -> NDArray[np.float64]:
    from voltswarm.viz.dashboard import colours

    out: NDArray[np.float64] = colours(n) / 255.0
    return out


def _events(ax: Any, events: list[dict[str, Any]], t_end: float) -> None:
    """A dotted line at each event, numbered at its top when there are few (`_caption` says what they are)."""
    shown = [e for e in events if 0 <= e["t_s"] <= t_end]
    labels: dict[float, list[str]] = {}  # events at one instant share one line and one label ("2,3")
    for j, e in enumerate(shown, 1):
        labels.setdefault(float(e["t_s"]), []).append(str(j))
    near = 0.012 * t_end  # labels closer than this in time are staggered upwards, so that none covers another
    last_t, level = -math.inf, 0
    for t, nums in sorted(labels.items()):
        ax.axvline(t, color="0.45", linestyle=":", linewidth=0.8, zorder=0)
        if len(shown) <= EVENTS_LABELLED_MAX:
            level = level + 1 if t - last_t < near else 0
            last_t = t
            ax.annotate(",".join(nums), (t, 1.0), xycoords=("data", "axes fraction"), fontsize=6, va="bottom",
                        ha="center", color="0.3", xytext=(0, 1 + 7 * level), textcoords="offset points")


def _caption(fig: Any, events: list[dict[str, Any]], t_end: float) -> None:
    """The numbered events under the figure, leaving room for them."""
    shown = [e for e in events if 0 <= e["t_s"] <= t_end]
    if not shown or len(shown) > EVENTS_LABELLED_MAX:
        fig.tight_layout()
        return
    text = textwrap.fill("   ".join(f"{j} ({e['t_s']:g} s) {e['text']}" for j, e in enumerate(shown, 1)), 150)
    lines = text.count("\n") + 1
    h = (0.16 * lines + 0.1) / fig.get_size_inches()[1]
    fig.tight_layout(rect=(0, h, 1, 1))
    fig.text(0.01, 0.01, text, fontsize=6.5, color="0.25", va="bottom", ha="left")


def _per_agent(ax: Any, t: F64, y: F64, ids: tuple[str, ...], label: str = "{}", width: float = 1.0) -> None:
    cs = _colours(len(ids))
    for i, a in enumerate(ids):
        ax.plot(t, y[:, i], color=cs[i], linewidth=width, label=label.format(a) if len(ids) <= LEGEND_MAX else None)


def _finish(fig: Any, ax: Any, path: Path, title: str, ylabel: str, events: list[dict[str, Any]], t_end: float,
            legend: bool = True, grid: bool = True) -> None:
    ax.set_title(title, fontsize=10)
    ax.set_xlabel("time (s)")
    ax.set_ylabel(ylabel)
    ax.set_xlim(0.0, t_end)
    fmt = ax.yaxis.get_major_formatter()
    if hasattr(fmt, "set_useOffset"):  # a plain number axis: ρ ≈ 10.0017 reads as such, not as 0.0017 under "+1e1"
        fmt.set_useOffset(False)
    if grid:
        ax.grid(True, alpha=0.3)
    _events(ax, events, t_end)
    if legend and ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, ncol=4, loc="best")
    _caption(fig, events, t_end)
    fig.savefig(path, dpi=DPI)


def _pilot(plt: Any, tr: Trace, s: dict[str, Any], out: Path, events: list[dict[str, Any]]) -> Path:
    m = s["metrics"]
    v_ref, band = m.get("v_ref_pu"), m.get("band_pct")
    fig, ax = plt.subplots(figsize=FIG_SIZE)
    t_end = float(tr.t[-1])
    if v_ref is not None:
        ax.axhline(v_ref, color="k", linestyle="--", linewidth=0.9, label="V_ref")
        if band is not None:
            ax.axhspan(v_ref * (1 - band / 100), v_ref * (1 + band / 100), color="0.85", zorder=0,
                       label=f"±{band:g} % band")
    vt = tr.agent("vt", "_pu")
    if np.isfinite(vt).any():
        _per_agent(ax, tr.t, vt, tr.ids, "IIDG {} terminal", width=0.7)
    ax.plot(tr.t, tr.columns["v_pilot_pu"], color="k", linewidth=1.4, label="pilot bus")
    if v_ref is not None:  # the load step's first instants can lie far out: keep the regulation in view
        ax.set_ylim(0.95 * v_ref, 1.05 * v_ref)
    path = out / "pilot.png"
    what = "pilot-bus and IIDG terminal voltages" if np.isfinite(vt).any() else "pilot-bus voltage"
    _finish(fig, ax, path, f"{s['scenario']}: {what}", "voltage (pu)", events, t_end)
    plt.close(fig)
    return path


def _reactive(plt: Any, tr: Trace, s: dict[str, Any], out: Path, events: list[dict[str, Any]]) -> Path:
    dq = tr.agent("dq", "_mvar")
    q0 = np.array([(s["agents"].get(a) or {}).get("q0_mvar") for a in tr.ids], dtype=object)
    known = all(v is not None for v in q0)
    fig, axes = plt.subplots(2 if known else 1, 1, figsize=(FIG_SIZE[0], FIG_SIZE[1] * (1.8 if known else 1)),
                             sharex=True, squeeze=False)
    t_end = float(tr.t[-1])
    if known:
        _per_agent(axes[0, 0], tr.t, dq + q0.astype(np.float64), tr.ids, "IIDG {}")
        axes[0, 0].set_title(f"{s['scenario']}: injected reactive power Q", fontsize=10)
        axes[0, 0].set_ylabel("Q (Mvar)")
        axes[0, 0].grid(True, alpha=0.3)
        axes[0, 0].legend(fontsize=7, ncol=4, loc="best")
        _events(axes[0, 0], events, t_end)
    ax = axes[-1, 0]
    _per_agent(ax, tr.t, dq, tr.ids, "IIDG {}")
    path = out / "reactive.png"
    _finish(fig, ax, path, "ΔQ = Q − Q(0) per IIDG", "ΔQ (Mvar)", events, t_end, legend=not known)
    plt.close(fig)
    return path


def _x1(plt: Any, tr: Trace, s: dict[str, Any], out: Path, events: list[dict[str, Any]]) -> Path:
    fig, ax = plt.subplots(figsize=FIG_SIZE)
    _per_agent(ax, tr.t, tr.agent("x1"), tr.ids, "agent {}")
    ax.plot(tr.t, tr.columns["dq_ref"], color="k", linestyle="--", linewidth=1.0, label="reference")
    path = out / "x1.png"
    _finish(fig, ax, path, f"{s['scenario']}: x1 = ΔQ/α per agent", "x1 (pu)", events, float(tr.t[-1]))
    plt.close(fig)
    return path


def _rho(plt: Any, tr: Trace, s: dict[str, Any], out: Path, events: list[dict[str, Any]]) -> Path:
    fig, ax = plt.subplots(figsize=FIG_SIZE)
    rho = tr.agent("rho")
    _per_agent(ax, tr.t, rho, tr.ids, "agent {}")
    finite = rho[np.isfinite(rho)]
    if finite.size and finite.min() > 0 and finite.max() / finite.min() > 100:
        ax.set_yscale("log")
    path = out / "rho.png"
    _finish(fig, ax, path, f"{s['scenario']}: adaptive gain ρ per agent ({s.get('law', '')})", "ρ", events,
            float(tr.t[-1]))
    plt.close(fig)
    return path


def _links(plt: Any, tr: Trace, s: dict[str, Any], out: Path, events: list[dict[str, Any]]) -> Path:
    up = np.stack([tr.columns[f"link_{a}_{b}"] for a, b in tr.links])  # (links, rows)
    fig, ax = plt.subplots(figsize=(FIG_SIZE[0], max(2.0, min(8.0, 0.9 + 0.25 * len(tr.links)))))
    t = tr.t
    edges = np.concatenate([t[:1], (t[1:] + t[:-1]) / 2, t[-1:]]) if t.size > 1 else np.array([t[0], t[0] + 1e-3])
    ax.pcolormesh(edges, np.arange(len(tr.links) + 1), np.nan_to_num(up, nan=0.5), cmap="RdYlGn", vmin=0, vmax=1,
                  shading="flat")
    if len(tr.links) <= 40:
        ax.set_yticks(np.arange(len(tr.links)) + 0.5, [f"{a}–{b}" for a, b in tr.links], fontsize=7)
    else:
        ax.set_ylabel(f"{len(tr.links)} links")
    path = out / "links.png"
    _finish(fig, ax, path, f"{s['scenario']}: communication links (green up, red down)", "link" if len(tr.links) <= 40
            else f"{len(tr.links)} links", events, float(t[-1]), legend=False, grid=False)
    plt.close(fig)
    return path


def figures(tr: Trace, s: dict[str, Any], out: Path) -> list[Path]:
    """Every figure the run has data for, written into `out`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    events = list(s.get("events") or [])
    made = []
    if tr.has("v_pilot_pu"):
        made += [_pilot(plt, tr, s, out, events), _reactive(plt, tr, s, out, events)]
    made += [_x1(plt, tr, s, out, events), _rho(plt, tr, s, out, events)]
    if tr.links:
        made.append(_links(plt, tr, s, out, events))
    return made


# -- Markdown -----------------------------------------------------------------------------------------


def _cell(v: Any, unit: str = "") -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float) and not math.isfinite(v):
        return "∞"
    if isinstance(v, list):
        return " … ".join(_cell(x, unit) for x in v)
    if isinstance(v, dict):
        return ", ".join(f"{k} {_cell(x, unit)}" for k, x in v.items())
    return number(v, "" if unit == "–" else unit)


def markdown(s: dict[str, Any], tr: Trace, figs: list[Path]) -> str:
    """report.md: everything in summary.json a reader needs first, and the figures."""
    m = s["metrics"]
    verdict = ("every expectation held" if s.get("completed") and all(e.get("passed") for e in s["expect"])
               else "an expectation failed" if any(e.get("passed") is False for e in s["expect"])
               else f"the run did not complete (stop: {s['stop']})")
    lines = [f"# {s['scenario']}", "",
             f"{s.get('source', '')}: law {s.get('law')}, seed {s.get('seed')}, {s.get('engine')} engine, "
             f"{s.get('clock')} clock; {_cell(s.get('sim_s'), 's')} simulated of {_cell(s.get('planned_s'), 's')} "
             f"(stop: {s['stop']}{', ' + s['error'] if s.get('error') else ''}) in {_cell(s.get('wall_s'), 's')} "
             f"of wall time. **Verdict: {verdict}.**", ""]
    if not s.get("completed"):
        lines += [f"The trace ends at {_cell(float(tr.t[-1]), 's')}: the figures and the metrics show the part "
                  "that was recorded; the expectations it cannot decide are not judged.", ""]
    lines += ["## Metrics", ""]
    lines += markdown_table(["metric", "value"], [[k, _cell(v, Metrics.unit(k) if k in Metrics.__dataclass_fields__ else "")]
                                          for k, v in m.items()])
    lines += ["", "## Expectations", ""]
    lines += markdown_table(["", "expectation", "result"],
                    [[{"passed": "pass", "failed": "**FAIL**"}.get(e.get("status"), e.get("status", "")),
                      e["name"], e.get("text", "")] for e in s["expect"]]) if s["expect"] else ["(none)"]
    if s.get("events"):
        lines += ["", "## Events", ""]
        lines += markdown_table(["t (s)", "event"], [[f"{e['t_s']:g}", e["text"]] for e in s["events"]])
    if s["agents"]:
        lines += ["", "## Agents at the end", ""]
        rows = [[a, _cell(v.get("rho_final")), _cell(v.get("x1_final")), _cell(v.get("q0_mvar")),
                 _cell(v.get("dq_final_mvar")), _cell(v.get("alive")), _cell(v.get("in_consensus"))]
                for a, v in s["agents"].items()]
        lines += markdown_table(["agent", "ρ", "x1 (pu)", "Q(0) (Mvar)", "ΔQ (Mvar)", "alive", "in consensus"], rows)
    c = s.get("comm") or {}
    if c:
        lines += ["", "## Communication", "",
                  f"{c.get('sent', 0)} packets sent, {c.get('delivered', 0)} delivered, {c.get('dropped', 0)} "
                  f"dropped, {c.get('rejected', 0)} rejected" + (f" ({_cell(c['rejected_by'])})"
                                                                 if c.get("rejected_by") else "") + "."]
    tm = s.get("timing")
    if tm and s.get("clock") == "lockstep":  # no deadline in lockstep: steps wait for every message
        lines += ["", "## Timing", "", f"{tm.get('steps')} steps in lockstep (no deadlines: each step waits for every "
                  "message it needs)."]
    elif tm:
        lat = ", ".join(f"{k} {_cell(v.get('median_us'), 'µs')} median, {_cell(v.get('p99_us'), 'µs')} p99"
                        for k, v in (tm.get("latency_us") or {}).items() if v.get("n"))
        lines += ["", "## Timing", "",
                  f"{tm.get('steps')} steps; {tm.get('deadline_misses')} deadline misses "
                  f"({_cell(tm.get('deadline_miss_pct'), '%')} of agent-steps); latencies: {lat or 'none timed'}."]
    lines += ["", "## Figures", ""]
    lines += [f"![{p.stem}]({p.name})" for p in figs]
    return "\n".join(lines) + "\n"


def report(run_dir: Path, out: Path | None = None) -> list[Path]:
    """Write the figures and report.md of the run in `run_dir` into `out` (default run_dir/report); the paths."""
    s = read_summary(run_dir / "summary.json")
    tr = read_trace(run_dir / "trace.csv", tuple(s["agents"]) if s["agents"] else ())
    out = out or run_dir / "report"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(str(out), f"cannot create the output directory ({exc.strerror}); choose another with --out") \
            from None
    figs = figures(tr, s, out)
    md = out / "report.md"
    md.write_text(markdown(s, tr, figs), encoding="utf-8")
    return [*figs, md]


def build_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument("run_dir", metavar="RUN_DIR", type=Path, help="a run directory (summary.json and trace.csv)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR", help="where the files go (default RUN_DIR/report)")


def main(args: argparse.Namespace) -> int:
    for p in report(args.run_dir, args.out):
        print(p)
    return 0


