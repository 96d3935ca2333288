"""The linear dynamic block of the RBW model (the paper's eq. 11; DESIGN.md's assumed default).

G(s) = wn^2 / (s^2 + 2*zeta*wn*s + wn^2), unit DC gain, discretised by zero-order hold at the
sample time. A `LinearBlock` is a value in the manner of python-control: discrete coefficients,
the sample time, and its own state; scipy.signal does the discretisation and frequency response.

The discrete system is kept as a difference equation in direct form II transposed,

    y[k] = b0*x[k] + z0;   z_i = b_{i+1}*x[k] - a_{i+1}*y[k] + z_{i+1}

so that one step costs a handful of float operations (the FMU calls it 10,000 times a second).
"""
import math

import numpy as np
from scipy import signal

from ._check import finite, positive

DT = 1e-4            # s: the platform's 10 kHz sample rate
FN_DEFAULT = 1500.0  # Hz
ZETA_DEFAULT = 0.7


class LinearBlock:
    """A discrete SISO linear system b(z)/a(z) with sample time dt and its state."""

    def __init__(self, b, a, dt=DT):
        b = np.atleast_1d(np.asarray(b, dtype=float))
        a = np.atleast_1d(np.asarray(a, dtype=float))
        if not (np.all(np.isfinite(b)) and np.all(np.isfinite(a))):
            raise ValueError("linear block: coefficients must be finite")
        if a[0] == 0.0:
            raise ValueError("linear block: leading denominator coefficient a0 must be non-zero")
        self.dt = positive("dt", dt)
        n = max(len(a), len(b))
        b = np.concatenate([np.zeros(n - len(b)), b]) / a[0]  # align as polynomials in z^-1
        a = np.concatenate([a, np.zeros(n - len(a))]) / a[0]
        # b was given in powers of z (descending); pad on the left keeps it proper
        self.b = b
        self.a = a
        self._b = [float(x) for x in b]
        self._a = [float(x) for x in a]
        self.order = n - 1
        self.reset()

    # ---- constructors --------------------------------------------------------------------
    @classmethod
    def from_continuous(cls, num, den, dt=DT):
        """Zero-order-hold discretisation of num(s)/den(s) (scipy.signal.cont2discrete)."""
        bd, ad, _ = signal.cont2discrete((num, den), dt, method="zoh")
        bd = np.atleast_1d(np.squeeze(bd))
        bd[np.abs(bd) < 1e-300] = 0.0
        block = cls(bd, ad, dt)
        block.continuous = (np.asarray(num, float), np.asarray(den, float))
        return block

    @classmethod
    def second_order(cls, fn=FN_DEFAULT, zeta=ZETA_DEFAULT, dt=DT):
        """G(s) = wn^2/(s^2 + 2 zeta wn s + wn^2) with wn = 2 pi fn, by ZOH."""
        fn = positive("fn", fn)
        zeta = positive("zeta", zeta)
        wn = 2.0 * math.pi * fn
        block = cls.from_continuous([wn * wn], [1.0, 2.0 * zeta * wn, wn * wn], dt)
        block.fn, block.zeta = fn, zeta
        return block

    # ---- simulation ----------------------------------------------------------------------
    def reset(self, x0=0.0):
        """Start at rest with a constant input x0 (steady state: y = dc_gain * x0)."""
        self.z = [0.0] * self.order
        if x0 != 0.0:
            # run to the steady state of a constant input exactly: z from the DF2T equations
            y = self.dc_gain * x0
            z = [0.0] * self.order
            for i in range(self.order - 1, -1, -1):
                z[i] = self._b[i + 1] * x0 - self._a[i + 1] * y + (z[i + 1] if i + 1 < self.order else 0.0)
            self.z = z

    def step(self, x):
        """One sample: input x[k], returns y[k]."""
        b, a, z = self._b, self._a, self.z
        y = b[0] * x + (z[0] if z else 0.0)
        n = self.order
        for i in range(n - 1):
            z[i] = b[i + 1] * x - a[i + 1] * y + z[i + 1]
        if n:
            z[n - 1] = b[n] * x - a[n] * y
        return y

    def output_now(self):
        """The output due to past inputs only: y[k] exactly when b0 = 0 (a strictly proper block)."""
        return self.z[0] if self.z else 0.0

    def simulate(self, x):
        """Filter a whole sequence from the present state (same coefficients, scipy.signal.lfilter)."""
        x = np.asarray(x, dtype=float)
        if self.order == 0:
            return self._b[0] * x
        y, zf = signal.lfilter(self.b, self.a, x, zi=np.asarray(self.z))
        self.z = [float(v) for v in zf]
        return y

    def get_state(self):
        return {"z": list(self.z)}

    def set_state(self, state):
        z = [float(v) for v in state["z"]]
        if len(z) != self.order:
            raise ValueError(f"linear block state has {len(z)} values, expected {self.order}")
        self.z = z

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

    def frequency_response(self, f_hz):
        """Complex response at frequencies f_hz (scipy.signal.freqz)."""
        w = 2.0 * math.pi * np.asarray(f_hz, dtype=float) * self.dt
        _, h = signal.freqz(self.b, self.a, worN=w)
        return h

    def natural_frequency_and_damping(self):
        """fn [Hz] and zeta of the dominant complex pole pair mapped back by s = ln(z)/dt."""
        poles = np.roots(self.a)
        s = np.log(poles.astype(complex)) / self.dt
        s = s[np.argsort(np.abs(s))]
        p = s[0] if len(s) else 0j
        wn = abs(p)
        zeta = -p.real / wn if wn > 0 else 1.0
        return wn / (2.0 * math.pi), zeta

    def copy(self):
        other = LinearBlock(self.b, self.a, self.dt)
        for attr in ("fn", "zeta", "continuous"):
            if hasattr(self, attr):
                setattr(other, attr, getattr(self, attr))
        other.z = list(self.z)
        return other
