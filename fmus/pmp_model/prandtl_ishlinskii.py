"""Prandtl-Ishlinskii (PI) hysteresis model of play operators and its analytic inverse.

Play operator with threshold r (Krasnosel'skii-Pokrovskii):

    z[k] = max(v[k] - r, min(v[k] + r, z[k-1])),   z[-1] = 0

PI model: y[k] = sum_i w_i * z_i[k], thresholds 0 = r_0 < r_1 < ... (r_0 = 0 makes z_0 = v, the
linear part). Its inverse is again a PI model (Kuhnen 2003, "Modeling, identification and
compensation of complex hysteretic nonlinearities"):

    r'_j = sum_{i<=j} w_i (r_j - r_i),   w'_0 = 1/w_0,
    w'_j = -w_j / ((w_0 + ... + w_j)(w_0 + ... + w_{j-1}))

valid while every partial sum w_0 + ... + w_j is positive (the loop is monotone).
"""
import numpy as np

from ._check import finite
from .bouc_wen import BoucWen


def pi_step(z, r, w, v):
    """One sample of the PI model: every play operator z_i advances by input v in place (the one
    place the operator is written), returns sum_i w_i * z_i."""
    y = 0.0
    for i in range(len(r)):
        lo = v - r[i]
        hi = v + r[i]
        zi = z[i]
        zi = hi if zi > hi else (lo if zi < lo else zi)
        z[i] = zi
        y += w[i] * zi
    return y


def play_operators(v, thresholds, z0=None):
    """Outputs of play operators over an input sequence: array of shape (len(v), len(thresholds))."""
    r = [float(x) for x in thresholds]
    z = [0.0] * len(r) if z0 is None else [float(x) for x in z0]
    w = [0.0] * len(r)  # the operators alone: their weighted sum is not needed
    out = []
    for vk in np.asarray(v, dtype=float).tolist():
        pi_step(z, r, w, vk)
        out.append(list(z))
    return np.array(out, dtype=float).reshape(-1, len(r))


def check_pi(thresholds, weights, prefix="pi_"):
    r = [finite(f"{prefix}r[{i + 1}]", x) for i, x in enumerate(thresholds)]
    w = [finite(f"{prefix}w[{i + 1}]", x) for i, x in enumerate(weights)]
    if len(r) != len(w) or not r:
        raise ValueError(f"parameters {prefix}r and {prefix}w: need the same non-zero count "
                         f"(got {len(r)} and {len(w)})")
    if r[0] != 0.0:
        raise ValueError(f"parameter {prefix}r[1] = {r[0]!r}: must be 0 (the linear operator)")
    for i in range(1, len(r)):
        if not r[i] > r[i - 1]:
            raise ValueError(f"parameter {prefix}r[{i + 1}] = {r[i]!r}: thresholds must increase")
    s = 0.0
    for i, wi in enumerate(w):
        s += wi
        if not s > 0.0:
            raise ValueError(f"parameter {prefix}w[{i + 1}] = {wi!r}: the partial sum w[1]+...+w[{i + 1}] "
                             f"= {s!r} must be > 0 for the PI model to be invertible")
    return r, w


class PrandtlIshlinskii:
    """PI model y = sum w_i * Play_{r_i}[v], stepping sample by sample."""

    def __init__(self, thresholds, weights, prefix="pi_"):
        self.r, self.w = check_pi(thresholds, weights, prefix)
        self.z = [0.0] * len(self.r)  # the operators' state, advanced in place by pi_step

    def reset(self):
        self.z[:] = [0.0] * len(self.r)

    def step(self, v):
        return pi_step(self.z, self.r, self.w, v)

    def simulate(self, v):
        z, r, w = self.z, self.r, self.w
        return np.array([pi_step(z, r, w, x) for x in np.asarray(v, float).tolist()])

    def inverse(self):
        """The analytic inverse as a PrandtlIshlinskii object (Kuhnen's formulas above)."""
        r, w = self.r, self.w
        n = len(r)
        r_inv = [sum(w[i] * (r[j] - r[i]) for i in range(j + 1)) for j in range(n)]
        w_inv = [1.0 / w[0]]
        for j in range(1, n):
            sj = sum(w[:j + 1])
            sj1 = sum(w[:j])
            w_inv.append(-w[j] / (sj * sj1))
        return PrandtlIshlinskii(r_inv, w_inv, prefix="pi_inverse_")

    def get_state(self):
        return {"z": list(self.z)}

    def set_state(self, state):
        self.z[:] = [float(x) for x in state["z"]]


def uniform_thresholds(v_max, n):
    """n thresholds r_i = i * v_max / n, i = 0..n-1 (the usual equal spacing over the input span)."""
    return [i * float(v_max) / n for i in range(n)]


def fit_weights(v, y, thresholds, skip=0):
    """PI weights by non-negative least squares on the play-operator outputs (y ~ Z @ w, w >= 0).

    The operators run over the whole input (they need its history); the first `skip` samples
    (the initial transient, first period) are left out of the fit.
    """
    from scipy.optimize import nnls  # why: scipy.optimize takes ~0.5 s to import; fitting only
    Z = play_operators(v, thresholds)[skip:]
    w, residual = nnls(Z, np.asarray(y, dtype=float)[skip:])
    return w, residual


# Default PI model of the default platform's static loop: 10 operators 0.4 V apart (the BW loop
# turns within a few volts of a reversal, so wider spacing fits it poorly), weights fitted by
# fit_weights to BoucWen() on the identification sine (`default_fit`; the test of the core
# refits them from cosim.references' Sine and checks these constants against the fresh fit).
PI_DEFAULT_THRESHOLDS = uniform_thresholds(4.0, 10)
PI_DEFAULT_WEIGHTS = [0.415200887997963, 0.45058679318845585, 0.1344643569511548, 0.06490513486096978, 0.020068222854402167, 0.008787472673437295, 0.0027815222827360544, 0.0017970086964156434, 0.00023122988960111568, 0.0]


def default_fit(v):
    """Refit the default weights from the identification sine v (3 s at DT of `Sine(amplitude=18,
    frequency=1)` of cosim.references, which generates it): BoucWen()'s response to it, first
    period skipped. Regenerate the constants above with `default_fit(v)` on that signal."""
    y = BoucWen().simulate(v)
    return fit_weights(v, y, PI_DEFAULT_THRESHOLDS, skip=10000)[0]
