"""Counter-based draws (topology.draws): pure functions of (key, stream, counters)."""

from __future__ import annotations

import numpy as np
import pytest

from voltswarm.topology import draws


def test_known_values_do_not_change() -> None:
    # Pinned bits: a change here changes every seeded trace of every scenario.
    key = draws.seed_key(2024)
    assert key == 17754192305344847242
    assert float(draws.uniform(key, draws.LOSS, 3, 7, 123456)) == 0.673429371958821
    assert int(draws.hash64(0, 0, 0)) == 16294208416658607535


def test_draws_do_not_depend_on_what_else_is_drawn() -> None:
    key = draws.seed_key(7)
    steps = np.arange(1000)
    full = draws.uniform(key, draws.LOSS, 2, 5, steps)
    perm = np.random.default_rng(0).permutation(1000)
    assert np.array_equal(draws.uniform(key, draws.LOSS, 2, 5, steps[perm]), full[perm])
    assert float(draws.uniform(key, draws.LOSS, 2, 5, 417)) == full[417]


def test_streams_and_keys_are_independent() -> None:
    k1, k2 = draws.seed_key(1), draws.seed_key(2)
    c = np.arange(10000)
    a = draws.uniform(k1, draws.LOSS, c)
    assert not np.array_equal(a, draws.uniform(k2, draws.LOSS, c))
    assert not np.array_equal(a, draws.uniform(k1, draws.NOISE, c))
    assert abs(np.corrcoef(a, draws.uniform(k1, draws.NOISE, c))[0, 1]) < 0.05  # ~5 sigma at n = 1e4


def test_uniform_moments() -> None:
    u = draws.uniform(draws.seed_key(3), draws.LOSS, np.arange(200_000))
    assert u.min() >= 0.0 and u.max() < 1.0
    n = u.size
    assert abs(u.mean() - 0.5) < 5 * np.sqrt(1 / 12 / n)
    assert abs(u.var() - 1 / 12) < 5 * np.sqrt(1 / 180 / n)  # var of (u - 1/2)^2 is 1/180


def test_integers_cover_the_range() -> None:
    v = draws.integers(draws.seed_key(4), draws.DWELL, 5, 9, np.arange(5000))
    assert set(np.unique(v).tolist()) == {5, 6, 7, 8, 9}


def test_broadcasting_shapes() -> None:
    key = draws.seed_key(0)
    assert draws.uniform(key, 1, np.arange(3)[:, None], np.arange(4)).shape == (3, 4)
    assert draws.uniform(key, 1, 5).shape == ()
    assert draws.uniform(key, 1, np.zeros(0, dtype=np.int64)).shape == (0,)


@pytest.mark.parametrize("seed", [-1, 2**64, 1.5, True])
def test_bad_seeds(seed: object) -> None:
    with pytest.raises(ValueError, match="seed must be an integer"):
        draws.seed_key(seed)  # type: ignore[arg-type]


@pytest.mark.parametrize("seed", [0, 1, 2**64 - 1, 12345])
def test_the_pure_python_draw_has_the_same_bits_as_numpys(seed):
    """uniform_one is the agent processes' fast path: it must give the in-process engine's numbers exactly."""
    key = draws.seed_key(seed)
    rng = np.random.default_rng(seed % 1000)
    for _ in range(300):
        a, b = (int(v) for v in rng.integers(0, 2**31, 2))
        k = int(rng.integers(-5, 2**40))
        stream = int(rng.integers(0, 12))
        pair = int(draws.pair(a, b))
        assert draws.uniform_one(key, stream, pair, k) == float(draws.uniform(key, stream, pair, k))
        assert draws.uniform_one(key, stream, k) == float(draws.uniform(key, stream, k))
