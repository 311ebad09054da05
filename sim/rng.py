"""Counter-based random numbers: a pure function of integer counters, vectorized.

Every random draw in `sim` (spawns, the random policy) is a hash of integers such as
`(seed, world, episode)` and `(tick, entity)`, not the state of a generator object. That is
what lets W worlds reset in one vectorized call, lets one world be reproduced alone (world
index w of a 4096-world core equals a single env with `world_index=w`), and lets a
process that owns one entity draw exactly what the one-process simulator would draw.

The mixer is SplitMix64's finalizer (Steele, Lea, Flood 2014), applied to uint64 arrays.
It uses only integer operations, so the bits are the same on every platform.
"""

from __future__ import annotations

import numpy as np

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31, _S11 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(11)
_TO_UNIT = 1.0 / float(1 << 53)
_MASK64 = (1 << 64) - 1


def _mix(z: np.ndarray) -> np.ndarray:
    """SplitMix64 finalizer on a uint64 array (wrapping arithmetic, no warnings for arrays)."""
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


def _as_u64(x) -> np.ndarray:
    """Integers (Python ints of any size, or integer arrays) as a 1-d uint64 array mod 2**64."""
    if isinstance(x, (int, np.integer)):
        return np.array([int(x) & _MASK64], dtype=np.uint64)
    a = np.asarray(x)
    if a.dtype.kind not in "iu":
        raise TypeError(f"counters must be integers, got dtype {a.dtype}")
    return np.atleast_1d(a.astype(np.uint64))  # two's complement wrap for negatives


def world_keys(seed: int, worlds, episodes) -> np.ndarray:
    """One uint64 key per (seed, world, episode); `worlds` and `episodes` broadcast together."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed must be an int, got {type(seed).__name__}")
    w = _as_u64(worlds)
    e = _as_u64(episodes)
    k = _mix(_as_u64(seed) ^ np.uint64(0x5EED5EED5EED5EED))
    k = _mix(k + (w + np.uint64(1)) * _GOLDEN)
    return _mix(k + (e + np.uint64(1)) * _GOLDEN)


def substream(keys: np.ndarray, *counters) -> np.ndarray:
    """Keys for an independent stream, e.g. `substream(key, tick, entity)`; counters broadcast."""
    k = keys
    for c in counters:
        k = _mix(k + (_as_u64(c) + np.uint64(1)) * _GOLDEN)
    return k


def uniforms(keys: np.ndarray, n: int) -> np.ndarray:
    """`[len(keys), n]` float64 uniforms in [0, 1), draw j of row i a function of (keys[i], j)."""
    j = np.arange(1, n + 1, dtype=np.uint64) * _GOLDEN
    z = _mix(keys.reshape(-1, 1) + j)
    return (z >> _S11).astype(np.float64) * _TO_UNIT
