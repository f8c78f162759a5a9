"""Counter-based random draws: every value is a pure function of (key, stream, counters).

A draw is the splitmix64 finalizer chained over a 64-bit key, a stream number and integer counters
(for example sender, receiver and send step of a packet). Because nothing is consumed from a shared
generator, the outcome of one packet does not depend on how many other packets were processed before it,
nor in which order: the in-process engine (all links at once) and each agent process (one message at a
time) get the same bits. The draws use only fixed-width integer arithmetic, so they do not depend on
numpy's Generator stream policy either (which may change between numpy versions).

Uniforms are the top 53 bits of the hash scaled to [0, 1).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

MASK64 = (1 << 64) - 1
_GOLDEN = 0x9E3779B97F4A7C15
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_G = np.uint64(_GOLDEN)
_S30, _S27, _S31, _S11 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(11)

# Stream numbers: one per kind of decision, so that two kinds never share draws.
LOSS = 1
NOISE = 2
DELAY = 3
DWELL = 4
TREE_ORDER = 5
TREE_PARENT = 6
PAIR = 7
PICK = 8
EDGE = 9
SUBKEY = 10


def _mix(z: NDArray[np.uint64]) -> NDArray[np.uint64]:
    """The splitmix64 finalizer (a bijection of 64-bit integers)."""
    z = z ^ (z >> _S30)
    z *= _M1
    z ^= z >> _S27
    z *= _M2
    z ^= z >> _S31
    return z


def seed_key(seed: int) -> int:
    """The 64-bit key of a user seed (an int in [0, 2**64))."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or not 0 <= int(seed) <= MASK64:
        raise ValueError(f"a seed must be an integer in [0, 2**64); got {seed!r}")
    with np.errstate(over="ignore"):
        return int(_mix(np.array([int(seed) ^ 0x5EED5EED5EED5EED], dtype=np.uint64))[0])


def subkey(key: int, *ints: int) -> int:
    """A derived key, e.g. one per event of a schedule: a pure function of key and ints."""
    return int(hash64(key, SUBKEY, *ints).reshape(-1)[0])


def hash64(key: int, stream: int, *counters: ArrayLike) -> NDArray[np.uint64]:
    """64 random bits per element of the broadcast of `counters` (integers; negative ones wrap)."""
    head = np.array([(key ^ ((stream * _GOLDEN) & MASK64)) & MASK64], dtype=np.uint64)
    shape: tuple[int, ...] = np.broadcast_shapes(*(np.shape(c) for c in counters)) if counters else ()
    with np.errstate(over="ignore"):
        h = _mix(head)
        for c in counters:
            arr = np.asarray(c)
            if arr.dtype.kind not in "iu":
                raise TypeError(f"draw counters must be integers; got dtype {arr.dtype}")
            h = _mix((h + _G) ^ arr.astype(np.int64).astype(np.uint64))
    return np.broadcast_to(h, shape).reshape(shape) if shape else h.reshape(())


def pair(a: ArrayLike, b: ArrayLike) -> NDArray[np.int64]:
    """One counter from two non-negative integers < 2**31 (e.g. sender and receiver indices)."""
    out: NDArray[np.int64] = (np.asarray(a, dtype=np.int64) << 32) | np.asarray(b, dtype=np.int64)
    return out


def uniform(key: int, stream: int, *counters: ArrayLike) -> NDArray[np.float64]:
    """Uniform draws in [0, 1), one per element of the broadcast of `counters`."""
    h = hash64(key, stream, *counters)
    return (h >> _S11).astype(np.float64) * (1.0 / 9007199254740992.0)


def _mix1(z: int) -> int:
    """`_mix` on one Python int (the same bits)."""
    z ^= z >> 30
    z = (z * 0xBF58476D1CE4E5B9) & MASK64
    z ^= z >> 27
    z = (z * 0x94D049BB133111EB) & MASK64
    return z ^ (z >> 31)


def uniform_one(key: int, stream: int, *counters: int) -> float:
    """`uniform` for one set of integer counters, in pure Python: the same bits, at a few µs instead of the
    tens that numpy's per-call overhead costs on one element (an agent's per-step path)."""
    h = _mix1((key ^ ((stream * _GOLDEN) & MASK64)) & MASK64)
    for c in counters:
        h = _mix1(((h + _GOLDEN) & MASK64) ^ (c & MASK64))
    return (h >> 11) * (1.0 / 9007199254740992.0)


def integers(key: int, stream: int, lo: int, hi: int, *counters: ArrayLike) -> NDArray[np.int64]:
    """Uniform integers in [lo, hi] (both included), one per element of the broadcast of `counters`."""
    if hi < lo:
        raise ValueError(f"empty integer range [{lo}, {hi}]")
    u = uniform(key, stream, *counters)
    return np.minimum(lo + np.floor(u * (hi - lo + 1)).astype(np.int64), hi)
