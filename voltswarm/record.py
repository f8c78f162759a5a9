"""The run's files, exactly as the `voltswarm run` contract says: trace.csv and summary.json.

trace.csv: one row per trace sample, header first: t, v_pilot_pu, dq_ref, then per agent i x1_<i>,
x2_<i>, rho_<i>, dq_<i>_mvar, vn_<i>_pu, then per undirected link link_<i>_<j> (1 up, 0 down). Columns
a plant does not have (the double integrator has no voltages) are empty. dq_ref is the reference x1
(pu of x1 = ΔQ/α): the leader's PI output on the grid, x_r on the double integrator. Numbers are
written with 12 significant digits, so two identical runs give identical files.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]


def header(ids: tuple[str, ...], links: tuple[tuple[str, str], ...]) -> list[str]:
    cols = ["t", "v_pilot_pu", "dq_ref"]
    for a in ids:
        cols += [f"x1_{a}", f"x2_{a}", f"rho_{a}", f"dq_{a}_mvar", f"vn_{a}_pu"]
    cols += [f"link_{a}_{b}" for a, b in links]
    return cols


def _fmt(v: float) -> str:
    if isinstance(v, float) and math.isnan(v):
        return ""
    return f"{v:.12g}"


def write_trace(path: Path, ids: tuple[str, ...], links: tuple[tuple[str, str], ...], t: F64,
                v_pilot: F64 | None, dq_ref: F64, x1: F64, x2: F64, rho: F64, dq: F64 | None, vn: F64 | None,
                link_up: NDArray[np.bool_]) -> None:
    """Write trace.csv; per-agent arrays are (S, N), link_up (S, E)."""
    s, n = x1.shape
    nan_col = np.full(s, np.nan)
    block = np.empty((s, 3 + 5 * n + len(links)))
    block[:, 0] = t
    block[:, 1] = v_pilot if v_pilot is not None else nan_col
    block[:, 2] = dq_ref
    block[:, 3:3 + 5 * n:5] = x1
    block[:, 4:3 + 5 * n:5] = x2
    block[:, 5:3 + 5 * n:5] = rho
    block[:, 6:3 + 5 * n:5] = dq if dq is not None else np.nan
    block[:, 7:3 + 5 * n:5] = vn if vn is not None else np.nan
    block[:, 3 + 5 * n:] = link_up
    n_float = 3 + 5 * n
    with path.open("w", encoding="utf-8", newline="\n") as fh:
        fh.write(",".join(header(ids, links)) + "\n")
        for row in block:
            fh.write(",".join([_fmt(v) for v in row[:n_float]] + [str(int(v)) for v in row[n_float:]]) + "\n")


def _clean(obj: Any) -> Any:
    """JSON-safe: numpy scalars to Python, non-finite floats to None (JSON has no inf or NaN)."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def write_summary(path: Path, summary: dict[str, Any]) -> None:
    path.write_text(json.dumps(_clean(summary), indent=2) + "\n", encoding="utf-8")
