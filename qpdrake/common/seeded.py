"""One seeded uniform draw, exactly as numpy makes it, without building a Generator.

The compiled engine draws, every mocap frame, whether the link loses that frame's command
and how late it arrives, each from ``np.random.default_rng([seed, ..., frame]).random()``:
a function of (seed, frame) alone, so a rerun (or another machine) is the same flight.
Building a Generator for one number costs ~20 us, a tenth of a whole frame. ``uniform``
computes the same double from the same words with Python's integers: numpy's SeedSequence
(its entropy mixing and generate_state, bit_generator.pyx) feeding PCG64's seeding and its
first output (pcg64.h), then ``random()``'s 53-bit double. ``uniform`` is the readable
version with Python's integers; ``compiled_uniform`` the same arithmetic on 64-bit halves,
compiled (numba: ~0.3 us), which the engine calls. tests/test_seeded.py holds both to
numpy's own, bit for bit.
"""

import functools

import numpy as np

from . import jit

_M32 = 0xFFFFFFFF
_M64 = (1 << 64) - 1
_M128 = (1 << 128) - 1
# SeedSequence's hash constants (numpy/random/bit_generator.pyx).
_INIT_A, _MULT_A = 0x43B0D7E5, 0x931E8875
_INIT_B, _MULT_B = 0x8B51F9DD, 0x58F38DED
_MIX_L, _MIX_R = 0xCA01F9DD, 0x4973F715
_POOL = 4
# PCG64's 128-bit LCG multiplier (pcg64.h, PCG_DEFAULT_MULTIPLIER_128).
_PCG_MULT = (2549297995355413924 << 64) + 4865540595714422341


def _words(entropy):
    """The uint32 words numpy reads a list of non-negative ints as (low word first, one
    word for a zero)."""
    words = []
    for v in entropy:
        v = int(v)
        if v < 0:
            raise ValueError(f"seeded.uniform: entropy must be non-negative, got {v}")
        if v == 0:
            words.append(0)
        while v > 0:
            words.append(v & _M32)
            v >>= 32
    return words


def uniform(*entropy):
    """``np.random.default_rng(list(entropy)).random()``, bit for bit: a double in [0, 1)
    from non-negative integers."""
    words = _words(entropy)
    h = _INIT_A

    def hashmix(value):
        nonlocal h
        value ^= h
        h = (h * _MULT_A) & _M32
        value = (value * h) & _M32
        return value ^ (value >> 16)

    def mix(x, y):
        r = (_MIX_L * x - _MIX_R * y) & _M32
        return r ^ (r >> 16)

    pool = [hashmix(words[i] if i < len(words) else 0) for i in range(_POOL)]
    for src in range(_POOL):
        for dst in range(_POOL):
            if src != dst:
                pool[dst] = mix(pool[dst], hashmix(pool[src]))
    for src in range(_POOL, len(words)):
        for dst in range(_POOL):
            pool[dst] = mix(pool[dst], hashmix(words[src]))
    # generate_state(4, uint64): 8 words, paired little-endian.
    hb, state = _INIT_B, []
    for i in range(8):
        v = pool[i % _POOL] ^ hb
        hb = (hb * _MULT_B) & _M32
        v = (v * hb) & _M32
        state.append(v ^ (v >> 16))
    s = [state[2 * k] | (state[2 * k + 1] << 32) for k in range(4)]
    init_state, init_seq = (s[0] << 64) | s[1], (s[2] << 64) | s[3]
    # PCG64: seed (two LCG steps around adding the state), then one step and its XSL-RR output.
    inc = ((init_seq << 1) | 1) & _M128
    st = inc
    st = (st + init_state) & _M128
    st = (st * _PCG_MULT + inc) & _M128
    st = (st * _PCG_MULT + inc) & _M128
    xored, rot = ((st >> 64) ^ st) & _M64, st >> 122
    out = ((xored >> rot) | (xored << ((64 - rot) & 63))) & _M64
    return (out >> 11) * (1.0 / 9007199254740992.0)


# --- the same on uint64 halves, for numba -------------------------------------------------

_U32 = np.uint64(0xFFFFFFFF)
_S16, _S32, _S11, _S63 = np.uint64(16), np.uint64(32), np.uint64(11), np.uint64(63)
_S64M = np.uint64(64)
_ONE = np.uint64(1)
_ZERO = np.uint64(0)
_MA, _MB = np.uint64(_MULT_A), np.uint64(_MULT_B)
_IA, _IB = np.uint64(_INIT_A), np.uint64(_INIT_B)
_ML, _MR = np.uint64(_MIX_L), np.uint64(_MIX_R)
_PM_HI, _PM_LO = np.uint64(_PCG_MULT >> 64), np.uint64(_PCG_MULT & _M64)


def _mulhi(a, b):
    """The high 64 bits of the 128-bit product of two uint64."""
    a0, a1, b0, b1 = a & _U32, a >> _S32, b & _U32, b >> _S32
    p00, p01, p10, p11 = a0 * b0, a0 * b1, a1 * b0, a1 * b1
    mid = (p00 >> _S32) + (p01 & _U32) + (p10 & _U32)
    return p11 + (p01 >> _S32) + (p10 >> _S32) + (mid >> _S32)


def _lcg(hi, lo, inc_hi, inc_lo):
    """One PCG64 step, state * multiplier + inc mod 2^128, on (hi, lo) halves."""
    new_lo = lo * _PM_LO
    new_hi = _mulhi(lo, _PM_LO) + lo * _PM_HI + hi * _PM_LO
    out_lo = new_lo + inc_lo
    carry = _ONE if out_lo < new_lo else _ZERO
    return new_hi + inc_hi + carry, out_lo


def _uniform_words(count, e0, e1, e2):
    """uniform(e0, e1, e2)'s first ``count`` entropy values (non-negative int64)."""
    words = np.zeros(8, dtype=np.uint64)
    k = 0
    for j in range(count):
        v = np.uint64(e0 if j == 0 else (e1 if j == 1 else e2))
        if v == _ZERO:
            words[k] = _ZERO
            k += 1
        while v > _ZERO:
            words[k] = v & _U32
            k += 1
            v = v >> _S32
    h = _IA
    pool = np.zeros(4, dtype=np.uint64)
    for i in range(4):
        value = words[i] if i < k else _ZERO
        value = value ^ h
        h = (h * _MA) & _U32
        value = (value * h) & _U32
        pool[i] = value ^ (value >> _S16)
    for src in range(4 + max(0, k - 4)):
        for dst in range(4):
            if src < 4 and src == dst:
                continue
            value = pool[src] if src < 4 else words[src]
            value = value ^ h
            h = (h * _MA) & _U32
            value = (value * h) & _U32
            value = value ^ (value >> _S16)
            r = (_ML * pool[dst] - _MR * value) & _U32
            pool[dst] = r ^ (r >> _S16)
    state = np.zeros(8, dtype=np.uint64)
    hb = _IB
    for i in range(8):
        v = pool[i % 4] ^ hb
        hb = (hb * _MB) & _U32
        v = (v * hb) & _U32
        state[i] = v ^ (v >> _S16)
    s0, s1 = state[0] | (state[1] << _S32), state[2] | (state[3] << _S32)
    s2, s3 = state[4] | (state[5] << _S32), state[6] | (state[7] << _S32)
    # inc = (init_seq << 1) | 1, init_seq = (s2, s3)
    inc_hi, inc_lo = (s2 << _ONE) | (s3 >> _S63), (s3 << _ONE) | _ONE
    lo = inc_lo + s1
    hi = inc_hi + s0 + (_ONE if lo < inc_lo else _ZERO)
    hi, lo = _lcg(hi, lo, inc_hi, inc_lo)
    hi, lo = _lcg(hi, lo, inc_hi, inc_lo)
    xored, rot = hi ^ lo, hi >> np.uint64(58)
    out = (xored >> rot) | (xored << ((_S64M - rot) & _S63))
    return np.float64(out >> _S11) * (1.0 / 9007199254740992.0)


@functools.cache
def compiled_uniform():
    """_uniform_words compiled by numba: (count, e0, e1, e2) -> uniform(e0, .., e_count-1);
    each value a non-negative int64."""
    return jit.compiled(_uniform_words, (_mulhi, _lcg),
                        signature=jit.signature("f8", "i8 i8 i8 i8"))
