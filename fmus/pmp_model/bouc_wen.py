"""Static Bouc-Wen hysteresis (paper eqs. 1-3) and its inverse (eq. 12), discrete form of docs/model.md.

Forward, driven by the increment of its input each sample (n = 1 by default):

    dH = alpha*dv - beta*|dv|*|H|^(n-1)*H - gamma*dv*|H|^n,   dv = v[k] - v[k-1]
    w[k] = d*v[k] + H[k]

integrated over each sample's increment exactly for n = 1 (`bw_increment`, closed form) and by
sub-stepped explicit Euler for other n (`bw_increment_n`).

Inverse (IBW), driven by the desired displacement r, with the opposite output sign:

    u[k] = d'*r[k] - H'[k]     (H' from the same recursion with a', b', g')

Kernel form (docs/model.md, "Kernel form"): `bw_increment` is the one place the recursion is
written and `bw_step` the one place the block's output is; both are plain functions of floats and
an indexable state s = [H, v_prev] and a parameter tuple p = (d, alpha, beta, gamma, n, sign, d2), so that numba
compiles the very same functions (engine/jit.py). The classes keep their state in those lists.
"""
import math
from math import expm1, log1p  # module globals: one lookup less per sample (numba reads them alike)

import numpy as np

from ._check import finite, shown

# The paper's identified values (section 2.2 and 3.1).
BW_DEFAULTS = {"d": 1.0988, "alpha": -0.5257, "beta": 1.0185, "gamma": -0.2077}
IBW_DEFAULTS = {"d": 0.9050, "alpha": -0.4448, "beta": 1.0806, "gamma": -0.1527}


# n != 1 has no closed form: explicit Euler in v, in parts small enough that each moves H by at
# most this fraction of its relaxation (h * (beta + |gamma|) * |H|max^(n-1)): stable for any
# increment, first-order accurate.
EULER_FRACTION = 0.01


def bw_increment_n(H, dv, alpha, beta, gamma, n):
    """H[k] from H[k-1] over the input increment dv: the recursion of eq. 1 for any n >= 1, by
    explicit Euler in v sub-stepped after EULER_FRACTION (the n = 1 block uses bw_increment)."""
    bound = (abs(alpha) / (beta - abs(gamma))) ** (1.0 / n)
    aH = abs(H)
    rate = (beta + abs(gamma)) * (aH if aH > bound else bound) ** (n - 1.0)
    m = int(abs(dv) * rate / EULER_FRACTION) + 1
    h = dv / m
    ah = abs(h)
    for _ in range(m):
        aH = abs(H)
        H = H + alpha * h - beta * ah * aH ** (n - 1.0) * H - gamma * h * aH ** n
    return H


def bw_increment(H, dv, alpha, beta, gamma):
    """H[k] from H[k-1] over the input increment dv: eq. 3 (n = 1) integrated exactly.

    Over a monotone increment (s = sign(dv)) and while sigma = sign(H) holds, eq. 3 in xi = |v - v[k-1]|
    is linear: dH/dxi = s*(alpha - (beta*s + gamma*sigma)*H), an exponential approach with rate
    c = beta + gamma*s*sigma (> 0 as beta > |gamma|) to H* = alpha/(beta*s + gamma*sigma). If H* lies
    beyond zero, H crosses zero once, at xi0 = log1p(-H/H*)/c, and the rest of the increment runs
    on the other sign (whose H* has the same sign: no second crossing). Rate-independent: any split
    of an increment gives the same H to rounding, and stable for any |dv| (docs/model.md).
    """
    # x = |dv|, sa = s*alpha, g = gamma*s*sigma, with sigma the sign H has while it moves: its own,
    # or at H = 0 the way it leaves zero (that of s*alpha). Each sign of dv is its own branch, g
    # included: compiled, a select on dv's sign would put the division for H* on the closed loop's
    # serial chain (dv -> g -> c -> H*); behind a predicted branch it runs beside it (docs/scale.md)
    if dv > 0.0:
        x = dv
        sa = alpha
        g = gamma if H > 0.0 or (H == 0.0 and alpha > 0.0) else -gamma
    elif dv < 0.0:
        x = -dv
        sa = -alpha
        g = -gamma if H > 0.0 or (H == 0.0 and alpha < 0.0) else gamma
    else:
        return H if dv == 0.0 else dv  # dv is NaN: H becomes NaN, as the recursion makes it
    c = beta + g
    H_inf = sa / c
    if H < 0.0 < H_inf or H_inf < 0.0 < H:  # H* beyond zero: H crosses it once
        x0 = log1p(-H / H_inf) / c
        if x0 < x:
            x -= x0
            H = 0.0
            c = beta - g
            H_inf = sa / c
    return H - (H_inf - H) * expm1(-c * x)


def bw_step(s, p, v):
    """One sample of the block (eq. 2): advances s = [H, v_prev] by input v, returns
    d*v + d2*v^2 + sign*H.

    p = (d, alpha, beta, gamma, n, sign, d2): sign is +1 for the forward block, -1 for the
    inverse; d2 [um/V^2] is the asymmetry's polynomial input term (docs/model.md, "Asymmetry";
    0: the paper's symmetric block, the same samples to the bit).
    """
    d, alpha, beta, gamma, n, sign, d2 = p
    if n == 1.0:
        H = bw_increment(s[0], v - s[1], alpha, beta, gamma)
    else:
        H = bw_increment_n(s[0], v - s[1], alpha, beta, gamma, n)
    s[0] = H
    s[1] = v
    # sign is +1 or -1: adding or subtracting H is sign*H's value exactly, one multiply less on the
    # closed loop's chain
    w = d * v + H if sign > 0.0 else d * v - H
    if d2 != 0.0:  # a branch, not + 0.0*v*v: the symmetric block keeps its samples and latency
        w += d2 * v * v
    return w


def check_bw_parameters(d, alpha, beta, gamma, n=1.0, prefix=""):
    """Validate a Bouc-Wen parameter set; ValueError names the offending parameter.

    The loop stays bounded only when beta > |gamma| (then |H| <= (|alpha|/(beta-|gamma|))^(1/n)).
    """
    d = finite(prefix + "d", d)
    alpha = finite(prefix + "alpha", alpha)
    beta = finite(prefix + "beta", beta)
    gamma = finite(prefix + "gamma", gamma)
    n = finite(prefix + "n", n)
    if not beta > abs(gamma):
        raise ValueError(
            f"parameter {prefix}beta = {beta!r}: must be > |{prefix}gamma| = {abs(gamma)!r} "
            "(otherwise the hysteresis state H is unbounded)")
    if n < 1.0:
        raise ValueError(f"parameter {prefix}n = {shown(n)}: must be >= 1")
    return d, alpha, beta, gamma, n


class BoucWen:
    """Static Bouc-Wen block, forward direction: v [V] in, w [um] out (eq. 2).

    The state is s = [H, v_prev] (a list: the kernel `bw_step` advances it in place). The first
    sample after a reset uses v_prev = v0 (default 0 V: the platform starts at rest and unpowered).
    """

    sign = 1.0  # w = d*v + sign*H; the inverse uses -1

    def __init__(self, d=BW_DEFAULTS["d"], alpha=BW_DEFAULTS["alpha"], beta=BW_DEFAULTS["beta"],
                 gamma=BW_DEFAULTS["gamma"], n=1.0, v0=0.0, H0=0.0, prefix="", d2=0.0):
        self.d, self.alpha, self.beta, self.gamma, self.n = check_bw_parameters(
            d, alpha, beta, gamma, n, prefix)
        self.d2 = finite(prefix + "d2", d2)
        self.v0 = finite(prefix + "v0", v0)
        self.H0 = finite(prefix + "H0", H0)
        self.p = (self.d, self.alpha, self.beta, self.gamma, self.n, self.sign, self.d2)
        self.s = [self.H0, self.v0]

    @property
    def params(self):
        return {"d": self.d, "alpha": self.alpha, "beta": self.beta, "gamma": self.gamma}

    @property
    def H(self):
        return self.s[0]

    @property
    def v_prev(self):
        return self.s[1]

    def reset(self):
        self.s[0] = self.H0
        self.s[1] = self.v0

    def step(self, v):
        """Advance one sample with input v; return the block output."""
        return bw_step(self.s, self.p, v)

    def simulate(self, v):
        """Run the block over a whole input sequence from its present state; returns an array."""
        s, p = self.s, self.p
        return np.array([bw_step(s, p, vk) for vk in np.asarray(v, dtype=float).tolist()])

    def get_state(self):
        return {"H": self.s[0], "v_prev": self.s[1]}

    def set_state(self, state):
        self.s[0] = float(state["H"])
        self.s[1] = float(state["v_prev"])


class InverseBoucWen(BoucWen):
    """Inverse Bouc-Wen compensator (eq. 12): desired displacement r [um] in, voltage u [V] out."""

    sign = -1.0

    def __init__(self, d=IBW_DEFAULTS["d"], alpha=IBW_DEFAULTS["alpha"], beta=IBW_DEFAULTS["beta"],
                 gamma=IBW_DEFAULTS["gamma"], n=1.0, v0=0.0, H0=0.0, prefix="", d2=0.0):
        super().__init__(d, alpha, beta, gamma, n, v0, H0, prefix, d2)


def bw_loop_bound(alpha, beta, gamma, n=1.0):
    """Upper bound of |H| for a bounded parameter set: (|alpha| / (beta - |gamma|))^(1/n)."""
    return (abs(alpha) / (beta - abs(gamma))) ** (1.0 / n) if beta > abs(gamma) else math.inf
