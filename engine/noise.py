"""The sensor noise of many runs at once, compiled: each run's `noise_block(seed, 0, n)` (the
core's `np.random.default_rng([seed, 0]).standard_normal(n)`, fmus/pmp_model/plant.py) to the bit,
without a Python generator per run (docs/scale.md, "Batched runs").

numpy builds a run's generator in three Python objects (SeedSequence, PCG64, Generator: about
30 us, more than half the loop of a 0.06 s run); here the same three steps run in one compiled
call over all the runs of a batch:

- SeedSequence([seed, 0]).generate_state(4, uint64): numpy's entropy pool of 4 uint32 words, its
  hashmix and mix functions (numpy/random/bit_generator.pyx);
- PCG64 seeded with those words (pcg64_set_seed: state and increment, 128-bit, high word first)
  stepping its 128-bit LCG with the XSL-RR output (pcg64.h), in two uint64 halves;
- Generator.standard_normal: numpy's 256-strip ziggurat (random_standard_normal in
  distributions.c) with its tables, taken from numba's port of it (numba.np.random._constants).

tests/engine/test_noise.py compares the samples with numpy's for many seeds, the ziggurat's
rare branches (the wedge and the tail) among them.
"""
from __future__ import annotations

import numba
import numpy as np
from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic
from numba.np.random._constants import (fi_double, ki_double, wi_double, ziggurat_nor_inv_r,
                                        ziggurat_nor_r)

U32 = np.uint64(0xFFFFFFFF)
# numpy's SeedSequence constants (bit_generator.pyx)
INIT_A, MULT_A = np.uint64(0x43B0D7E5), np.uint64(0x931E8875)
INIT_B, MULT_B = np.uint64(0x8B51F9DD), np.uint64(0x58F38DED)
MIX_MULT_L, MIX_MULT_R = np.uint64(0xCA01F9DD), np.uint64(0x4973F715)
XSHIFT = np.uint64(16)
POOL = 4
SIGNS = np.array([1.0, -1.0])  # the ziggurat's sign bit as a factor (exact)
# PCG64's 128-bit multiplier (pcg64.h: PCG_DEFAULT_MULTIPLIER_128), high and low words
MULT_HI, MULT_LO = np.uint64(0x2360ED051FC65DA4), np.uint64(0x4385DF649FCCF645)


@numba.njit(cache=True, nogil=True)
def _hashmix(value, const):
    """(hashed value, next hash constant), uint32 arithmetic in uint64."""
    value = (value ^ const) & U32
    const = (const * MULT_A) & U32
    value = (value * const) & U32
    return value ^ (value >> XSHIFT), const


@numba.njit(cache=True, nogil=True)
def _mix(x, y):
    r = (MIX_MULT_L * x - MIX_MULT_R * y) & U32
    return r ^ (r >> XSHIFT)


@numba.njit(cache=True, nogil=True)
def seed_words(entropy):
    """SeedSequence(...).generate_state(4, uint64) of the entropy words (uint32 values in a uint64
    array, as SeedSequence assembles them: [seed, 0] for default_rng([seed, 0]); [seed, 0, 0, 0,
    index] for SeedSequence(seed, spawn_key=(index,)))."""
    pool = np.zeros(POOL, dtype=np.uint64)
    const = INIT_A
    for i in range(POOL):
        pool[i], const = _hashmix(entropy[i] if i < len(entropy) else np.uint64(0), const)
    for i_src in range(POOL):
        for i_dst in range(POOL):
            if i_src != i_dst:
                h, const = _hashmix(pool[i_src], const)
                pool[i_dst] = _mix(pool[i_dst], h)
    for i_src in range(POOL, len(entropy)):
        for i_dst in range(POOL):
            h, const = _hashmix(entropy[i_src], const)
            pool[i_dst] = _mix(pool[i_dst], h)
    words = np.zeros(8, dtype=np.uint64)  # generate_state(4, uint64): 8 uint32 words
    const = INIT_B
    for i in range(8):
        v = (pool[i % POOL] ^ const) & U32
        const = (const * MULT_B) & U32
        v = (v * const) & U32
        words[i] = v ^ (v >> XSHIFT)
    out = np.zeros(4, dtype=np.uint64)
    for i in range(4):  # the uint32 words viewed as uint64, little-endian
        out[i] = words[2 * i] | (words[2 * i + 1] << np.uint64(32))
    return out


@intrinsic
def _mulhi(typingctx, a, b):
    """The high 64 bits of the 128-bit product of two uint64 (LLVM's i128: one multiply)."""
    sig = types.uint64(types.uint64, types.uint64)

    def codegen(context, builder, signature, args):
        wide = ir.IntType(128)
        p = builder.mul(builder.zext(args[0], wide), builder.zext(args[1], wide))
        return builder.trunc(builder.lshr(p, ir.Constant(wide, 64)), ir.IntType(64))

    return sig, codegen


@numba.njit(cache=True, nogil=True, inline="always")
def _step(s_hi, s_lo, i_hi, i_lo):
    """state * MULT + inc, mod 2^128."""
    hi, lo = _mulhi(s_lo, MULT_LO), s_lo * MULT_LO
    hi = hi + s_lo * MULT_HI + s_hi * MULT_LO
    lo2 = lo + i_lo
    return hi + i_hi + (np.uint64(1) if lo2 < lo else np.uint64(0)), lo2


@numba.njit(cache=True, nogil=True, inline="always")
def _output(s_hi, s_lo):
    """XSL-RR: (hi ^ lo) rotated right by hi's top 6 bits."""
    x, rot = s_hi ^ s_lo, s_hi >> np.uint64(58)
    return (x >> rot) | (x << ((np.uint64(64) - rot) & np.uint64(63)))


@numba.njit(cache=True, nogil=True)
def _seeded(entropy):
    """PCG64(SeedSequence of these entropy words)'s state and increment (pcg64_set_seed: state
    and increment from generate_state's words, high word first; pcg_setseq_128_srandom_r)."""
    w, one = seed_words(entropy), np.uint64(1)
    i_hi, i_lo = (w[2] << one) | (w[3] >> np.uint64(63)), (w[3] << one) | one
    s_hi, s_lo = _step(np.uint64(0), np.uint64(0), i_hi, i_lo)
    lo = s_lo + w[1]
    s_hi, s_lo = s_hi + w[0] + (one if lo < s_lo else np.uint64(0)), lo
    s_hi, s_lo = _step(s_hi, s_lo, i_hi, i_lo)
    return s_hi, s_lo, i_hi, i_lo


@numba.njit(cache=True, nogil=True, inline="always")
def _next(s_hi, s_lo, i_hi, i_lo):
    """PCG64's next uint64 (step, then the output of the new state) and the new state."""
    s_hi, s_lo = _step(s_hi, s_lo, i_hi, i_lo)
    return s_hi, s_lo, _output(s_hi, s_lo)


@numba.njit(cache=True, nogil=True, inline="always")
def _double(s_hi, s_lo, i_hi, i_lo):
    """next_double: the top 53 bits of the next uint64, in [0, 1)."""
    s_hi, s_lo, r = _next(s_hi, s_lo, i_hi, i_lo)
    return s_hi, s_lo, (r >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@numba.njit(cache=True, nogil=True, inline="always")
def _normal(s_hi, s_lo, i_hi, i_lo):
    """random_standard_normal (distributions.c): the next standard normal and the new state."""
    one = np.uint64(1)
    while True:
        s_hi, s_lo, r = _next(s_hi, s_lo, i_hi, i_lo)
        idx = r & np.uint64(0xFF)
        r >>= np.uint64(8)
        rabs = (r >> one) & np.uint64(0x000FFFFFFFFFFFFF)
        # rabs < 2^52 converts as a signed integer (one instruction, the same double), and the
        # sign is a factor of the table below, not a branch (mispredicted at every other draw):
        # 6.1 -> 2.8 us for a run's 602 normals, the same numbers
        x = np.float64(np.int64(rabs)) * wi_double[idx] * SIGNS[r & one]
        if rabs < ki_double[idx]:
            return s_hi, s_lo, x
        if idx == 0:  # the tail, beyond ziggurat_nor_r
            while True:
                s_hi, s_lo, u1 = _double(s_hi, s_lo, i_hi, i_lo)
                s_hi, s_lo, u2 = _double(s_hi, s_lo, i_hi, i_lo)
                xx = -ziggurat_nor_inv_r * np.log1p(-u1)
                yy = -np.log1p(-u2)
                if yy + yy > xx * xx:
                    x = -(ziggurat_nor_r + xx) if (rabs >> np.uint64(8)) & one else \
                        ziggurat_nor_r + xx
                    return s_hi, s_lo, x
        s_hi, s_lo, u = _double(s_hi, s_lo, i_hi, i_lo)  # the wedge
        if (fi_double[idx - one] - fi_double[idx]) * u + fi_double[idx] < np.exp(-0.5 * x * x):
            return s_hi, s_lo, x


@numba.njit(cache=True, nogil=True)
def standard_normal_rows(seeds, out):
    """out[i] = default_rng([seeds[i], 0]).standard_normal(out.shape[1]), each row its seed's
    (seeds from 0 to 2^32 - 1: one entropy word each)."""
    entropy = np.zeros(2, dtype=np.uint64)
    for i in range(out.shape[0]):
        entropy[0] = np.uint64(seeds[i])
        s_hi, s_lo, i_hi, i_lo = _seeded(entropy)
        for j in range(out.shape[1]):
            s_hi, s_lo, out[i, j] = _normal(s_hi, s_lo, i_hi, i_lo)


@numba.njit(cache=True, nogil=True, inline="always")
def _uint32(s_hi, s_lo, i_hi, i_lo, held):
    """PCG64's next_uint32: the high half of the last 64-bit draw when one is held (held >= 0),
    else the low half of a new one (whose high half is then held)."""
    if held >= 0:
        return s_hi, s_lo, np.uint64(held), -1
    s_hi, s_lo, r = _next(s_hi, s_lo, i_hi, i_lo)
    return s_hi, s_lo, r & U32, np.int64(r >> np.uint64(32))


@numba.njit(cache=True, nogil=True)
def _lemire(s_hi, s_lo, i_hi, i_lo, held, rng):
    """A scalar integers(0, rng + 1), rng < 2^32 - 1 (buffered_bounded_lemire_uint32 on
    next_uint32: Lemire's multiply, rejection below the threshold)."""
    excl = rng + np.uint64(1)
    s_hi, s_lo, x, held = _uint32(s_hi, s_lo, i_hi, i_lo, held)
    m = x * excl
    if (m & U32) < excl:
        threshold = (U32 - rng) % excl
        while (m & U32) < threshold:
            s_hi, s_lo, x, held = _uint32(s_hi, s_lo, i_hi, i_lo, held)
            m = x * excl
    return s_hi, s_lo, held, m >> np.uint64(32)


@numba.njit(cache=True, nogil=True)
def sweep_draws(seed, first, normal, a, b, n_seeds, values, seeds):
    """engine.sweep.plan's draws of runs first .. first + len(values) - 1: run i's generator is
    default_rng(SeedSequence(seed, spawn_key=(i,))) (seed and i below 2^32); values[r, j] its
    j-th varied value, normal(a[j], b[j]) if normal[j] else uniform(a[j], b[j]); then seeds[r, m]
    its n_seeds noise seeds, integers(0, 2**31 - 1)."""
    entropy = np.zeros(5, dtype=np.uint64)
    entropy[0] = np.uint64(seed)
    for r in range(values.shape[0]):
        entropy[4] = np.uint64(first + r)
        s_hi, s_lo, i_hi, i_lo = _seeded(entropy)
        for j in range(values.shape[1]):
            if normal[j]:
                s_hi, s_lo, x = _normal(s_hi, s_lo, i_hi, i_lo)
                values[r, j] = a[j] + b[j] * x
            else:
                s_hi, s_lo, u = _double(s_hi, s_lo, i_hi, i_lo)
                values[r, j] = a[j] + (b[j] - a[j]) * u
        held = np.int64(-1)  # no 32-bit half held (has_uint32 = 0)
        for m in range(n_seeds):  # high 2^31 - 1, exclusive
            s_hi, s_lo, held, k = _lemire(s_hi, s_lo, i_hi, i_lo, held, np.uint64(2**31 - 2))
            seeds[r, m] = np.int64(k)
