"""Random draws as pure functions of (seed, stream, tick, index): the same numbers whoever draws.

A network impairment, a sensor's noise or a random attack needs random numbers in several places
that must agree: ``phalanx simulate`` draws them in one process for the whole run, netem and the
agents draw them tick by tick in theirs, a replay and a lockstep swarm again. A generator whose
state advances with every draw makes the numbers depend on who drew first and how many; here a
draw is a counter-based hash instead (SplitMix64's finaliser over a key that mixes the scenario's
seed, a named stream, the tick and the index of the number within the tick), so

    uniform(seed, "netem/loss/3->4", k)

is the same number for tick k in the simulator, in netem, in a test, in Rust (the finaliser is a
dozen integer operations), for any batch of ticks asked at once. Streams are named by what draws
(``netem/loss/<j>-><i>``, ``noise/<i>``): two of them never share numbers.

The uniforms are 53-bit doubles in [0, 1); normals come from pairs of them (Box–Muller).
"""

from __future__ import annotations

import hashlib
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_TICK = np.uint64(0xD1B54A32D192ED03)  # odd multipliers that spread tick and index over the key
_INDEX = np.uint64(0xABC98388FB8FAC03)


@lru_cache(maxsize=4096)
def stream_id(name: str) -> int:
    """A stable 64-bit id of a stream name (BLAKE2b: the same in every process and language)."""
    return int.from_bytes(hashlib.blake2b(name.encode(), digest_size=8).digest(), "little")


def _mix(z: np.ndarray) -> np.ndarray:
    """SplitMix64's finaliser (uint64 in, uint64 out; wrapping arithmetic)."""
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    out: np.ndarray = z ^ (z >> np.uint64(31))
    return out


def bits(seed: int, stream: str | int, ticks: ArrayLike, index: ArrayLike = 0) -> np.ndarray:
    """64 random bits for each (tick, index), broadcast together."""
    sid = stream_id(stream) if isinstance(stream, str) else int(stream)
    key = np.asarray((int(seed) * 0x632BE59BD9B4E019 + sid) % 2**64, dtype=np.uint64)
    t = np.asarray(ticks, dtype=np.int64).astype(np.uint64)
    i = np.asarray(index, dtype=np.int64).astype(np.uint64)
    with np.errstate(over="ignore"):
        z = _mix(key + _GOLDEN) + t * _TICK + i * _INDEX
        return _mix(_mix(z) + _GOLDEN)


def uniform(seed: int, stream: str | int, ticks: ArrayLike, index: ArrayLike = 0) -> np.ndarray:
    """Uniform doubles in [0, 1) for each (tick, index): the top 53 bits of :func:`bits`."""
    out: np.ndarray = (bits(seed, stream, ticks, index) >> np.uint64(11)).astype(np.float64) * (1.0 / 2**53)
    return out


def normal(seed: int, stream: str | int, ticks: ArrayLike, size: int) -> np.ndarray:
    """Standard normal draws, ``size`` per tick: shape ``ticks.shape + (size,)`` (Box–Muller on the
    uniforms of indices 2j and 2j + 1)."""
    t = np.asarray(ticks, dtype=np.int64)[..., None]
    j = np.arange(size, dtype=np.int64)
    u1 = uniform(seed, stream, t, 2 * j)
    u2 = uniform(seed, stream, t, 2 * j + 1)
    out: np.ndarray = np.sqrt(-2.0 * np.log1p(-u1)) * np.cos(2.0 * np.pi * u2)
    return out
