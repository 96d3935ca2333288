"""Static Bouc-Wen hysteresis (paper eqs. 1-3) and its inverse (eq. 12), discrete form of DESIGN.md.

Forward, driven by the increment of its input each sample (n = 1 by default):

    H[k] = H[k-1] + alpha*dv - beta*|dv|*|H[k-1]|^(n-1)*H[k-1] - gamma*dv*|H[k-1]|^n,  dv = v[k]-v[k-1]
    w[k] = d*v[k] + H[k]

Inverse (IBW), driven by the desired displacement r, with the opposite output sign:

    u[k] = d'*r[k] - H'[k]     (H' from the same recursion with a', b', g')

`bw_increment` is the one place the recursion is written. It takes plain floats or numpy arrays
(a whole CMTPDE population at once), and identification compiles the very same function with
numba; the FMUs call it through `BoucWen.step`.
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
# equal parts, i.e. the same recursion on a finer grid of v. Below it the recursion is DESIGN's,
# to the bit (the 1 Hz identification sine moves at most 0.011 V a sample).
DV_SPLIT = 0.25


def bw_increment(H, dv, alpha, beta, gamma):
    """One sample of the n = 1 Bouc-Wen recursion (eq. 3, DESIGN.md): returns H[k] from H[k-1].

    dv is a scalar; H and the parameters may be arrays (a population evaluated at once).
    """
    adv = abs(dv)
    if adv > DV_SPLIT:
        m = int(adv / DV_SPLIT) + 1
        h = dv / m
        ah = abs(h)
        for _ in range(m):
            H = H + alpha * h - beta * ah * H - gamma * h * abs(H)
        return H
    return H + alpha * dv - beta * adv * H - gamma * dv * abs(H)


def bw_increment_n(H, dv, alpha, beta, gamma, n):
    """The general-n recursion (eq. 1): |H|^(n-1)*H and |H|^n; equals bw_increment for n = 1."""
    m = int(abs(dv) / DV_SPLIT) + 1 if abs(dv) > DV_SPLIT else 1
    h = dv / m
    for _ in range(m):
        aH = abs(H)
        H = H + alpha * h - beta * abs(h) * aH ** (n - 1.0) * H - gamma * h * aH ** n
    return H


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

    The state is (H, v_prev). The first sample after a reset uses v_prev = v0 (default 0 V: the
    platform starts at rest and unpowered).
    """

    sign = 1.0  # w = d*v + sign*H; the inverse uses -1

    def __init__(self, d=BW_DEFAULTS["d"], alpha=BW_DEFAULTS["alpha"], beta=BW_DEFAULTS["beta"],
                 gamma=BW_DEFAULTS["gamma"], n=1.0, v0=0.0, H0=0.0, prefix=""):
        self.d, self.alpha, self.beta, self.gamma, self.n = check_bw_parameters(
            d, alpha, beta, gamma, n, prefix)
        self.v0 = finite(prefix + "v0", v0)
        self.H0 = finite(prefix + "H0", H0)
        self.reset()

    @property
    def params(self):
        return {"d": self.d, "alpha": self.alpha, "beta": self.beta, "gamma": self.gamma}

    def reset(self):
        self.H = self.H0
        self.v_prev = self.v0

    def step(self, v):
        """Advance one sample with input v; return the block output."""
        dv = v - self.v_prev
        if self.n == 1.0:
            self.H = bw_increment(self.H, dv, self.alpha, self.beta, self.gamma)
        else:
            self.H = bw_increment_n(self.H, dv, self.alpha, self.beta, self.gamma, self.n)
        self.v_prev = v
        return self.d * v + self.sign * self.H

    def simulate(self, v):
        """Run the block over a whole input sequence from its present state; returns an array."""
        v = np.asarray(v, dtype=float)
        out = np.empty_like(v)
        step = self.step
        for k, vk in enumerate(v.tolist()):
            out[k] = step(vk)
        return out

    def get_state(self):
        return {"H": self.H, "v_prev": self.v_prev}

    def set_state(self, state):
        self.H = float(state["H"])
        self.v_prev = float(state["v_prev"])


class InverseBoucWen(BoucWen):
    """Inverse Bouc-Wen compensator (eq. 12): desired displacement r [um] in, voltage u [V] out."""

    sign = -1.0

    def __init__(self, d=IBW_DEFAULTS["d"], alpha=IBW_DEFAULTS["alpha"], beta=IBW_DEFAULTS["beta"],
                 gamma=IBW_DEFAULTS["gamma"], n=1.0, v0=0.0, H0=0.0, prefix=""):
        super().__init__(d, alpha, beta, gamma, n, v0, H0, prefix)


def bw_loop_bound(alpha, beta, gamma, n=1.0):
    """Upper bound of |H| for a bounded parameter set: (|alpha| / (beta - |gamma|))^(1/n)."""
    return (abs(alpha) / (beta - abs(gamma))) ** (1.0 / n) if beta > abs(gamma) else math.inf
