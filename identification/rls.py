"""Recursive least squares for the linear dynamic block (paper section 2.3), Hammerstein style.

ARX model from the Bouc-Wen output w (computed from u with the identified BW parameters) to the
measured displacement y:

    y[k] + a1*y[k-1] + ... + a_na*y[k-na] = b1*w[k-nk] + ... + b_nb*w[k-nk-nb+1] + e[k]

The ZOH discretisation of the second-order G(s) of docs/model.md is exactly
(b1*z^-1 + b2*z^-2) / (1 + a1*z^-1 + a2*z^-2): na = 2, nb = 2, nk = 1 represent it exactly, so
noiseless data give it back to rounding.

RLS with forgetting factor lambda (Ljung, System Identification, eq. 11.12):

    K[k]     = P[k-1] phi[k] / (lambda + phi[k]' P[k-1] phi[k])
    theta[k] = theta[k-1] + K[k] (y[k] - phi[k]' theta[k-1])
    P[k]     = (P[k-1] - K[k] phi[k]' P[k-1]) / lambda

with covariance reset (P back to p0*I every `reset_every` samples, or when trace(P) falls below
`reset_trace`) so that a forgetting estimator keeps tracking.

Measurement noise on y enters the ARX regressors (the past outputs) and biases the equation-error
estimate: with 10 nm noise the poles of a 1-100 Hz sweep move from 1.5 kHz to about 4.5 kHz
(the in-band response stays right, the fn and zeta read from it do not). `iv_iterations`
refinements by recursive instrumental variables (Ljung, eq. 11.46; Young's refined IV idea)
remove that bias: the instrument vector takes the past outputs from the previous estimate
simulated on w, which is noise free, and the same recursion runs with
K = P zeta / (lambda + phi' P zeta), P = (P - K phi' P) / lambda.
"""
import math

import numba
import numpy as np

from fmus.pmp_model._check import shown  # numpy scalars as numbers in messages
from fmus.pmp_model.linear import DT, LinearBlock


@numba.njit(cache=True)
def _rls(x, y, yz, na, nb, nk, unit_dc, lam, p0, reset_every, reset_trace, theta0):
    """Run (instrumental-variable) RLS over the whole record; returns theta and the errors.

    theta = [a1..a_na, b1..b_nb]; with unit_dc the last b is not estimated but follows from
    sum(b) = 1 + sum(a) (unit DC gain), which turns the regression into
    y[k] - xL = sum_i a_i (xL - y[k-i]) + sum_{j<nb} b_j (x[k-nk-j+1] - xL),  xL = x[k-nk-nb+1].
    The instrument vector zeta is phi with the past outputs taken from yz; yz = y is plain RLS.
    """
    n = theta0.shape[0]
    theta = theta0.copy()
    P = np.eye(n) * p0
    phi = np.zeros(n)
    zeta = np.zeros(n)
    Pz = np.zeros(n)
    phiP = np.zeros(n)
    start = max(na, nk + nb - 1)
    err = np.zeros(y.shape[0])
    since_reset = 0
    for k in range(start, y.shape[0]):
        xL = x[k - nk - nb + 1] if unit_dc else 0.0
        for i in range(na):
            phi[i] = xL - y[k - 1 - i]
            zeta[i] = xL - yz[k - 1 - i]
        for j in range(n - na):
            phi[na + j] = x[k - nk - j] - xL
            zeta[na + j] = phi[na + j]
        yhat = 0.0
        for i in range(n):
            yhat += phi[i] * theta[i]
        e = y[k] - xL - yhat
        err[k] = e
        denom = lam
        for i in range(n):
            s = 0.0
            r = 0.0
            for j in range(n):
                s += P[i, j] * zeta[j]
                r += phi[j] * P[j, i]
            Pz[i] = s
            phiP[i] = r
            denom += phi[i] * s
        for i in range(n):
            theta[i] += Pz[i] / denom * e
        for i in range(n):
            for j in range(n):
                P[i, j] = (P[i, j] - Pz[i] * phiP[j] / denom) / lam
        since_reset += 1
        if reset_every > 0 and since_reset >= reset_every:
            P = np.eye(n) * p0
            since_reset = 0
        elif reset_trace > 0.0:
            tr = 0.0
            for i in range(n):
                tr += P[i, i]
            if tr < reset_trace:
                P = np.eye(n) * p0
                since_reset = 0
    return theta, err


class ARXRLS:
    """ARX(na, nb, nk) estimator by RLS; fit(w, y) learns a_, b_ and linear_ (a LinearBlock).

    unit_dc: constrain the DC gain to 1 (default). In a Hammerstein model the gain of the linear
    block and the scale of the static block are not separately identifiable (G/c after c*BW
    gives the same output); docs/model.md fixes G's DC gain to 1, and the constraint keeps the
    alternation with the Bouc-Wen fit from drifting along that direction.

    lam: forgetting factor (1 = ordinary recursive least squares); p0: initial and reset
    covariance scale; reset_every: samples between covariance resets (0: never); reset_trace:
    reset when trace(P) falls below this (0: never). iv_iterations: instrumental-variable
    refinements after the plain RLS pass (0: plain RLS only). dt: sample time of the result.
    """

    def __init__(self, na=2, nb=2, nk=1, unit_dc=True, lam=1.0, p0=1e8, reset_every=0,
                 reset_trace=0.0, iv_iterations=2, dt=DT):
        self.na, self.nb, self.nk = int(na), int(nb), int(nk)
        self.unit_dc = bool(unit_dc)
        if self.na < 0 or self.nb < 1 or self.nk < 0:
            raise ValueError(f"ARX orders: need na >= 0, nb >= 1, nk >= 0 (got na={na}, nb={nb}, "
                             f"nk={nk})")
        if not 0.0 < lam <= 1.0:
            raise ValueError(f"RLS forgetting factor lambda = {shown(lam)}: must be in (0, 1]")
        if not p0 > 0.0:
            raise ValueError(f"RLS p0 = {shown(p0)}: must be > 0")
        self.lam, self.p0 = float(lam), float(p0)
        self.reset_every, self.reset_trace = int(reset_every), float(reset_trace)
        self.iv_iterations = int(iv_iterations)
        self.dt = float(dt)

    def fit(self, w, y):
        w = np.ascontiguousarray(w, dtype=float)
        y = np.ascontiguousarray(y, dtype=float)
        if w.shape != y.shape or w.ndim != 1:
            raise ValueError(f"RLS: w and y must be 1-D of equal length (got {w.shape}, {y.shape})")
        if len(y) <= 10 * (self.na + self.nb + self.nk):
            raise ValueError(f"RLS: {len(y)} samples are too few for ARX({self.na}, {self.nb}, "
                             f"{self.nk})")
        theta0 = np.zeros(self.na + self.nb - (1 if self.unit_dc else 0))
        # no mean removal: the plant has unit DC gain and no offset, and the DC carries the gain
        yz = y
        for it in range(1 + max(self.iv_iterations, 0)):
            theta, self.errors_ = _rls(w, y, yz, self.na, self.nb, self.nk, self.unit_dc,
                                       self.lam, self.p0, self.reset_every, self.reset_trace,
                                       theta0)
            self._set_theta(theta)
            if it < self.iv_iterations:
                sim = self.linear_.copy()
                sim.reset(float(w[0]))  # the record starts at rest or in a steady state
                yz = np.ascontiguousarray(sim.simulate(w))
                if not np.all(np.isfinite(yz)):  # an unstable estimate gives no instruments
                    break
        skip = max(self.na, self.nk + self.nb - 1)
        self.rms_prediction_error_ = float(np.sqrt(np.mean(self.errors_[skip:] ** 2)))
        return self

    def _set_theta(self, theta):
        a = np.concatenate([[1.0], theta[:self.na]])
        b = theta[self.na:]
        if self.unit_dc:
            b = np.append(b, np.sum(a) - np.sum(b))
        self.a_ = a
        self.b_ = np.concatenate([np.zeros(self.nk), b])
        self.theta_ = np.concatenate([a[1:], b])
        self.linear_ = self.to_linear_block()

    def to_linear_block(self):
        """The estimate as a LinearBlock b(z)/a(z) (equal lengths: powers of z^-1 and of z alike);
        fn_ and zeta_ from its poles (the block derives them itself)."""
        n = max(len(self.a_), len(self.b_))
        b = np.concatenate([self.b_, np.zeros(n - len(self.b_))])
        a = np.concatenate([self.a_, np.zeros(n - len(self.a_))])
        block = LinearBlock(b, a, self.dt)
        try:
            fn, zeta = block.natural_frequency_and_damping()
        except Exception:  # a real-pole or unstable estimate has no meaningful (fn, zeta)
            fn, zeta = math.nan, math.nan
        self.fn_, self.zeta_ = float(fn), float(zeta)
        return block


def frequency_response_error(block, reference, f_hz):
    """Max magnitude error [dB] and max phase error [degree] of block against reference at f_hz."""
    h = block.frequency_response(f_hz)
    h0 = reference.frequency_response(f_hz)
    mag = 20.0 * np.log10(np.abs(h) / np.abs(h0))
    ph = np.degrees(np.angle(h / h0))
    return float(np.max(np.abs(mag))), float(np.max(np.abs(ph)))
