"""The latency histogram: quantiles within its bin accuracy of the exact ones, and merging is adding."""

from __future__ import annotations

import numpy as np
import pytest

from voltswarm.runtime import latency

ACCURACY = 10 ** (1 / (2 * latency.PER_DECADE)) - 1  # half a bin, relative (about 6 %)


@pytest.mark.parametrize("seed", range(5))
def test_quantiles_match_numpy_within_half_a_bin(seed):
    rng = np.random.default_rng(seed)
    ns = (rng.lognormal(mean=np.log(200e3), sigma=0.8, size=5000)).astype(np.int64)  # around 200 µs
    h = latency.Histogram()
    for v in ns.tolist():
        h.add(v)
    for q in (0.5, 0.9, 0.99):
        exact = float(np.quantile(ns, q, method="inverted_cdf")) / 1e3
        assert h.quantile_us(q) == pytest.approx(exact, rel=ACCURACY * 1.001)
    assert h.max_us() == pytest.approx(ns.max() / 1e3, rel=ACCURACY * 1.001)
    assert h.n == ns.size


def test_merging_two_histograms_is_one_histogram_of_both():
    a, b, both = latency.Histogram(), latency.Histogram(), latency.Histogram()
    for i, v in enumerate([5_000, 80_000, 1_200_000, 7, 3 * 10**10, -50]):  # below and above the range too
        (a if i % 2 else b).add(v)
        both.add(v)
    assert latency.merged([a.counts, b.counts]).counts == both.counts
    assert both.quantile_us(1e-9) == pytest.approx(latency.centre_us(0))  # below 1 µs and negative: first bin
    assert both.max_us() == pytest.approx(latency.centre_us(latency.N_BINS - 1))  # 30 s: the last bin
    assert latency.Histogram().quantile_us(0.5) is None
    assert latency.valid_counts(both.counts) and not latency.valid_counts(both.counts[:-1])

