"""The elementary functions the compiled kernels use in place of libm's (docs/scale.md, "expm1").

The closed loop is one serial chain per sample, y -> controller -> IBW -> u -> plant Bouc-Wen -> G
-> y, and each of the two Bouc-Wen steps on it ends in an expm1 (bouc_wen.bw_increment). glibc's
expm1 is the fdlibm code: argument reduction, a rational approximation and a division, about 50
cycles of latency, which was 40 of the loop's 75 ns a sample. engine/jit.py gives the compiled
kernels this `expm1` instead (the core's Python, which the FMUs run, keeps math.expm1). It is a
table-driven expm1 of about 24 cycles:

    x = k*ln2/N + r,  |r| <= ln2/(2N),  N = 256
    expm1(x) = 2^(k/N) * expm1(r) + (2^(k/N) - 1)

with both 2^(k/N) and 2^(k/N) - 1 tabulated correctly rounded for |x| < XMAX (so that the sum
does not cancel for small x: for k = 0 it is expm1(r) itself), expm1(r) a degree-5 Taylor
polynomial (remainder below 1e-17 relative), the reduction and the polynomial in fused
multiply-adds. Error: within 2 ulp of math.expm1 (tests/engine/test_elementary.py, on a million
points, the reduction's edges and results just inside a power of two, where 2 ulp is reached);
against exp(x) - 1 itself up to about 2.2 ulp (e.g. x = -0.0317485, a result just inside -2^-5:
2^(k/N) - 1 and the partial sum lie in the binade above, so their roundings count double).
Outside |x| < XMAX (|x| >= 2: inputs stepping a volt or more per sample) it is math.expm1. The
samples of the compiled engine then differ from the FMU path's in the last bits only; tests/engine
checks every scenario to 1e-12.
"""
import math
from decimal import Decimal, localcontext

import numba
import numpy as np
from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic

N = 256  # table points per octave: |r| <= ln2/512 keeps the polynomial at degree 5
XMAX = 2.0  # the table's range; beyond it math.expm1
_K0 = int(XMAX * N / math.log(2.0)) + 2  # |k| <= _K0 for |x| < XMAX


@intrinsic
def fma(typingctx, a, b, c):
    """a*b + c rounded once (LLVM's llvm.fma: the FMA instruction where the CPU has one)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        d = ir.DoubleType()
        f = builder.module.declare_intrinsic("llvm.fma", [d], ir.FunctionType(d, [d, d, d]))
        return builder.call(f, args)

    return sig, codegen


def _constants():
    """ln2/N as a head and tail, N/ln2, and the table [2^(k/N), 2^(k/N) - 1] for |k| <= _K0,
    each correctly rounded (computed in 60-digit decimal)."""
    with localcontext() as ctx:
        ctx.prec = 60
        step = Decimal(2).ln() / N
        head = float(step)
        # 2^(j/N) as successive products of 2^(1/N) (256 products at 60 digits are good to ~1e-57,
        # far below the half-ulp that rounds to float): the same table as Decimal's fractional
        # powers, in 1/7 of the time (0.17 s, paid by every process that loads a compiled loop)
        root = step.exp()
        octave = [Decimal(1)]
        for _ in range(1, N):
            octave.append(octave[-1] * root)
        table = np.empty(2 * (2 * _K0 + 1))
        for k in range(-_K0, _K0 + 1):
            m, j = divmod(k, N)
            p = octave[j] * Decimal(2) ** m
            table[2 * (k + _K0)] = float(p)
            table[2 * (k + _K0) + 1] = float(p - 1)
        return head, float(step - Decimal(head)), float(1 / step), table


# r = fma(kf, -LN2N_HI, x) rounds once, so the head needs no trailing zeros; the tail's product
# with k (<= 1.6e-16) is added to r to first order (its square terms are below 1e-19)
LN2N_HI, LN2N_LO, N_LN2, _TABLE = _constants()
_SHIFT = 1.5 * 2.0 ** 52  # x*N/ln2 + _SHIFT rounds x*N/ln2 to an integer in its low bits
_C2, _C3, _C4, _C5 = 1.0 / 2.0, 1.0 / 6.0, 1.0 / 24.0, 1.0 / 120.0  # expm1(r) = r + r^2*(C2 + ...)


@numba.njit(inline="always")
def expm1(x):
    """exp(x) - 1 within 2 ulp of libm's (the module's docstring); NaN, inf, +-0 and |x| >= XMAX as
    math.expm1 (the table's sum turns -0.0 into +0.0; C99 F.9.3.6 wants expm1(-0) = -0)."""
    if -XMAX < x < XMAX and x != 0.0:
        kf = fma(x, N_LN2, _SHIFT) - _SHIFT
        r = fma(kf, -LN2N_HI, x)
        i = 2 * (int(kf) + _K0)
        r2 = r * r
        q = fma(r2, fma(_C5, r, _C4), fma(_C3, r, _C2))
        scale = _TABLE[i]
        # scale*(r + r_lo + r2*q) + (scale - 1), the last product last: one fma after q
        return fma(scale * r2, q, fma(scale, fma(kf, -LN2N_LO, r), _TABLE[i + 1]))
    return math.expm1(x)
