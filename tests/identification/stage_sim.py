"""The stage family's simulation kernels (tests/identification/stages.py has the equations).

numpy and numba only, nothing of this project: tests/fixtures/foreign_stage ships this file as
the plant FMU's own simulation code, and Stage.simulate / Stage.measure call the same functions,
so the two give the same samples. A stage is a flat parameter vector p (layout P_*) and a state
vector s (layout S_*); `advance` moves s by one held sample, `output` reads y_true from it.
"""
import math

import numba
import numpy as np

DT = 1e-4
SUBSTEPS = 32           # Runge-Kutta steps per sample (a multiple of 16: the delay's fractions)
BW_SUBSTEPS = 128       # Runge-Kutta steps in v per jump of v (no amplifier pole)
NOISE_BLOCK = 10000
KV_MODES = 5            # Kelvin-Voigt creep modes at most
LOG_MODES = 40          # modes of the logarithmic creep's quadrature
HISTORY = 5             # inputs kept for the delay: u[k], ..., u[k-4]
V_CUBIC = 36.0          # V: the cubic term's scale

# parameter vector layout
(P_D, P_ALPHA, P_BETA, P_GAMMA, P_KAPPA, P_D2, P_C3, P_WN, P_ZETA, P_WA, P_WS, P_DELAY_M,
 P_DELAY_J, P_N_KV, P_LOG_C) = range(15)
P_KV = 15                                   # gains, then taus (KV_MODES each)
P_LOG = P_KV + 2 * KV_MODES                 # rates, then weights (LOG_MODES each)
P_SIZE = P_LOG + 2 * LOG_MODES
# state layout: v, H, x, x', q, KV modes, log modes (the ODE's), then the input history
S_V, S_H, S_X, S_XD, S_Q = range(5)
S_KV = 5
S_LOG = S_KV + KV_MODES
S_ODE = S_LOG + LOG_MODES
S_U = S_ODE                                 # u[k], u[k-1], ... (HISTORY)
S_SIZE = S_U + HISTORY


class NoiseStream:
    """Standard-normal deviates (white, coloured) of the measurement, block b seeded (seed, b)."""

    def __init__(self, seed):
        self.seed = int(seed)
        self._b, self._z = -1, None

    def block(self, b):
        if b != self._b:
            self._z = np.random.default_rng([self.seed, b]).standard_normal((NOISE_BLOCK, 2))
            self._b = b
        return self._z



# ---- the kernels (numba, cached as platform.py's) ------------------------------------------
@numba.njit(cache=True)
def _dH(H, s, alpha, beta, gamma, kappa):
    """dH/dv on a branch of sign s (the asymmetric variant's beta + kappa s)."""
    return alpha - (beta + kappa * s) * s * H - gamma * abs(H)


@numba.njit(cache=True)
def _static(v, H, p):
    c = v / V_CUBIC
    return p[P_D] * v + p[P_D2] * v * v + p[P_C3] * c * c * c + H


@numba.njit(cache=True)
def output(s, p):
    y = s[S_Q] if p[P_WS] > 0.0 else s[S_X]
    for i in range(int(p[P_N_KV])):
        y += s[S_KV + i]
    if p[P_LOG_C] != 0.0:
        acc = 0.0
        for i in range(LOG_MODES):
            acc += s[S_LOG + i]
        y += p[P_LOG_C] * acc
    return y


@numba.njit(cache=True)
def _deriv(s, p, ud, sgn, out):
    """The ODE's right-hand side at state s with the delayed input ud held; sgn: the sign of v'
    over this stretch (constant: v moves monotonically towards ud)."""
    wa = p[P_WA]
    if wa > 0.0:
        dv = wa * (ud - s[S_V])
        out[S_V] = dv
        out[S_H] = dv * _dH(s[S_H], sgn, p[P_ALPHA], p[P_BETA], p[P_GAMMA], p[P_KAPPA])
    else:  # v and H move only at the jumps (_jump)
        out[S_V] = 0.0
        out[S_H] = 0.0
    v = s[S_V]
    w = _static(v, s[S_H], p)
    wn, zeta = p[P_WN], p[P_ZETA]
    out[S_X] = s[S_XD]
    out[S_XD] = wn * wn * (w - s[S_X]) - 2.0 * zeta * wn * s[S_XD]
    out[S_Q] = p[P_WS] * (s[S_X] - s[S_Q])
    for i in range(int(p[P_N_KV])):
        out[S_KV + i] = (p[P_KV + i] * w - s[S_KV + i]) / p[P_KV + KV_MODES + i]
    if p[P_LOG_C] != 0.0:
        for i in range(LOG_MODES):
            r = p[P_LOG + i]
            out[S_LOG + i] = r * (p[P_LOG + LOG_MODES + i] * v - s[S_LOG + i])


@numba.njit(cache=True)
def _jump(s, p, ud, m_bw):
    """No amplifier pole: v jumps to ud, H along dH/dv (classical Runge-Kutta in v)."""
    dv = ud - s[S_V]
    if dv == 0.0:
        return
    sgn = 1.0 if dv > 0.0 else -1.0
    h = dv / m_bw
    a, b, g, kp = p[P_ALPHA], p[P_BETA], p[P_GAMMA], p[P_KAPPA]
    H = s[S_H]
    for _ in range(m_bw):
        k1 = _dH(H, sgn, a, b, g, kp)
        k2 = _dH(H + 0.5 * h * k1, sgn, a, b, g, kp)
        k3 = _dH(H + 0.5 * h * k2, sgn, a, b, g, kp)
        k4 = _dH(H + h * k3, sgn, a, b, g, kp)
        H += h * (k1 + 2.0 * k2 + 2.0 * k3 + k4) / 6.0
    s[S_H] = H
    s[S_V] = ud


@numba.njit(cache=True)
def _active(p):
    """How many of the ODE's states are in use (the log modes last, KV modes before them)."""
    return S_ODE if p[P_LOG_C] != 0.0 else S_KV + int(p[P_N_KV])


@numba.njit(cache=True)
def _rk4(s, p, ud, sgn, h, n_ode, work, out):
    """One classical Runge-Kutta step of length h from s into out (s unchanged)."""
    k1, k2, k3, k4, tmp = work[0], work[1], work[2], work[3], work[4]
    tmp[:] = s[:S_ODE]
    _deriv(s, p, ud, sgn, k1)
    for i in range(n_ode):
        tmp[i] = s[i] + 0.5 * h * k1[i]
    _deriv(tmp, p, ud, sgn, k2)
    for i in range(n_ode):
        tmp[i] = s[i] + 0.5 * h * k2[i]
    _deriv(tmp, p, ud, sgn, k3)
    for i in range(n_ode):
        tmp[i] = s[i] + h * k3[i]
    _deriv(tmp, p, ud, sgn, k4)
    out[:] = s[:S_ODE]
    for i in range(n_ode):
        out[i] = s[i] + h * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]) / 6.0


@numba.njit(cache=True)
def _amp_step(s, p, ud, sgn, h, n_ode, work):
    """One step of length h with the amplifier pole, in place. A step in which H changes sign
    is split where H = 0 (three secant steps on the step's fraction): |H| has a kink there,
    and a Runge-Kutta step across it is only second-order accurate."""
    new, mid = work[5], work[6]
    _rk4(s, p, ud, sgn, h, n_ode, work, new)
    if s[S_H] * new[S_H] < 0.0:
        t_a, h_a, t_b, h_b = 0.0, s[S_H], 1.0, new[S_H]
        for _ in range(3):
            if h_b == h_a:
                break
            t_c = t_b - h_b * (t_b - t_a) / (h_b - h_a)
            _rk4(s, p, ud, sgn, t_c * h, n_ode, work, mid)
            t_a, h_a, t_b, h_b = t_b, h_b, t_c, mid[S_H]
        _rk4(s, p, ud, sgn, t_b * h, n_ode, work, mid)
        _rk4(mid, p, ud, sgn, (1.0 - t_b) * h, n_ode, work, new)
    s[:n_ode] = new[:n_ode]


@numba.njit(cache=True)
def _stretch(s, p, ud, n, h, m_bw, work):
    """n Runge-Kutta steps of length h with the delayed input ud held; work: (7, S_ODE).

    With the amplifier pole, H relaxes at the rate |v'| (beta + |kappa| + |gamma|), which a
    jump of the input makes large: a step is cut into pieces of at most 0.25 / that rate."""
    if p[P_WA] <= 0.0:
        _jump(s, p, ud, m_bw)
    sgn = 1.0 if ud >= s[S_V] else -1.0
    n_ode = _active(p)
    if p[P_WA] <= 0.0:
        new = work[5]
        for _ in range(n):
            _rk4(s, p, ud, sgn, h, n_ode, work, new)
            s[:n_ode] = new[:n_ode]
        return
    stiff = p[P_WA] * (p[P_BETA] + abs(p[P_KAPPA]) + abs(p[P_GAMMA]))
    for _ in range(n):
        pieces = 1 + int(stiff * abs(ud - s[S_V]) * h / 0.25)
        for _ in range(pieces):
            _amp_step(s, p, ud, sgn, h / pieces, n_ode, work)


@numba.njit(cache=True)
def advance(s, p, u, m, m_bw, work):
    """Hold u over one sample: s goes from sample k to k+1 (m Runge-Kutta steps a sample;
    work: a (7, S_ODE) scratch array).

    The input seen over the sample is u[k - M - 1] for its first j/16 and u[k - M] after, for a
    delay of M + j/16 samples (u before the first sample: 0 V)."""
    for i in range(HISTORY - 1, 0, -1):
        s[S_U + i] = s[S_U + i - 1]
    s[S_U] = u
    dm, j = int(p[P_DELAY_M]), int(p[P_DELAY_J])
    h = DT / m
    first = (m * j) // 16
    if first > 0:
        _stretch(s, p, s[S_U + dm + 1], first, h, m_bw, work)
    _stretch(s, p, s[S_U + dm], m - first, h, m_bw, work)


@numba.njit(cache=True)
def simulate_into(u, y, s, p, m, m_bw):
    work = np.empty((7, S_ODE))
    for k in range(u.shape[0]):
        y[k] = output(s, p)
        advance(s, p, u[k], m, m_bw, work)


@numba.njit(cache=True)
def measure_sample(y_true, zw, zc, q, e, first):
    """One measured sample: y_true + white + AR(1) coloured noise, then the ADC; e[0] holds the
    coloured noise's state. q = (white, coloured, rho, adc_min, adc_lsb)."""
    if first:
        e[0] = q[1] * zc
    else:
        e[0] = q[2] * e[0] + q[1] * math.sqrt(1.0 - q[2] * q[2]) * zc
    y = y_true + q[0] * zw + e[0]
    counts = math.floor((y - q[3]) / q[4] + 0.5)
    counts = min(max(counts, 0.0), 65535.0)
    return q[3] + counts * q[4]


@numba.njit(cache=True)
def step(s, p, q, e, work, u, zw, zc):
    """A sample-by-sample host's step (the FMU's): advance by u, then (y_true, y) of the new
    sample, its noise deviates zw, zc (the same functions simulate and measure use)."""
    advance(s, p, u, SUBSTEPS, BW_SUBSTEPS, work)
    y_true = output(s, p)
    return y_true, measure_sample(y_true, zw, zc, q, e, False)


@numba.njit(cache=True)
def measure_into(y_true, z, q, e, out, first):
    for k in range(y_true.shape[0]):
        out[k] = measure_sample(y_true[k], z[k, 0], z[k, 1], q, e, first and k == 0)
