"""Static Bouc-Wen hysteresis (paper eqs. 1-3) and its inverse (eq. 12), discrete form of docs/model.md.

Forward, driven by the increment of its input each sample (n = 1 by default):

    H[k] = H[k-1] + alpha*dv - beta*|dv|*|H[k-1]|^(n-1)*H[k-1] - gamma*dv*|H[k-1]|^n,  dv = v[k]-v[k-1]
    w[k] = d*v[k] + H[k]

Inverse (IBW), driven by the desired displacement r, with the opposite output sign:

    u[k] = d'*r[k] - H'[k]     (H' from the same recursion with a', b', g')

Kernel form (docs/model.md, "Kernel form"): `bw_increment` is the one place the recursion is
written and `bw_step` the one place the block's output is; both are plain functions of floats and
an indexable state s = [H, v_prev] and a parameter tuple p = (d, alpha, beta, gamma, n, sign), so that numba
compiles the very same functions (engine/jit.py). The classes keep their state in those lists.
"""
import math

import numpy as np

from ._check import finite

# The paper's identified values (section 2.2 and 3.1).
BW_DEFAULTS = {"d": 1.0988, "alpha": -0.5257, "beta": 1.0185, "gamma": -0.2077}
IBW_DEFAULTS = {"d": 0.9050, "alpha": -0.4448, "beta": 1.0806, "gamma": -0.1527}


# Largest input increment taken in one go. The one-step recursion is explicit Euler in v and
# diverges once |dv| > 2/(beta + |gamma|) (about 1.6 V with the defaults, while a 100 Hz sine of
# 18 V moves 1.1 V a sample and a saturating controller 150 V): a larger increment is split into
# equal parts, i.e. the same recursion on a finer grid of v. Below it the recursion is the one of
# docs/model.md to the bit (the 1 Hz identification sine moves at most 0.011 V a sample).
DV_SPLIT = 0.25


def bw_increment_n(H, dv, alpha, beta, gamma, n):
    """H[k] from H[k-1] over the input increment dv: the recursion of eq. 1 for any n >= 1.

    |dv| > DV_SPLIT is taken in m equal parts (the same recursion on a finer grid of v).
    """
    adv = abs(dv)
    m = 1 if adv <= DV_SPLIT else int(adv / DV_SPLIT) + 1
    h = dv / m
    ah = abs(h)
    for _ in range(m):
        aH = abs(H)
        H = H + alpha * h - beta * ah * aH ** (n - 1.0) * H - gamma * h * aH ** n
    return H


def bw_increment(H, dv, alpha, beta, gamma):
    """One sample of the n = 1 Bouc-Wen recursion (eq. 3, docs/model.md): H[k] from H[k-1]."""
    return bw_increment_n(H, dv, alpha, beta, gamma, 1.0)  # |H|**0 == 1, |H|**1 == |H| exactly


def bw_step(s, p, v):
    """One sample of the block (eq. 2): advances s = [H, v_prev] by input v, returns d*v + sign*H.

    p = (d, alpha, beta, gamma, n, sign): sign is +1 for the forward block, -1 for the inverse.
    """
    dv = v - s[1]
    if p[4] == 1.0:
        H = bw_increment(s[0], dv, p[1], p[2], p[3])
    else:
        H = bw_increment_n(s[0], dv, p[1], p[2], p[3], p[4])
    s[0] = H
    s[1] = v
    return p[0] * v + p[5] * H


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
        raise ValueError(f"parameter {prefix}n = {n!r}: must be >= 1")
    return d, alpha, beta, gamma, n


class BoucWen:
    """Static Bouc-Wen block, forward direction: v [V] in, w [um] out (eq. 2).

    The state is s = [H, v_prev] (a list: the kernel `bw_step` advances it in place). The first
    sample after a reset uses v_prev = v0 (default 0 V: the platform starts at rest and unpowered).
    """

    sign = 1.0  # w = d*v + sign*H; the inverse uses -1

    def __init__(self, d=BW_DEFAULTS["d"], alpha=BW_DEFAULTS["alpha"], beta=BW_DEFAULTS["beta"],
                 gamma=BW_DEFAULTS["gamma"], n=1.0, v0=0.0, H0=0.0, prefix=""):
        self.d, self.alpha, self.beta, self.gamma, self.n = check_bw_parameters(
            d, alpha, beta, gamma, n, prefix)
        self.v0 = finite(prefix + "v0", v0)
        self.H0 = finite(prefix + "H0", H0)
        self.p = (self.d, self.alpha, self.beta, self.gamma, self.n, self.sign)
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
                 gamma=IBW_DEFAULTS["gamma"], n=1.0, v0=0.0, H0=0.0, prefix=""):
        super().__init__(d, alpha, beta, gamma, n, v0, H0, prefix)


def bw_loop_bound(alpha, beta, gamma, n=1.0):
    """Upper bound of |H| for a bounded parameter set: (|alpha| / (beta - |gamma|))^(1/n)."""
    return (abs(alpha) / (beta - abs(gamma))) ** (1.0 / n) if beta > abs(gamma) else math.inf
