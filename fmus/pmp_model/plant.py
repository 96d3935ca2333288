"""The virtual platform: rate-dependent Bouc-Wen (RBW) = static Bouc-Wen, then linear dynamics,
plus what a real rig has and the model lacks (DESIGN.md, "Virtual platform").

Sample timing (zero-order hold, the FMI co-simulation view): `output()` is y[k], the measured
displacement at the start of step k; `step(u)` holds u[k] over the step, returns w[k] (the static
block's response to u[k]) and leaves the platform at y[k+1]. `simulate(u)` returns y and w with
y[k], w[k] aligned the same way, so the FMU stepped by a master and the library agree sample by
sample.

Measured output chain: y_true = G{w} + creep + disturbance -> travel limits -> + sensor noise ->
ADC quantisation.
"""
import math
from dataclasses import dataclass, asdict, fields

import numpy as np

from ._check import finite, non_negative, positive
from .bouc_wen import BW_DEFAULTS, BoucWen
from .linear import DT, FN_DEFAULT, ZETA_DEFAULT, LinearBlock

NOISE_BLOCK = 10000  # samples of sensor noise drawn at a time; block b is seeded by (seed, b)


@dataclass
class PlatformExtras:
    """Rig effects, each off by default. Units: µm, V, s."""
    u_min: float = 0.0            # V: amplifier output range (physical 0..150 V)
    u_max: float = 150.0
    noise_std: float = 0.0        # µm: Gaussian sensor noise, seeded
    noise_seed: int = 0
    adc_lsb: float = 0.0          # µm per count; 0 = no quantisation
    y_min: float = -math.inf      # µm: travel / sensor range
    y_max: float = math.inf
    gain_drift: float = 0.0       # relative change of d reached at gain_drift_time (0.1 = +10 %)
    gain_drift_time: float = 1.0  # s: linear ramp, held afterwards
    disturbance: float = 0.0      # µm: additive displacement step ...
    disturbance_time: float = 0.0  # s: ... from this time on
    creep_gain: float = 0.0       # creep reaches creep_gain * w ...
    creep_tau: float = 1.0        # s: ... with this time constant (one slow mode)

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "noise_seed":
                if isinstance(v, float) and not v.is_integer():
                    raise ValueError(f"parameter noise_seed = {v!r}: must be a whole number")
                if int(v) < 0:
                    raise ValueError(f"parameter noise_seed = {v!r}: must be >= 0")
                self.noise_seed = int(v)
            elif f.name in ("y_min", "y_max"):
                x = float(v)
                if math.isnan(x):
                    raise ValueError(f"parameter {f.name} = {v!r}: must not be NaN")
                setattr(self, f.name, x)
            else:
                setattr(self, f.name, finite(f.name, v))
        if not self.u_min < self.u_max:
            raise ValueError(f"parameters u_min = {self.u_min!r}, u_max = {self.u_max!r}: "
                             "u_min must be < u_max")
        if not self.y_min < self.y_max:
            raise ValueError(f"parameters y_min = {self.y_min!r}, y_max = {self.y_max!r}: "
                             "y_min must be < y_max")
        non_negative("noise_std", self.noise_std)
        non_negative("adc_lsb", self.adc_lsb)
        positive("gain_drift_time", self.gain_drift_time)
        positive("creep_tau", self.creep_tau)
        non_negative("disturbance_time", self.disturbance_time)

    def as_dict(self):
        return asdict(self)


class RBWPlant:
    """Static Bouc-Wen in series with a linear block, with the rig extras."""

    def __init__(self, bw=None, linear=None, extras=None, dt=DT):
        self.bw = bw if bw is not None else BoucWen()
        self.linear = linear if linear is not None else LinearBlock.second_order(dt=dt)
        if abs(self.linear.dt - dt) > 1e-15:
            raise ValueError(f"linear block sample time {self.linear.dt} differs from the plant's {dt}")
        if self.linear.delay < 1:
            raise ValueError("linear block must be strictly proper (one sample of delay) for the "
                             "zero-order-hold plant timing")
        self.extras = extras if extras is not None else PlatformExtras()
        self.dt = dt
        self.reset()

    @classmethod
    def from_parameters(cls, d=BW_DEFAULTS["d"], alpha=BW_DEFAULTS["alpha"],
                        beta=BW_DEFAULTS["beta"], gamma=BW_DEFAULTS["gamma"],
                        fn=FN_DEFAULT, zeta=ZETA_DEFAULT, dt=DT, **extras):
        """The plant from the flat parameter names the FMU uses."""
        return cls(BoucWen(d, alpha, beta, gamma), LinearBlock.second_order(fn, zeta, dt),
                   PlatformExtras(**extras), dt)

    # ---- state ---------------------------------------------------------------------------
    def reset(self):
        self.bw.reset()
        self.linear.reset()
        self.k = 0          # sample index of the present output
        self.creep = 0.0
        self._noise_block = -1
        self._noise = None
        self._y = self._measure()

    def get_state(self):
        return {"bw": self.bw.get_state(), "linear": self.linear.get_state(), "k": self.k,
                "creep": self.creep}

    def set_state(self, state):
        self.bw.set_state(state["bw"])
        self.linear.set_state(state["linear"])
        self.k = int(state["k"])
        self.creep = float(state["creep"])
        self._y = self._measure()

    # ---- stepping ------------------------------------------------------------------------
    def _noise_at(self, k):
        b = k // NOISE_BLOCK
        if b != self._noise_block:
            rng = np.random.default_rng([self.extras.noise_seed, b])
            self._noise = rng.standard_normal(NOISE_BLOCK).tolist()
            self._noise_block = b
        return self._noise[k - b * NOISE_BLOCK]

    def _measure(self):
        """y[k] as the sensor reports it, from the present state."""
        x = self.extras
        y = self.linear.output_now() + self.creep
        t = self.k * self.dt
        if x.disturbance != 0.0 and t >= x.disturbance_time - 1e-12:
            y += x.disturbance
        if y > x.y_max:
            y = x.y_max
        elif y < x.y_min:
            y = x.y_min
        if x.noise_std > 0.0:
            y += x.noise_std * self._noise_at(self.k)
        if x.adc_lsb > 0.0:
            y = x.adc_lsb * round(y / x.adc_lsb)
        return y

    def output(self):
        """y[k]: the measured displacement at the start of the present step [µm]."""
        return self._y

    def step(self, u):
        """Hold u[k] over one sample; returns w[k]. Afterwards output() is y[k+1]."""
        x = self.extras
        if u > x.u_max:
            u = x.u_max
        elif u < x.u_min:
            u = x.u_min
        w = self.bw.step(u)
        if x.gain_drift != 0.0:
            t = self.k * self.dt
            w += self.bw.d * x.gain_drift * min(t / x.gain_drift_time, 1.0) * u
        if x.creep_gain != 0.0:
            self.creep += self.dt / x.creep_tau * (x.creep_gain * w - self.creep)
        self.linear.step(w)
        self.k += 1
        self._y = self._measure()
        return w

    def simulate(self, u):
        """Run over an input sequence from the present state: arrays y[k], w[k] (see module doc)."""
        u = np.asarray(u, dtype=float)
        y = np.empty_like(u)
        w = np.empty_like(u)
        for k, uk in enumerate(u.tolist()):
            y[k] = self._y
            w[k] = self.step(uk)
        return y, w
