"""Compare controller variants across scenarios: every scenario run with every combination, one table.

    voltswarm compare SCENARIO... [--vary KEY=V1,V2,... ...] [--set KEY=VALUE ...] [--markdown] [--json]

Each scenario runs on the in-process engine once per combination of the --vary values (their cartesian
product, as in `voltswarm margin`), with its own expectations. A cell gives the verdict and the settling time into
the scenario's band or, when an expectation failed, the kind and value of the first one that failed (--json
has its name). The runs go
in parallel, one process per core. Exit 0 when every run completed (whatever its verdict), 2 on bad input.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict, dataclass
from pathlib import Path

from voltswarm import workers
from voltswarm.errors import ScenarioError
from voltswarm.margin import combinations


@dataclass(frozen=True)
class Cell:
    """One scenario under one combination: passed (None: the run did not complete), settling (s), the first
    failed expectation's name, kind, value and unit."""

    scenario: str
    overrides: tuple[str, ...]
    passed: bool | None
    settling_s: float | None
    failed: str | None
    kind: str | None
    value: float | None
    unit: str
    stop: str

    def text(self) -> str:
        settle = f"{self.settling_s:.2f} s" if self.settling_s is not None else "–"
        if self.passed:
            return f"pass, {settle}"
        if self.passed is None:
            return f"did not complete ({self.stop})"
        v = f" {self.value:.3g}{' ' if self.unit and self.unit != '%' else ''}{self.unit}" if self.value is not None else ""
        return f"**fail** ({self.kind}{v})"


def run_one(path: Path, overrides: tuple[str, ...]) -> Cell:
    """One run on the in-process engine, reduced to a cell."""
    from voltswarm.engines import ENGINES, RunControl
    from voltswarm.plan import load_plan

    s = ENGINES["inprocess"].run(load_plan(path, overrides), [], RunControl(), "lockstep")
    failed = next((e for e in s.expect if not e.passed), None)
    value = failed.value if failed is not None and isinstance(failed.value, (int, float)) else None
    passed = (failed is None) if s.completed or s.stop == "diverged" else None
    return Cell(path.stem, overrides, passed, s.metrics.settling_s, failed.name if failed else None,
                failed.kind if failed else None, float(value) if value is not None else None,
                failed.unit if failed else "", s.stop)




def build_parser(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    p.add_argument("scenarios", metavar="SCENARIO", type=Path, nargs="+", help="scenario .toml files")
    p.add_argument("--vary", action="append", default=[], metavar="KEY=V1,V2",
                   help="run each scenario with each of these values (repeatable: every combination)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario key in every run (repeatable)")
    p.add_argument("--markdown", action="store_true", help="print a Markdown table")
    p.add_argument("--json", action="store_true", help="print the cells as JSON")
    return p


def main(args: argparse.Namespace) -> int:
    from voltswarm.plan import load_plan

    combos = combinations(args.vary)
    base = tuple(args.overrides)
    jobs = []
    for path in args.scenarios:  # bad input is reported before anything runs
        for c in combos:
            if load_plan(path, [*base, *c]).faults:
                raise ScenarioError(str(path), "compare runs on the in-process engine, which does not run "
                                    "[[faults]]; remove them (--set faults=[]) or leave the scenario out")
            jobs.append((path, base + c))
    cells = workers.starmap(run_one, jobs)
    if args.json:
        print(json.dumps([asdict(c) for c in cells], indent=2))
        return 0
    heads = [" ".join(c) or "(as the scenario is)" for c in combos]
    rows = [[path.stem, *(cells[i * len(combos) + j].text() for j in range(len(combos)))]
            for i, path in enumerate(args.scenarios)]
    if args.markdown:
        print("| scenario | " + " | ".join(heads) + " |")
        print("|---" * (len(heads) + 1) + "|")
        for r in rows:
            print("| " + " | ".join(r) + " |")
        return 0
    for r in rows:
        print(r[0])
        for h, cell in zip(heads, r[1:], strict=True):
            print(f"  {h}: {cell.replace('**', '')}")
    return 0

