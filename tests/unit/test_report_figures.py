"""What a reader of `voltswarm report`'s figures and report.md sees: ρ ≈ 10.0017 written as such (no offset
notation), one label per instant where several events happen at once and none covering another, and no deadline
figures for a lockstep run, which has none."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from voltswarm.viz import report


def test_rho_near_ten_is_labelled_without_an_offset(tmp_path: Path):
    fig, ax = plt.subplots()
    t = np.linspace(0.0, 4.0, 200)
    ax.plot(t, 10.0 + 0.0017 * np.sin(t))
    report._finish(fig, ax, tmp_path / "rho.png", "ρ", "ρ", [], 4.0)
    fig.canvas.draw()
    assert ax.yaxis.get_offset_text().get_text() == ""
    labels = [lab.get_text() for lab in ax.get_yticklabels() if lab.get_text()]
    assert labels and all(9.99 < float(lab.replace("−", "-")) < 10.01 for lab in labels), labels  # the values
    plt.close(fig)


def test_events_at_one_instant_share_a_label_and_close_ones_are_staggered():
    fig, ax = plt.subplots()
    events = [{"t_s": 0.5, "text": "a"}, {"t_s": 0.55, "text": "b"}, {"t_s": 0.55, "text": "c"},
              {"t_s": 3.0, "text": "d"}]
    report._events(ax, events, 10.0)
    texts = {a.get_text(): a.xyann[1] for a in ax.texts}
    assert set(texts) == {"1", "2,3", "4"}
    assert texts["2,3"] > texts["1"] and texts["4"] == texts["1"]  # 50 ms apart on 10 s: raised; 3 s: not
    plt.close(fig)


def test_a_lockstep_run_reports_no_deadline_misses():
    s = {"scenario": "x", "clock": "lockstep", "timing": {"steps": 400, "deadline_misses": 0, "latency_us": {}}}
    md = report.markdown({**_summary(), **s}, _trace(), [])
    assert "400 steps in lockstep (no deadlines" in md and "deadline misses" not in md
    md = report.markdown({**_summary(), **s, "clock": "realtime"}, _trace(), [])
    assert "0 deadline misses" in md


def _summary() -> dict:
    return {"scenario": "x", "source": "x.toml", "engine": "swarm", "law": "safeguarded", "seed": 0, "sim_s": 1.0,
            "planned_s": 1.0, "completed": True, "stop": "end", "metrics": {}, "expect": [], "events": [],
            "agents": {}, "comm": {}, "warnings": [], "control_period_s": 0.01}


def _trace() -> report.Trace:
    t = np.array([0.0, 0.01])
    return report.Trace(t, {"t": t}, ("1",), ())


def test_a_trace_of_many_agents_reads_its_links_by_name_in_linear_time(tmp_path: Path):
    """The links of a 1000-agent run (thousands of link columns) are found by splitting each column's name,
    not by trying every pair of ids (10⁶ per column: minutes for `voltswarm compare` on the scale family); an
    id may itself hold '_'."""
    import time

    ids = [f"a_{i}" for i in range(1000)]
    links = [(ids[i], ids[(i + 1) % 1000]) for i in range(1000)] + [(ids[(i + 1) % 1000], ids[i]) for i in range(1000)]
    names = ["t", "v_pilot_pu", "dq_ref", *(f"x1_{a}" for a in ids), *(f"link_{a}_{b}" for a, b in links)]
    row = ",".join(["0.0", "", "1.0", *("0.5" for _ in ids), *("1" for _ in links)])
    (tmp_path / "trace.csv").write_text(",".join(names) + "\n" + row + "\n" + row + "\n", encoding="utf-8")
    t0 = time.process_time()
    tr = report.read_trace(tmp_path / "trace.csv")
    assert time.process_time() - t0 < 5.0  # pairs of ids: about 2·10⁹ comparisons, far beyond
    assert tr.links == tuple(links) and tr.ids == tuple(ids)
