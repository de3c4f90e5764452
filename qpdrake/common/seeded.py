"""One seeded uniform draw, exactly as numpy makes it, without building a Generator.

The compiled engine draws, every mocap frame, whether the link loses that frame's command
and how late it arrives, each from ``np.random.default_rng([seed, ..., frame]).random()``:
a function of (seed, frame) alone, so a rerun (or another machine) is the same flight.
Building a Generator for one number costs ~20 us, a tenth of a whole frame.
``compiled_uniform`` computes the same double from the same words in ~0.5 us: numpy's
SeedSequence (its entropy mixing and generate_state, bit_generator.pyx) feeding PCG64's
seeding and its first output (pcg64.h), then ``random()``'s 53-bit double, on uint64
halves of the 128-bit state under numba. tests/test_seeded.py holds it to numpy's own,
bit for bit.
"""

import functools

import numpy as np

from . import jit

# SeedSequence's hash constants (numpy/random/bit_generator.pyx).
_INIT_A, _MULT_A = 0x43B0D7E5, 0x931E8875
_INIT_B, _MULT_B = 0x8B51F9DD, 0x58F38DED
_MIX_L, _MIX_R = 0xCA01F9DD, 0x4973F715
# PCG64's 128-bit LCG multiplier (pcg64.h, PCG_DEFAULT_MULTIPLIER_128).
_PCG_MULT = (2549297995355413924 << 64) + 4865540595714422341

_U32 = np.uint64(0xFFFFFFFF)
_S16, _S32, _S11, _S63 = np.uint64(16), np.uint64(32), np.uint64(11), np.uint64(63)
_S64M = np.uint64(64)
_ONE = np.uint64(1)
_ZERO = np.uint64(0)
_MA, _MB = np.uint64(_MULT_A), np.uint64(_MULT_B)
_IA, _IB = np.uint64(_INIT_A), np.uint64(_INIT_B)
_ML, _MR = np.uint64(_MIX_L), np.uint64(_MIX_R)
_PM_HI, _PM_LO = np.uint64(_PCG_MULT >> 64), np.uint64(_PCG_MULT & ((1 << 64) - 1))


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
    """``np.random.default_rng([e0, e1, e2][:count]).random()``, bit for bit; each value a
    non-negative int64."""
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
    """_uniform_words compiled by numba: (count, e0, e1, e2) ->
    ``np.random.default_rng([e0, e1, e2][:count]).random()``."""
    return jit.compiled(_uniform_words, (_mulhi, _lcg),
                        signature=jit.signature("f8", "i8 i8 i8 i8"))
