"""The virtual platform: rate-dependent Bouc-Wen (RBW) = static Bouc-Wen, then linear dynamics,
plus what a real rig has and the model lacks (docs/model.md, "Rig effects").

Sample timing (zero-order hold, the FMI co-simulation view): `output()` is y[k], the measured
displacement at the start of step k; `step(u)` holds u[k] over the step, returns w[k] (the static
block's response to u[k]) and leaves the platform at y[k+1]. `simulate(u)` returns y and w with
y[k], w[k] aligned the same way, so the FMU stepped by a master and the library agree sample by
sample.

Measured output chain: y_true = G{w} + creep + disturbance -> travel limits -> + sensor noise ->
ADC quantisation.

Kernel form (docs/model.md): `plant_step` and `plant_measure` are the per-sample equations, plain
functions of floats, indexable states (the blocks' own lists here, float64 arrays under numba)
and parameter tuples, so that engine/jit.py compiles the very same functions. The sensor-noise
sample is an argument: the seeded generator stays in the class (`noise_samples` gives the same
stream in bulk).
"""
import math
from functools import partial
from dataclasses import dataclass, asdict, fields

import numpy as np

from ._check import finite, non_negative, positive, shown
from .bouc_wen import BW_DEFAULTS, BoucWen, bw_step
from .linear import DT, FN_DEFAULT, ZETA_DEFAULT, LinearBlock, df2t_step

NOISE_BLOCK = 10000  # samples of sensor noise drawn at a time; block b is seeded by (seed, b)
AMPLIFIER = {"u_min": 0.0, "u_max": 150.0}  # V: the amplifier's output range (physical 0..150 V)

# the order of the plant's parameter tuple p (PlatformExtras' names, then dt)
PLANT_PARAMETERS = ("u_min", "u_max", "gain_drift", "gain_drift_time", "creep_gain", "creep_tau",
                    "disturbance", "disturbance_time", "y_min", "y_max", "noise_std", "adc_lsb",
                    "dt", "creep_gain2", "creep_tau2", "creep_gain3", "creep_tau3")
CREEP_MODES = 3  # creep as up to three first-order modes (docs/model.md, "Creep")


def plant_step(bw_s, bw_p, b, a, z, s, p, u):
    """Hold u[k] over one sample; returns w[k] and leaves the state at sample k+1.

    bw_s, bw_p: the Bouc-Wen state and parameters (bouc_wen.bw_step); b, a, z: the linear block's
    coefficients and DF2T state; s = [creep, k, creep2, creep3]; p: the parameters in
    PLANT_PARAMETERS order.
    """
    u_min, u_max, gd, gd_time, creep_gain, creep_tau, _, _, _, _, _, _, dt, cg2, ct2, cg3, ct3 = p
    if u > u_max:
        u = u_max
    elif u < u_min:
        u = u_min
    w = bw_step(bw_s, bw_p, u)
    if gd != 0.0:
        t = s[1] * dt
        w += bw_p[0] * gd * min(t / gd_time, 1.0) * u
    if creep_gain != 0.0:
        s[0] += dt / creep_tau * (creep_gain * w - s[0])
        if cg2 != 0.0:  # further modes only beside the first (PlatformExtras orders them so)
            s[2] += dt / ct2 * (cg2 * w - s[2])
            if cg3 != 0.0:
                s[3] += dt / ct3 * (cg3 * w - s[3])
    df2t_step(b, a, z, w)
    s[1] += 1.0
    return w


def plant_measure(z, s, p, noise):
    """y[k] as the sensor reports it, from the state (z, s) at sample k and the standard-normal
    noise sample of k (used only when noise_std > 0)."""
    _, _, _, _, _, _, dist, dist_time, y_min, y_max, noise_std, adc_lsb, dt, cg2, _, cg3, _ = p
    y = z[0] + s[0]  # G's output due to past inputs (RBWPlant requires one sample of delay)
    if cg2 != 0.0:
        y += s[2]
        if cg3 != 0.0:
            y += s[3]
    if dist != 0.0 and s[1] * dt >= dist_time - 1e-12:
        y += dist
    if y > y_max:
        y = y_max
    elif y < y_min:
        y = y_min
    if noise_std > 0.0:
        y += noise_std * noise
    if adc_lsb > 0.0:
        y = adc_lsb * round(y / adc_lsb)
    return y


def noise_block(seed, b, n=NOISE_BLOCK):
    """Block b of the sensor noise of `seed`: NOISE_BLOCK standard-normal samples, seeded (seed, b);
    n < NOISE_BLOCK draws only its first n (numpy's Generator fills an array in order)."""
    return np.random.default_rng([seed, b]).standard_normal(n)


def noise_samples(seed, k0, n):
    """The standard-normal noise samples k0 .. k0+n-1 of `seed`, as RBWPlant draws them (the last
    block only as far as needed: a sweep's 600-step run needs 602 of block 0's 10,000)."""
    b0, b1 = k0 // NOISE_BLOCK, (k0 + n - 1) // NOISE_BLOCK + 1
    end = k0 + n - (b1 - 1) * NOISE_BLOCK  # samples taken from the last block
    stream = np.concatenate([noise_block(seed, b, NOISE_BLOCK if b < b1 - 1 else end)
                             for b in range(b0, b1)]) if n > 0 else np.empty(0)
    return stream[k0 - b0 * NOISE_BLOCK:k0 - b0 * NOISE_BLOCK + n]


@dataclass
class PlatformExtras:
    """Rig effects, each off by default. Units: µm, V, s."""
    u_min: float = AMPLIFIER["u_min"]  # V: amplifier output range
    u_max: float = AMPLIFIER["u_max"]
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
    creep_gain2: float = 0.0      # a second and third mode beside it (docs/model.md, "Creep"):
    creep_tau2: float = 0.1       # s   gain2 needs gain, gain3 needs gain2
    creep_gain3: float = 0.0
    creep_tau3: float = 0.01      # s

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "noise_seed":
                try:  # a whole number of any numeric type (3, 3.0, numpy's); not a bool or a text
                    seed = int(v)
                    whole = seed == v and not isinstance(v, bool)
                except (TypeError, ValueError, OverflowError):
                    whole = False
                if not whole:
                    raise ValueError(f"parameter noise_seed = {shown(v)}: must be a whole number")
                if seed < 0:
                    raise ValueError(f"parameter noise_seed = {shown(v)}: must be >= 0")
                self.noise_seed = seed
            elif f.name in ("y_min", "y_max"):
                x = float(v)
                if math.isnan(x):
                    raise ValueError(f"parameter {f.name} = {shown(v)}: must not be NaN")
                setattr(self, f.name, x)
            else:
                setattr(self, f.name, finite(f.name, v))
        if not self.u_min < self.u_max:
            raise ValueError(f"parameters u_min = {shown(self.u_min)}, u_max = {shown(self.u_max)}: "
                             "u_min must be < u_max")
        if not self.y_min < self.y_max:
            raise ValueError(f"parameters y_min = {shown(self.y_min)}, y_max = {shown(self.y_max)}: "
                             "y_min must be < y_max")
        non_negative("noise_std", self.noise_std)
        non_negative("adc_lsb", self.adc_lsb)
        positive("gain_drift_time", self.gain_drift_time)
        for i in ("", "2", "3"):
            positive("creep_tau" + i, getattr(self, "creep_tau" + i))
        if (self.creep_gain2 != 0.0 and self.creep_gain == 0.0) or \
                (self.creep_gain3 != 0.0 and self.creep_gain2 == 0.0):
            raise ValueError(f"parameters creep_gain = {shown(self.creep_gain)}, creep_gain2 = "
                             f"{shown(self.creep_gain2)}, creep_gain3 = {shown(self.creep_gain3)}: a creep "
                             "mode needs the one before it (fill creep_gain first)")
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
                        beta=BW_DEFAULTS["beta"], gamma=BW_DEFAULTS["gamma"], d2=0.0,
                        fn=FN_DEFAULT, zeta=ZETA_DEFAULT, fp1=0.0, fp2=0.0, delay=0, dt=DT,
                        **extras):
        """The plant from the flat parameter names the FMU uses (docs/model.md): d2 the
        asymmetry, fp1/fp2 [Hz] extra real poles and delay [samples] of the linear block."""
        return cls(BoucWen(d, alpha, beta, gamma, d2=d2),
                   LinearBlock.plant(fn, zeta, fp1, fp2, delay, dt), PlatformExtras(**extras), dt)

    # ---- state ----------------------------------------------------------------------------
    def reset(self):
        self.bw.reset()
        self.linear.reset()
        # the plant's own state s = [creep, k] and the kernels' arguments (the blocks' own lists)
        self.s = [0.0, 0.0, 0.0, 0.0]  # [creep, k, creep2, creep3]
        x = self.extras
        self.p = tuple(float(self.dt) if n == "dt" else float(getattr(x, n))
                       for n in PLANT_PARAMETERS)
        self._args = (self.bw.s, self.bw.p, self.linear._b, self.linear._a, self.linear.z, self.s,
                      self.p)
        self._step = partial(plant_step, *self._args)  # a C-level call with the arguments bound
        self._noisy = x.noise_std > 0.0
        self._noise_block = -1
        self._noise = None
        self._y = self._measure()

    def kernel_arguments(self):
        """plant_step's arguments before u (plant_measure takes z, s, p of them): the blocks' own
        state lists, the very ones this plant steps (copy them to start a run elsewhere)."""
        return self._args

    @property
    def k(self):
        """Sample index of the present output."""
        return int(self.s[1])

    @property
    def creep(self):
        return self.s[0]

    def get_state(self):
        return {"bw": self.bw.get_state(), "linear": self.linear.get_state(), "k": self.k,
                "creep": self.s[0], "creep2": self.s[2], "creep3": self.s[3]}

    def set_state(self, state):
        self.bw.set_state(state["bw"])
        self.linear.set_state(state["linear"])
        self.s[1] = float(int(state["k"]))
        self.s[0] = float(state["creep"])
        self.s[2] = float(state.get("creep2", 0.0))  # a state saved before the further modes
        self.s[3] = float(state.get("creep3", 0.0))
        self._y = self._measure()

    # ---- stepping ------------------------------------------------------------------------
    def _noise_at(self, k):
        b = k // NOISE_BLOCK
        if b != self._noise_block:
            self._noise = noise_block(self.extras.noise_seed, b).tolist()
            self._noise_block = b
        return self._noise[k - b * NOISE_BLOCK]

    def _measure(self):
        """y[k] as the sensor reports it, from the present state."""
        return plant_measure(self.linear.z, self.s, self.p,
                             self._noise_at(int(self.s[1])) if self._noisy else 0.0)

    def output(self):
        """y[k]: the measured displacement at the start of the present step [µm]."""
        return self._y

    def step(self, u):
        """Hold u[k] over one sample; returns w[k]. Afterwards output() is y[k+1]."""
        w = self._step(u)
        self._y = plant_measure(self.linear.z, self.s, self.p,
                                self._noise_at(int(self.s[1])) if self._noisy else 0.0)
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
