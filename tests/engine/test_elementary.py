"""engine.elementary.expm1 against libm's (math.expm1): within 2 ulp on a million points, and
libm's own answer at the special values and outside the table."""
import math

import numba
import numpy as np
import pytest

from engine import elementary


@numba.njit
def _expm1_all(xs, out):
    for i in range(xs.size):
        out[i] = elementary.expm1(xs[i])


def expm1(xs):
    xs = np.asarray(xs, dtype=float)
    out = np.empty_like(xs)
    _expm1_all(xs, out)
    return out


def ulps(xs):
    got = expm1(xs)
    want = np.array([math.expm1(x) for x in xs.tolist()])
    return np.abs(got - want) / np.spacing(np.abs(want))


def test_within_two_ulp_of_libm_over_the_table():
    rng = np.random.default_rng(7)
    xs = np.concatenate([
        rng.uniform(-elementary.XMAX, elementary.XMAX, 400_000),
        -np.exp(rng.uniform(-40.0, math.log(elementary.XMAX), 300_000)),  # small to large, < 0
        np.exp(rng.uniform(-40.0, math.log(elementary.XMAX), 300_000)),   # and > 0
    ])
    u = ulps(xs)
    assert u.max() <= 2.0
    assert (u == 0.0).mean() > 0.6  # mostly libm's double itself


def test_the_reduction_boundaries_and_the_table_ends():
    step = math.log(2.0) / elementary.N
    k = np.arange(-elementary._K0 + 1, elementary._K0)
    edges = (k + 0.5) * step  # where the rounding of x*N/ln2 turns over
    xs = np.concatenate([np.nextafter(edges, -np.inf), edges, np.nextafter(edges, np.inf)])
    xs = xs[np.abs(xs) < elementary.XMAX]
    assert ulps(xs).max() <= 2.0
    ends = [np.nextafter(elementary.XMAX, 0.0), elementary.XMAX, -elementary.XMAX,
            np.nextafter(-elementary.XMAX, 0.0), 3.0, -3.0, -40.0, -800.0, 700.0]
    assert ulps(np.array(ends)).max() <= 2.0


def test_results_just_inside_a_power_of_two():
    # |expm1(x)| just below 2^-j with 2^(k/N) - 1 above it: the worst points (2 ulp of libm's)
    rng = np.random.default_rng(8)
    xs = np.concatenate([math.log1p(s * 2.0 ** -j) - s * rng.uniform(0, 2e-4, 20_000) * 2.0 ** -j
                         for j in range(1, 12) for s in (1.0, -1.0)])
    u = ulps(xs)
    assert u.max() <= 2.0
    assert u.max() == 2.0  # the bound is reached: these points test it


@pytest.mark.parametrize("x, want", [(0.0, 0.0), (-0.0, -0.0), (1e-300, 1e-300), (-1e-300, -1e-300),
                                     (5e-324, 5e-324), (-5e-324, -5e-324), (-math.inf, -1.0),
                                     (math.inf, math.inf), (1e-17, 1e-17)])
def test_special_values(x, want):
    got = expm1([x])[0]
    assert got == want and math.copysign(1.0, got) == math.copysign(1.0, want)


def test_nan_stays_nan():
    assert math.isnan(expm1([math.nan])[0])


def test_the_table_is_two_to_the_k_over_n_and_that_minus_one():
    t = elementary._TABLE.reshape(-1, 2)
    k = np.arange(-elementary._K0, elementary._K0 + 1)
    assert t[elementary._K0].tolist() == [1.0, 0.0]
    np.testing.assert_allclose(t[:, 0], 2.0 ** (k / elementary.N), rtol=2e-16)
    np.testing.assert_allclose(t[:, 1], np.expm1(k * math.log(2.0) / elementary.N), rtol=4e-16)


def test_the_table_is_correctly_rounded_as_decimal_powers_give_it():
    """The products of 2^(1/N) give the table that 60-digit fractional powers give, to the bit."""
    from decimal import Decimal, localcontext
    with localcontext() as ctx:
        ctx.prec = 60
        octave = [Decimal(2) ** (Decimal(j) / elementary.N) for j in range(elementary.N)]
        want = []
        for k in range(-elementary._K0, elementary._K0 + 1):
            m, j = divmod(k, elementary.N)
            p = octave[j] * Decimal(2) ** m
            want += [float(p), float(p - 1)]
    assert elementary._TABLE.tolist() == want
