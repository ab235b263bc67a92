"""The agent's random numbers: one compiled generator (xoshiro256**) shared by every path.

The Gymnasium-path agent and the fused trainer call the same compiled functions on the same
state array (four ``uint64`` words), so for the same seed they make the same draws, and the
state is a plain array that a checkpoint stores as four integers. The generator is seeded from
the run seed through NumPy's :class:`~numpy.random.SeedSequence` (child 0 of the run seed), a
stream independent of the environment's scenario generator ``default_rng(seed)``.

xoshiro256** (Blackman and Vigna, "Scrambled linear pseudorandom number generators", ACM TOMS
47, 2021) has a 2^256 - 1 period and passes BigCrush; uniforms take the top 53 bits; bounded
integers use rejection of the low ``2^64 mod n`` values, so every integer in [0, n) is exactly
equally likely.
"""

from __future__ import annotations

import numba as nb
import numpy as np

_M64 = (1 << 64) - 1
_U17 = np.uint64(17)
_U45 = np.uint64(45)
_U7 = np.uint64(7)
_U57 = np.uint64(57)
_U11 = np.uint64(11)
_U5 = np.uint64(5)
_U9 = np.uint64(9)
_ZERO = np.uint64(0)
_TWO_M53 = 1.0 / 9007199254740992.0


@nb.njit(cache=True, inline="always")
def _rotl(x, k):
    return (x << k) | (x >> (np.uint64(64) - k))


@nb.njit(cache=True, inline="always")
def next_u64(s):
    """The next 64-bit output; advances the state ``s`` (uint64[4]) in place."""
    s0 = s[0]
    s1 = s[1]
    s2 = s[2]
    s3 = s[3]
    result = _rotl(s1 * _U5, _U7) * _U9
    t = s1 << _U17
    s2 ^= s0
    s3 ^= s1
    s1 ^= s2
    s0 ^= s3
    s2 ^= t
    s3 = _rotl(s3, _U45)
    s[0] = s0
    s[1] = s1
    s[2] = s2
    s[3] = s3
    return result


@nb.njit(cache=True, inline="always")
def uniform(s):
    """A float in [0, 1) with 53 random bits."""
    return float(next_u64(s) >> _U11) * _TWO_M53


@nb.njit(cache=True, inline="always")
def below(s, n):
    """An integer uniformly in [0, n), n >= 1, without modulo bias."""
    m = np.uint64(n)
    threshold = (_ZERO - m) % m  # 2^64 mod n: the low outputs that would bias x % n
    while True:
        x = next_u64(s)
        if x >= threshold:
            return np.int64(x % m)


def seed_state(seed: int | np.random.SeedSequence) -> np.ndarray:
    """The generator state for a run seed (child 0 of ``SeedSequence(seed)``), or directly from
    a given SeedSequence."""
    if isinstance(seed, np.random.SeedSequence):
        seq = seed
    else:
        seq = np.random.SeedSequence(int(seed)).spawn(1)[0]
    state = seq.generate_state(4, np.uint64)
    if not state.any():  # the one forbidden state; probability 2^-256
        state[0] = np.uint64(1)
    return state


def state_to_json(state: np.ndarray) -> list[int]:
    return [int(v) for v in np.asarray(state, dtype=np.uint64)]


def state_from_json(words: list[int]) -> np.ndarray:
    if len(words) != 4 or not all(isinstance(w, int) and 0 <= w <= _M64 for w in words):
        raise ValueError("a xoshiro256** state is four integers in [0, 2^64).")
    return np.array(words, dtype=np.uint64)


def reference_next(words: list[int]) -> tuple[int, list[int]]:
    """Pure-Python xoshiro256** step, the independent check of the compiled one (tests)."""
    s0, s1, s2, s3 = words

    def rotl(x: int, k: int) -> int:
        return ((x << k) | (x >> (64 - k))) & _M64

    result = (rotl((s1 * 5) & _M64, 7) * 9) & _M64
    t = (s1 << 17) & _M64
    s2 ^= s0
    s3 ^= s1
    s1 ^= s2
    s0 ^= s3
    s2 ^= t
    s3 = rotl(s3, 45)
    return result, [s0, s1, s2, s3]
