"""Compare controllers across scenarios: every scenario under every variant and seed, one table and two figures.

    voltswarm compare SCENARIO... [--laws paper,safeguarded,fixed,dapi,droop] [--vary KEY=V1,V2 ...]
                      [--seeds N] [--set KEY=VALUE ...] [--out DIR] [--wide] [--markdown] [--json]

A variant is one combination of the --laws and --vary values (their cartesian product, as in `voltswarm
margin`); without either, each scenario as it is. Every scenario runs under every variant on the in-process
engine, with seeds 0 … N−1 when --seeds N is given (else with the scenario's own seed), in parallel, one
process per core. Each run writes its summary.json and trace.csv in DIR/<scenario>/<variant>/seed-<k>/, as
`voltswarm run` would; DIR/compare.md (the table), DIR/compare.json (every number, with each run's), and
two figures: DIR/compare.png (the metrics, one bar per variant, whiskers from the smallest to the largest
seed) and DIR/compare-traces.png (the pilot voltage, or the agents' mean x1 on the double integrator, of
seed 0 under each variant). The table gives, per scenario and variant: the expectations' verdict (with
seeds, in how many runs they all held), settling, the error at the end (grid: the pilot's; double
integrator: the largest agent's), the sharing spread, the overshoot and the largest ρ, each as the mean ±
the standard deviation over the seeds (the metrics' definitions: docs/reference/output.md); --wide prints
it as one row per scenario and a column per variant. Exit 0 when
every run completed (whatever its verdict), 2 on bad input, 3 when a run could not complete.
"""

from __future__ import annotations

import argparse
import json
import math
import re
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from voltswarm import lawplugins, provenance
from voltswarm.analysis import workers
from voltswarm.analysis.margin import combinations
from voltswarm.errors import InputError, RunError, ScenarioError
from voltswarm.results.summary import markdown_table

# (metric in summary.json, column heading); the error column takes v_pilot_error_pct on the grid
COLUMNS = (("settling_s", "settling (s)"), ("error_pct", "error at the end (%)"),
           ("sharing_spread_pct", "spread (%)"), ("overshoot_pct", "overshoot (%)"), ("rho_max", "max ρ"))


@dataclass(frozen=True)
class Run:
    """One run reduced to what the table needs: passed (None: it did not complete), the first failed
    expectation (kind, value, unit) and the metrics of its summary.json."""

    scenario: str
    variant: tuple[str, ...]
    seed: int | None
    out: str
    passed: bool | None
    failed: str | None
    kind: str | None
    value: float | None
    unit: str
    stop: str
    grid: bool
    metrics: dict[str, Any]

    def metric(self, name: str) -> float | None:
        if name == "error_pct":
            name = "v_pilot_error_pct" if self.grid else "final_error_pct"
        v = self.metrics.get(name)
        return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else None

    def verdict(self) -> str:
        if self.passed:
            return "pass"
        if self.passed is None:
            return f"did not complete ({self.stop})"
        v = f" {self.value:.3g}{' ' if self.unit and self.unit != '%' else ''}{self.unit}" if self.value is not None else ""
        return f"**fail** ({self.kind}{v})"


def run_one(path: Path, variant: tuple[str, ...], base: tuple[str, ...], seed: int | None, out: Path) -> Run:
    """One run on the in-process engine, its files written into `out`."""
    from voltswarm.engines import ENGINES, RunControl
    from voltswarm.results.sinks import RunRecorder
    from voltswarm.scenario.plan import load_plan

    overrides = (*base, *variant, *((f"scenario.seed={seed}",) if seed is not None else ()))
    plan = load_plan(path, overrides)
    out.mkdir(parents=True, exist_ok=True)
    s = ENGINES["inprocess"].run(plan, [RunRecorder(out)], RunControl(), "lockstep")
    i = next((i for i, e in enumerate(s.expect) if not e.passed), None)  # the first failed, in the plan's order
    failed = None if i is None else s.expect[i]
    value = failed.value if failed is not None and isinstance(failed.value, int | float) else None
    passed = (failed is None) if s.completed else None
    kind = failed.kind if failed else None
    if i is not None and kind == "metric":  # name the metric, and say when it has no value (never settled)
        kind = plan.expect[i].metric + ("" if value is not None else " none")
    return Run(path.stem, variant, seed, str(out), passed, failed.name if failed else None,
               kind, float(value) if value is not None else None,
               failed.unit if failed else "", s.stop, plan.grid is not None, s.to_json()["metrics"])


@dataclass(frozen=True)
class Stat:
    """A metric over the seeds: the runs that have it (n of runs), mean, standard deviation (n − 1; 0 for
    one), smallest and largest."""

    n: int
    runs: int
    mean: float | None
    sd: float | None
    min: float | None
    max: float | None

    @staticmethod
    def of(values: list[float | None]) -> Stat:
        xs = np.array([v for v in values if v is not None], dtype=np.float64)
        if xs.size == 0:
            return Stat(0, len(values), None, None, None, None)
        if xs.min() == xs.max():  # equal runs (a deterministic scenario): exactly that value, no rounding
            return Stat(int(xs.size), len(values), float(xs[0]), 0.0, float(xs[0]), float(xs[0]))
        with np.errstate(invalid="ignore", over="ignore"):
            sd = float(np.std(xs, ddof=1))
        return Stat(int(xs.size), len(values), float(np.mean(xs)), sd, float(xs.min()), float(xs.max()))

    def text(self, never: str = "") -> str:
        """mean ± sd, 3 significant digits; `never`: what a run without the metric means (settling: never)."""
        if self.mean is None:
            return never or "–"
        out = f"{self.mean:.3g}" if self.runs == 1 else f"{self.mean:.3g} ± {self.sd:.2g}"
        if self.n < self.runs and never:
            out += f" ({never} in {self.runs - self.n} of {self.runs})"
        return out


@dataclass(frozen=True)
class Row:
    """One scenario under one variant, over its seeds."""

    scenario: str
    variant: tuple[str, ...]
    runs: tuple[Run, ...]
    stats: dict[str, Stat]

    @property
    def label(self) -> str:
        return variant_label(self.variant)

    def verdict(self) -> str:
        if len(self.runs) == 1:
            return self.runs[0].verdict()
        ok = sum(1 for r in self.runs if r.passed)
        kinds = sorted({r.kind or "" for r in self.runs if r.passed is False})
        bad = sum(1 for r in self.runs if r.passed is None)
        text = f"{ok}/{len(self.runs)} pass"
        if kinds:
            text += f" (fail: {', '.join(kinds)})"
        return text + (f", {bad} did not complete" if bad else "")

    def cells(self) -> list[str]:
        return [self.scenario, self.label, self.verdict(),
                *(self.stats[m].text("never" if m == "settling_s" else "") for m, _ in COLUMNS)]


def variant_label(variant: tuple[str, ...]) -> str:
    """How a variant is named in the table and the figures: a law by its name, other overrides as KEY=VALUE."""
    names = [o.partition("=")[2] if o.startswith("controller.law=") else o for o in variant]
    return ", ".join(names) if names else "(as the scenario is)"


def variant_dir(variant: tuple[str, ...]) -> str:
    """A directory name for a variant: its overrides, characters a path cannot hold replaced."""
    return re.sub(r"[^A-Za-z0-9._=,+-]", "_", ",".join(variant)) if variant else "as-is"


def rows_of(runs: list[Run]) -> list[Row]:
    groups: dict[tuple[str, tuple[str, ...]], list[Run]] = {}
    for r in runs:
        groups.setdefault((r.scenario, r.variant), []).append(r)
    return [Row(s, v, tuple(rs), {m: Stat.of([r.metric(m) for r in rs]) for m, _ in COLUMNS})
            for (s, v), rs in groups.items()]


def long(rows: list[Row]) -> tuple[list[str], list[list[str]]]:
    """One row per scenario and variant, a column per metric."""
    return ["scenario", "variant", "verdict", *(h for _, h in COLUMNS)], [r.cells() for r in rows]


def markdown(rows: list[Row]) -> str:
    note = ("Mean ± standard deviation over the seeds; error at the end: the pilot voltage's (grid) or the largest "
            "agent's (double integrator); definitions in docs/reference/output.md.")
    return "\n".join([note, "", *markdown_table(*long(rows))]) + "\n"


def wide(rows: list[Row]) -> tuple[list[str], list[list[str]]]:
    """One row per scenario, one column per variant; a cell is the settling time when every run of it passed,
    else its verdict."""
    variants = list(dict.fromkeys(r.variant for r in rows))
    by = {(r.scenario, r.variant): r for r in rows}
    out = []
    for sc in dict.fromkeys(r.scenario for r in rows):
        cells = [sc]
        for v in variants:
            r = by.get((sc, v))
            ok = r is not None and all(x.passed for x in r.runs)
            cells.append("–" if r is None else f"{r.stats['settling_s'].text('never')} s" if ok else r.verdict())
        out.append(cells)
    return ["scenario", *map(variant_label, variants)], out


def markdown_wide(rows: list[Row]) -> str:
    return "\n".join(markdown_table(*wide(rows))) + "\n"


def text_table(rows: list[Row], by_variant: bool = False) -> str:
    head, body = wide(rows) if by_variant else long(rows)
    table = [head, *([c.replace("**", "") for c in r] for r in body)]
    widths = [max(len(r[j]) for r in table) for j in range(len(head))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in table) + "\n"


# -- figures ------------------------------------------------------------------------------------------


def metrics_figure(rows: list[Row], path: Path) -> None:
    """One panel per metric, a group of bars per scenario, one bar per variant (whiskers: min to max)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenarios = list(dict.fromkeys(r.scenario for r in rows))
    variants = list(dict.fromkeys(r.variant for r in rows))
    by = {(r.scenario, r.variant): r for r in rows}
    fig, axes = plt.subplots(len(COLUMNS), 1, figsize=(max(7.0, 1.1 * len(scenarios) * max(1, len(variants)) / 2 + 3),
                                                      2.2 * len(COLUMNS)), sharex=True, squeeze=False)
    width = 0.8 / len(variants)
    x = np.arange(len(scenarios))
    cmap = plt.get_cmap("tab10")
    for ax, (m, head) in zip(axes[:, 0], COLUMNS, strict=True):
        top = []
        for j, v in enumerate(variants):
            st = [by[(s, v)].stats[m] if (s, v) in by else None for s in scenarios]
            mean = np.array([s.mean if s and s.mean is not None else np.nan for s in st])
            lo = np.array([s.mean - s.min if s and s.mean is not None and s.min is not None else 0 for s in st])
            hi = np.array([s.max - s.mean if s and s.mean is not None and s.max is not None else 0 for s in st])
            at = x + (j - (len(variants) - 1) / 2) * width
            ax.bar(at, np.nan_to_num(mean, posinf=0), width,
                   yerr=np.maximum(np.vstack([lo, hi]), 0.0) if any(s and s.runs > 1 for s in st) else None, capsize=2,
                   color=cmap(j % 10), label=variant_label(v) if ax is axes[0, 0] else None)
            for xi, stat in zip(at, st, strict=True):
                if m == "settling_s" and stat is not None and stat.n < stat.runs:
                    ax.annotate("never" if stat.n == 0 else f"never ×{stat.runs - stat.n}", (xi, 0), rotation=90,
                                fontsize=6, ha="center", va="bottom", xytext=(0, 2), textcoords="offset points")
            top += [float(v) for v in mean[np.isfinite(mean)]]
        ax.set_ylabel(head, fontsize=8)
        ax.grid(True, axis="y", alpha=0.3)
        if m == "rho_max" and top and min(top) > 0 and max(top) / min(top) > 1000:  # a diverged run's ρ
            ax.set_yscale("log")
    axes[-1, 0].set_xticks(x, scenarios, rotation=30, ha="right", fontsize=8)
    _legend_on_top(fig, axes[0, 0], len(variants), "mean over the seeds, whiskers from the smallest to the largest")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _legend_on_top(fig: Any, ax: Any, n: int, note: str) -> None:
    handles, labels = ax.get_legend_handles_labels()
    rows = math.ceil(len(labels) / 5)
    top = 1 - (0.3 + 0.18 * rows) / fig.get_size_inches()[1]
    fig.legend(handles, labels, loc="upper center", ncol=min(5, max(1, n)), fontsize=7, frameon=False,
               title=note, title_fontsize=7)
    fig.tight_layout(rect=(0, 0, 1, top))


def traces_figure(rows: list[Row], path: Path) -> None:
    """Per scenario, the pilot voltage (grid) or the mean x1 of the agents (double integrator) of its first seed,
    one line per variant."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from voltswarm.viz.report import read_trace

    scenarios = list(dict.fromkeys(r.scenario for r in rows))
    variants = list(dict.fromkeys(r.variant for r in rows))
    cols = min(3, len(scenarios))
    nrows = math.ceil(len(scenarios) / cols)
    fig, axes = plt.subplots(nrows, cols, figsize=(4.2 * cols, 2.8 * nrows), squeeze=False)
    cmap = plt.get_cmap("tab10")
    by = {(r.scenario, r.variant): r for r in rows}
    for ax, sc in zip(axes.flat, scenarios, strict=False):
        grid, v_ref = False, None
        for j, v in enumerate(variants):
            if (sc, v) not in by:
                continue
            run = by[(sc, v)].runs[0]
            tr = read_trace(Path(run.out) / "trace.csv")
            grid, v_ref = run.grid, run.metrics.get("v_ref_pu")
            y = tr.columns["v_pilot_pu"] if grid else np.nanmean(tr.agent("x1"), axis=1)
            ax.plot(tr.t, y, color=cmap(j % 10), linewidth=1.0, label=variant_label(v))
            if not grid and j == 0:
                ax.plot(tr.t, tr.columns["dq_ref"], color="k", linestyle="--", linewidth=0.8, label="reference")
        if grid and v_ref is not None:
            ax.axhline(v_ref, color="k", linestyle="--", linewidth=0.8)
            ax.set_ylim(0.95 * v_ref, 1.05 * v_ref)
        ax.set_title(sc, fontsize=9)
        ax.set_ylabel("pilot voltage (pu)" if grid else "mean x1 (pu)", fontsize=8)
        ax.set_xlabel("time (s)", fontsize=8)
        ax.grid(True, alpha=0.3)
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(scenarios):]:
        ax.set_visible(False)
    _legend_on_top(fig, axes[0, 0], len(variants), "first seed; dashed: V_ref (grid) or the reference")
    fig.savefig(path, dpi=110)
    plt.close(fig)


# -- the command --------------------------------------------------------------------------------------


def build_parser(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    p.add_argument("scenarios", metavar="SCENARIO", type=Path, nargs="+", help="scenario .toml files")
    p.add_argument("--laws", metavar="L1,L2", help="run each scenario under each of these laws (names `voltswarm laws` "
                   "lists, or package.module:Class; a law other than the scenario's gets only the parameters given "
                   "by --set controller.params.KEY=V)")
    p.add_argument("--vary", action="append", default=[], metavar="KEY=V1,V2",
                   help="run each scenario with each of these values (repeatable: every combination)")
    p.add_argument("--seeds", type=int, default=None, metavar="N",
                   help="run every variant with seeds 0 … N−1 (default: once, with the scenario's seed)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario key in every run (repeatable)")
    p.add_argument("--out", type=Path, default=Path("runs") / "compare", metavar="DIR",
                   help="where the runs, compare.md, compare.json and the figures go (default runs/compare)")
    p.add_argument("--wide", action="store_true", help="print one row per scenario and one column per variant (a "
                   "cell: the settling time when every run passed, else the verdict)")
    p.add_argument("--markdown", action="store_true", help="print the table in Markdown")
    p.add_argument("--json", action="store_true", help="print compare.json")
    return p


def _variants(args: argparse.Namespace) -> list[tuple[str, ...]]:
    vary = list(args.vary)
    if args.laws is not None:
        laws = [x.strip() for x in args.laws.split(",") if x.strip()]
        if not laws:
            raise InputError("--laws", f"{args.laws!r}: give some of {', '.join(lawplugins.names())}, separated by "
                             "commas")
        for x in laws:
            if not lawplugins.is_class_spec(x):  # a module:Class is found (or not) with its scenario's folder
                try:
                    lawplugins.find(x)
                except lawplugins.PluginError as exc:
                    raise InputError("--laws", str(exc)) from None
        if any(v.partition("=")[0].strip() == "controller.law" for v in vary):
            raise InputError("--laws", "--vary controller.law=... says the same: give the laws once")
        vary.insert(0, "controller.law=" + ",".join(laws))
    if args.seeds is not None and not 1 <= args.seeds <= 1000:
        raise InputError("--seeds", f"{args.seeds}: give a number of seeds from 1 to 1000")
    if any(o.partition("=")[0].strip() == "scenario.seed" for o in args.overrides) and args.seeds is not None:
        raise InputError("--seeds", "--set scenario.seed=... and --seeds both choose the seed: give one of them")
    return combinations(vary)


def main(args: argparse.Namespace) -> int:
    import sys

    from voltswarm.results.sinks import write_json
    from voltswarm.scenario.plan import load_plan

    variants = _variants(args)
    base = tuple(args.overrides)
    seeds: list[int | None] = list(range(args.seeds)) if args.seeds is not None else [None]
    jobs = []
    for path in args.scenarios:  # bad input is reported before anything runs
        for v in variants:
            if load_plan(path, [*base, *v]).faults:
                raise ScenarioError(str(path), "compare runs on the in-process engine, which does not run "
                                    "[[faults]]; remove them (--set faults=[]) or leave the scenario out")
            for seed in seeds:
                where = args.out / path.stem / variant_dir(v) / (f"seed-{seed}" if seed is not None else "run")
                jobs.append((path, v, base, seed, where))
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError("--out", f"{args.out}: cannot create it ({exc.strerror}); choose another directory") \
            from None
    runs: list[Run] = workers.starmap(run_one, jobs)
    rows = rows_of(runs)
    command = getattr(args, "command_line", "voltswarm compare")
    stamp = provenance.stamp(command)
    (args.out / "compare.md").write_text(stamp + "\n\n" + markdown(rows) + "\n" + markdown_wide(rows),
                                         encoding="utf-8")
    doc = {"command": command, "columns": dict(COLUMNS),
           "rows": [{"scenario": r.scenario, "variant": list(r.variant), "verdict": r.verdict().replace("**", ""),
                     "stats": {m: asdict(s) for m, s in r.stats.items()}, "runs": [asdict(x) for x in r.runs]}
                    for r in rows]}
    write_json(args.out / "compare.json", doc)
    metrics_figure(rows, args.out / "compare.png")
    traces_figure(rows, args.out / "compare-traces.png")
    if args.json:
        print(json.dumps(doc, indent=2))
    else:
        if args.markdown:
            print(stamp + "\n")
            print(markdown_wide(rows) if args.wide else markdown(rows), end="")
        else:
            print(text_table(rows, args.wide), end="")
        sys.stdout.flush()
        print(f"wrote {args.out / 'compare.md'}, compare.json, compare.png and compare-traces.png, and each run in "
              f"{args.out}/<scenario>/<variant>/", file=sys.stderr)
    failed = [r for r in runs if r.passed is None]
    if failed:
        raise RunError("compare", f"{len(failed)} run(s) did not complete, first {failed[0].out} ({failed[0].stop})")
    return 0
