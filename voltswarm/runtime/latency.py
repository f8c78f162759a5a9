"""Message latencies in constant memory: a histogram on log-spaced bins, merged across processes.

A latency is the receive time minus the send time a message carries (`wire` t_ns fields, wall clock
in ns): on one host both come from the same clock; across hosts it includes their clock offset (keep
them NTP-synchronized, or read the figures as upper bounds). Bins are PER_DECADE per decade from
LOW_US to HIGH_US (µs); below the first bin counts as the first, above the last as the last (and
negative values, a clock offset, as the first). A quantile is read as the geometric centre of its
bin, so it is exact to within ±(10^(1/(2·PER_DECADE)) − 1) ≈ 6 %. Counts are plain lists of ints, so
they go on the wire as they are (`ProcessReport.latency`) and add up bin by bin.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Iterable, Sequence

PER_DECADE = 20
LOW_US = 1.0
HIGH_US = 1e7  # 10 s
N_BINS = round(math.log10(HIGH_US / LOW_US) * PER_DECADE)
TOPICS = ("meas", "sp", "state")  # plant → agents, agent → plant, agent → agent
_SCALE = PER_DECADE / math.log(10.0)


def bin_of(latency_ns: int) -> int:
    """The bin of one latency (ns)."""
    us = latency_ns * 1e-3
    if us <= LOW_US:
        return 0
    return min(N_BINS - 1, int(math.log(us / LOW_US) * _SCALE))


def centre_us(b: int) -> float:
    """The geometric centre of bin b (µs)."""
    return float(LOW_US * 10.0 ** ((b + 0.5) / PER_DECADE))


class Histogram:
    """Counts of latencies per bin; add(ns) costs a logarithm."""

    def __init__(self, counts: Sequence[int] | None = None) -> None:
        self.counts = list(counts) if counts is not None else [0] * N_BINS
        if len(self.counts) != N_BINS:
            raise ValueError(f"a latency histogram has {N_BINS} bins; got {len(self.counts)}")

    def add(self, latency_ns: int) -> None:
        self.counts[bin_of(latency_ns)] += 1

    def merge(self, other: Histogram) -> None:
        for i, c in enumerate(other.counts):
            self.counts[i] += c

    @property
    def n(self) -> int:
        return sum(self.counts)

    def quantile_us(self, q: float) -> float | None:
        """The q-quantile (0 < q ≤ 1) in µs, None if empty."""
        total = self.n
        if total == 0:
            return None
        rank = max(1, math.ceil(q * total))
        seen = 0
        for b, c in enumerate(self.counts):
            seen += c
            if seen >= rank:
                return centre_us(b)
        return centre_us(N_BINS - 1)

    def max_us(self) -> float | None:
        """The centre of the highest non-empty bin (µs), None if empty."""
        top = [b for b, c in enumerate(self.counts) if c]
        return centre_us(top[-1]) if top else None


def valid_counts(v: object) -> bool:
    """Whether v can be a histogram's counts (from the wire)."""
    return type(v) is list and len(v) == N_BINS and all(type(c) is int and c >= 0 for c in v)


def merged(hists: Iterable[Sequence[int]]) -> Histogram:
    out = Histogram()
    for counts in hists:
        out.merge(Histogram(counts))
    return out


def batch_figures_us(latencies_ns: Sequence[int], cap_us: float = HIGH_US) -> list[float]:
    """[median, largest] of a batch of latencies (ns) in µs, each clamped to [0, cap_us] (a clock offset can
    make one negative); empty if there is none. The exact figures of one telemetry batch (`wire`)."""
    if not latencies_ns:
        return []
    return [min(max(0.0, v * 1e-3), cap_us) for v in (statistics.median(latencies_ns), max(latencies_ns))]
