"""The linear dynamic block of the RBW model (the paper's eq. 11; docs/model.md's assumed default).

G(s) = wn^2 / (s^2 + 2*zeta*wn*s + wn^2), unit DC gain, discretised by zero-order hold at the
sample time. A `LinearBlock` is a value in the manner of python-control: the discrete
coefficients b(z)/a(z), the sample time and the initial input x0 make it; everything else (poles,
fn, zeta, DC gain, delay, frequency response) is derived from them, and its state z is the one
thing that changes. scipy.signal does the discretisation and the frequency response.

Coefficients are given in descending powers of z (scipy.signal's dlti and python-control's
convention); the shorter of b and a is padded with leading zeros (a lower degree in z), and the
block is causal only if a's degree is at least b's. After the padding b and a have equal length,
so the same arrays are also the coefficients of the ascending powers of z^-1 that scipy's lfilter
and the difference equation use: b[i] multiplies x[k-i] and a[i] multiplies y[k-i].

The difference equation, direct form II transposed (the one place it is written, `df2t_step`),

    y[k] = b0*x[k] + z0;   z_i = b_{i+1}*x[k] - a_{i+1}*y[k] + z_{i+1}   (z_n = 0)

costs a handful of float operations per sample (the FMU calls it 10,000 times a second).
"""
import functools
import math

import numpy as np

from ._check import finite, positive

DT = 1e-4            # s: the platform's 10 kHz sample rate (the one definition in the project)
FN_DEFAULT = 1500.0  # Hz
ZETA_DEFAULT = 0.7


def df2t_step(b, a, z, x):
    """One sample of the DF2T difference equation: input x[k], returns y[k]; z advances in place.

    b, a: equal-length coefficients with a[0] = 1; z: the len(a) - 1 states.
    """
    n = len(z)
    if n == 0:
        return b[0] * x
    # b[0] = 0 (a strictly proper block: every ZOH discretisation): y is z[0], known before x, which
    # keeps the multiply and add off the chain from x (0*x + z[0] is z[0] for any finite x)
    y = b[0] * x + z[0] if b[0] != 0.0 else z[0]
    for i in range(n - 1):
        z[i] = b[i + 1] * x - a[i + 1] * y + z[i + 1]
    z[n - 1] = b[n] * x - a[n] * y
    return y


def df2t_rest(b, a, z, x0):
    """Set z in place to the steady state of the constant input x0 (y = dc_gain * x0) exactly."""
    n = len(z)
    if x0 == 0.0:
        for i in range(n):
            z[i] = 0.0
        return
    sb = 0.0
    sa = 0.0
    for i in range(n + 1):
        sb += b[i]
        sa += a[i]
    y = sb / sa * x0
    acc = 0.0
    for i in range(n - 1, -1, -1):
        acc = b[i + 1] * x0 - a[i + 1] * y + acc
        z[i] = acc


def _signal():
    """scipy.signal, imported at its first use: it takes 1-2 s to import (every `pmp` command
    and FMU start paid it before any work), and a run whose G is already discretised (the
    lru_cache below, the fast engine's model cache) needs none of it."""
    from scipy import signal  # why: lazily, see above
    return signal


_zoh_store = None  # set_zoh_store: a persistent memo of zoh's results, or None (the default)


def set_zoh_store(store):
    """Give zoh a persistent memo: store.get(key) -> (bd, ad) as lists of floats or None, and
    store.put(key, bd, ad); key = (num, den, dt) as tuples of floats. The fast engine installs one
    in its cache folder (engine/coefficients.py), so that a run whose G was discretised before
    needs no scipy.signal; the core itself keeps none (an FMU discretises at its start)."""
    global _zoh_store
    _zoh_store = store


def zoh(num, den, dt=DT):
    """(b, a): the zero-order-hold discretisation of num(s)/den(s) (scipy.signal.cont2discrete),
    in descending powers of z, not yet normalised to a[0] = 1."""
    store = _zoh_store
    key = (tuple(float(v) for v in num), tuple(float(v) for v in den), float(dt))
    hit = store.get(key) if store is not None else None
    if hit is not None:
        return np.array(hit[0], dtype=float), np.array(hit[1], dtype=float)
    bd, ad, _ = _signal().cont2discrete((num, den), dt, method="zoh")
    bd = np.atleast_1d(np.squeeze(bd))
    bd[np.abs(bd) < 1e-300] = 0.0
    ad = np.asarray(ad, dtype=float)
    if store is not None:
        store.put(key, bd.tolist(), ad.tolist())
    return bd, ad


def second_order_coefficients(fn=FN_DEFAULT, zeta=ZETA_DEFAULT, dt=DT):
    """(b, a) of G(s) = wn^2/(s^2 + 2 zeta wn s + wn^2), wn = 2 pi fn, by ZOH: exactly the
    coefficients LinearBlock.second_order(fn, zeta, dt) holds (a[0] = 1); fresh arrays each call."""
    b, a = _second_order_coefficients(positive("fn", fn), positive("zeta", zeta), positive("dt", dt))
    return np.array(b), np.array(a)


@functools.lru_cache(maxsize=1024)
def _second_order_coefficients(fn, zeta, dt):
    # cached: scipy's expm costs ~1-20 ms a call, and tuning and sweeps build the same G often
    wn = 2.0 * math.pi * fn
    b, a = zoh([wn * wn], [1.0, 2.0 * zeta * wn, wn * wn], dt)
    return tuple(b / a[0]), tuple(a / a[0])


def plant_coefficients(fn=FN_DEFAULT, zeta=ZETA_DEFAULT, fp1=0.0, fp2=0.0, delay=0, dt=DT):
    """(b, a) of the plant's linear block: the resonance G(s) (second_order_coefficients) times up
    to two real poles p_i / (s + p_i), p_i = 2 pi fp_i (an amplifier's and a sensor's corner,
    fp_i = 0: none), by ZOH, then `delay` whole samples of input delay (z^-delay: leading zeros
    of b); unit DC gain, orders 2 to 4 before the delay (docs/model.md, "Extended plant").

    With fp1 = fp2 = 0 and delay = 0 these are exactly second_order_coefficients' values (the
    paper's platform, the same samples to the bit)."""
    fn, zeta = positive("fn", fn), positive("zeta", zeta)
    poles = tuple(non_negative_hz(name, f) for name, f in (("fp1", fp1), ("fp2", fp2)))
    if not (float(delay) == int(delay) and 0 <= int(delay) <= MAX_DELAY):
        raise ValueError(f"parameter delay = {delay!r}: must be a whole number of samples "
                         f"0..{MAX_DELAY}")
    return tuple(np.array(c) for c in _plant_coefficients(fn, zeta, poles, int(delay),
                                                          positive("dt", dt)))


MAX_DELAY = 3  # samples of input delay the plant's linear block takes


def non_negative_hz(name, f):
    f = finite(name, f)
    if f < 0.0:
        raise ValueError(f"parameter {name} = {f!r}: must be >= 0 Hz (0: no pole)")
    return f


def plant_poles(fn, zeta, poles_hz=()):
    """The continuous poles [rad/s] of the plant's linear block: the resonance pair of (fn, zeta)
    and the real poles -2 pi f of each f > 0 in poles_hz."""
    wn = 2.0 * math.pi * fn
    root = complex(zeta * zeta - 1.0) ** 0.5
    out = [wn * (-zeta + root), wn * (-zeta - root)]
    return out + [complex(-2.0 * math.pi * f) for f in poles_hz if f > 0.0]


def zoh_poles(poles, dt=DT):
    """(b, a), a[0] = 1: the exact zero-order-hold discretisation of the unit-DC all-pole
    G(s) = prod(-p_i) / prod(s - p_i), from its step response sampled (ZOH is exact for a
    step): G(z) = 1 + sum_i A_i (z - 1) / (z - q_i), q_i = exp(p_i dt), A_i = the residue of
    G(s)/s at p_i. Equals scipy.signal.cont2discrete to rounding (tests) in ~50 us instead of
    ~20 ms: identification evaluates it for every trial (fn, zeta, poles). Distinct poles only
    (a repeated pole, zeta = 1 or fp1 = fp2, is ValueError: nudge one)."""
    p = np.asarray(poles, dtype=complex)
    gain = np.prod(-p)
    q = np.exp(p * dt)
    a = np.poly(q)
    b = a.copy()  # the 1 (the DC term A0 = 1)
    for i in range(len(p)):
        others = np.delete(p, i)
        diff = np.prod(p[i] - others)
        if abs(diff) < 1e-9 * abs(p[i]) ** max(len(others), 1):
            raise ValueError("zoh_poles: repeated pole (zeta = 1, or two equal corners); "
                             "nudge one of them")
        A = gain / (p[i] * diff)
        b = b + A * np.polymul([1.0, -1.0], np.poly(np.delete(q, i)))
    b, a = b.real, a.real
    b[0] = 0.0  # strictly proper: the leading term cancels exactly (ZOH's one sample of delay)
    return tuple(b), tuple(a)


@functools.lru_cache(maxsize=1024)
def _plant_coefficients(fn, zeta, poles, delay, dt):
    if not any(poles):  # the paper's block: cont2discrete's own values, bit for bit
        b, a = _second_order_coefficients(fn, zeta, dt)
    else:
        b, a = zoh_poles(plant_poles(fn, zeta, poles), dt)
    if delay:  # z^-delay: b gains leading zeros, a trailing ones (equal lengths kept)
        b, a = (0.0,) * delay + tuple(b), tuple(a) + (0.0,) * delay
    return b, a


class LinearBlock:
    """A discrete SISO linear system b(z)/a(z) with sample time dt, initial input x0, and its state."""

    def __init__(self, b, a, dt=DT, x0=0.0):
        b = np.atleast_1d(np.asarray(b, dtype=float))
        a = np.atleast_1d(np.asarray(a, dtype=float))
        if not (np.all(np.isfinite(b)) and np.all(np.isfinite(a))):
            raise ValueError("linear block: coefficients must be finite")
        self.dt = positive("dt", dt)
        self.x0 = finite("x0", x0)
        n = max(len(a), len(b))
        # descending powers of z: leading zeros keep each polynomial's value
        b = np.concatenate([np.zeros(n - len(b)), b])
        a = np.concatenate([np.zeros(n - len(a)), a])
        if a[0] == 0.0:
            raise ValueError("linear block: the leading denominator coefficient a0 must be non-zero "
                             "(a of lower degree in z than b is not causal)")
        self.b = b / a[0]
        self.a = a / a[0]
        self._b = [float(x) for x in self.b]
        self._a = [float(x) for x in self.a]
        self.order = n - 1
        self.z = [0.0] * self.order
        self.reset()

    # ---- constructors --------------------------------------------------------------------
    @classmethod
    def from_continuous(cls, num, den, dt=DT, x0=0.0):
        """Zero-order-hold discretisation of num(s)/den(s) (scipy.signal.cont2discrete)."""
        return cls(*zoh(num, den, dt), dt, x0)

    @classmethod
    def second_order(cls, fn=FN_DEFAULT, zeta=ZETA_DEFAULT, dt=DT, x0=0.0):
        """G(s) = wn^2/(s^2 + 2 zeta wn s + wn^2) with wn = 2 pi fn, by ZOH."""
        return cls(*second_order_coefficients(fn, zeta, dt), dt, x0)

    @classmethod
    def plant(cls, fn=FN_DEFAULT, zeta=ZETA_DEFAULT, fp1=0.0, fp2=0.0, delay=0, dt=DT, x0=0.0):
        """The plant's linear block: resonance, up to two real poles, input delay
        (plant_coefficients)."""
        return cls(*plant_coefficients(fn, zeta, fp1, fp2, delay, dt), dt, x0)

    def copy(self):
        """The same value (coefficients, dt, x0) with a copy of the present state."""
        other = LinearBlock(self.b, self.a, self.dt, self.x0)
        other.z[:] = self.z
        return other

    # ---- simulation ----------------------------------------------------------------------
    def reset(self, x0=None):
        """Back to the steady state of a constant input (y = dc_gain * x0): the block's own x0 by
        default (0: at rest)."""
        df2t_rest(self._b, self._a, self.z, self.x0 if x0 is None else float(x0))

    def step(self, x):
        """One sample: input x[k], returns y[k]."""
        return df2t_step(self._b, self._a, self.z, x)

    def output_now(self):
        """The output due to past inputs only: y[k] exactly when b0 = 0 (a strictly proper block)."""
        return self.z[0] if self.z else 0.0

    def simulate(self, x):
        """Filter a whole sequence from the present state (same coefficients, scipy.signal.lfilter)."""
        x = np.asarray(x, dtype=float)
        if self.order == 0:
            return self._b[0] * x
        y, zf = _signal().lfilter(self.b, self.a, x, zi=np.asarray(self.z))
        self.z[:] = [float(v) for v in zf]
        return y

    def get_state(self):
        return {"z": list(self.z)}

    def set_state(self, state):
        z = [float(v) for v in state["z"]]
        if len(z) != self.order:
            raise ValueError(f"linear block state has {len(z)} values, expected {self.order}")
        self.z[:] = z

    # ---- analysis ------------------------------------------------------------------------
    @property
    def dc_gain(self):
        return float(np.sum(self.b) / np.sum(self.a))

    @property
    def delay(self):
        """Samples of pure delay (leading zeros of b): 1 for a ZOH-discretised strictly proper G."""
        k = 0
        while k < len(self._b) and self._b[k] == 0.0:
            k += 1
        return k

    @property
    def poles(self):
        """The discrete poles: roots of a(z)."""
        return np.roots(self.a)

    def damp(self):
        """Natural frequencies wn [rad/s], damping ratios and poles, each pole mapped back by
        s = ln(z)/dt (python-control's damp()); ordered by wn, the slowest first."""
        poles = self.poles
        poles = poles[np.abs(poles) > 0.0]  # z = 0: whole samples of delay, no dynamics
        s = np.log(poles.astype(complex)) / self.dt
        order = np.argsort(np.abs(s))
        s = s[order]
        wn = np.abs(s)
        with np.errstate(invalid="ignore", divide="ignore"):
            zeta = np.where(wn > 0, -s.real / wn, 1.0)
        return wn, zeta, poles[order]

    @property
    def fn(self):
        """Natural frequency [Hz] of the dominant (slowest) pole, from damp(); 0 for no pole."""
        wn, _, _ = self.damp()
        return float(wn[0]) / (2.0 * math.pi) if len(wn) else 0.0

    @property
    def zeta(self):
        """Damping ratio of the dominant (slowest) pole, from damp(); 1 for no pole."""
        _, zeta, _ = self.damp()
        return float(zeta[0]) if len(zeta) else 1.0

    def natural_frequency_and_damping(self):
        """(fn [Hz], zeta) of the dominant pole pair."""
        return self.fn, self.zeta

    def frequency_response(self, f_hz):
        """Complex response at frequencies f_hz (scipy.signal.freqz)."""
        w = 2.0 * math.pi * np.asarray(f_hz, dtype=float) * self.dt
        _, h = _signal().freqz(self.b, self.a, worN=w)
        return h
