"""A family of 10 hidden piezo stages with what a real stage has and the RBW model lacks.

Issue 16's acceptance judges the identification against these: each is a seeded random stage,
simulated here by an independent sub-stepped integration of continuous-time equations. It shares
no code with fmus/pmp_model (no ZOH formula, no Bouc-Wen recursion, no creep kernel). Its
kernels (stage_sim.py) import only numpy and numba: tests/fixtures/foreign_stage ships them as
the plant FMU's own simulation code.

The drive u[k] [V] is held over [k dt, (k+1) dt) (10 kHz). The stage sees it through:

    delay      u_d(t) = u(t - D dt), D = m + j/16 (m = 0..3 whole samples, j/16 a fraction)
    amplifier  v' = 2 pi f_amp (u_d - v)            (f_amp = 0: v = u_d, no pole)
    hysteresis H' = v' (alpha - (beta + kappa s) s H - gamma |H|),  s = sign(v')
               (kappa = 0: Bouc-Wen, n = 1; kappa != 0: an asymmetric variant whose beta
               differs between the rising and falling branch)
    static     w = d v + d2 v^2 + c3 (v / 36)^3 + H
    resonance  x'' = wn^2 (w - x) - 2 zeta wn x'    (wn = 2 pi fn)
    sensor     q' = 2 pi f_sensor (x - q)           (f_sensor = 0: q = x)
    creep      c_i' = (g_i w - c_i) / tau_i          (Kelvin-Voigt modes, driven by w)
               l_i' = r_i (p_i v - l_i), l = c_log * sum l_i
                     (logarithmic creep: step response c_log log10(1 + t/t0) per volt of
                      input change, by quadrature of its relaxation spectrum, LOG_MODES modes)
    y_true = q + sum c_i + l

y_true[k] is at t = k dt: it has seen u[0..k-1], as the project's plant does (docs/model.md,
"Timing"). Without an amplifier pole v jumps at the (delayed) sample instants and H moves along
the ODE in v (BW_SUBSTEPS classical Runge-Kutta steps per jump), as tests/identification/
platform.py does; with it, v, H and everything else are one ODE integrated by Runge-Kutta on
SUBSTEPS steps per sample (the delay's fraction is a multiple of 1/16, so its jump falls on a
step boundary).

The measurement adds white Gaussian noise, coloured noise (AR(1): e[k] = rho e[k-1] +
sigma_c sqrt(1 - rho^2) n[k], stationary from the start) and a 16-bit ADC over ADC_RANGE. The
normal deviates come in blocks of NOISE_BLOCK samples, block b seeded by (seed, b), so that a
sample-by-sample FMU draws the same ones.

Inside the extended class (issue 16: extra real poles after the hysteresis, an input delay of
whole samples, up to 3 exponential creep modes driven by w and added at the output, d2 v^2 in
w, white noise) are the stages whose `effects` are all in INSIDE; `Stage.inside` says so.
"""
import math
from dataclasses import asdict, dataclass, field

import numpy as np

from .stage_sim import (BW_SUBSTEPS, KV_MODES, LOG_MODES, NOISE_BLOCK, P_DELAY_J, P_KV,
                        P_LOG, P_LOG_C, P_N_KV, P_SIZE, S_SIZE, SUBSTEPS, NoiseStream,
                        measure_into, output, simulate_into)

ADC_RANGE = (-10.0, 90.0)  # um over 2**16 counts: 1.5 nm per count (as platform.py)
ADC_LSB = (ADC_RANGE[1] - ADC_RANGE[0]) / 2 ** 16

INSIDE = frozenset({"resonance", "sensor pole", "delay", "creep (exponential)", "quadratic",
                    "white noise", "adc"})
OUTSIDE = frozenset({"amplifier pole", "creep (logarithmic)", "asymmetric hysteresis", "cubic",
                     "fractional delay", "coloured noise"})

# What each of the 10 stages has beside the resonance, white noise and the ADC (every one has
# those); its numbers are drawn from its seed. 0-3 lie inside the extended class, 4-8 each add
# one effect outside it, 9 has them all, as a real stage does.
RECIPES = (
    ("sensor pole", "delay", "creep (exponential)", "quadratic"),
    ("sensor pole", "delay", "creep (exponential)", "quadratic"),
    ("sensor pole", "creep (exponential)", "quadratic"),
    ("sensor pole", "delay", "creep (exponential)", "quadratic"),
    ("amplifier pole", "sensor pole", "delay", "creep (exponential)", "quadratic"),
    ("sensor pole", "delay", "creep (logarithmic)", "quadratic"),
    ("sensor pole", "delay", "creep (exponential)", "asymmetric hysteresis", "cubic"),
    ("sensor pole", "fractional delay", "creep (exponential)", "quadratic"),
    ("sensor pole", "delay", "creep (exponential)", "quadratic", "coloured noise"),
    ("amplifier pole", "sensor pole", "fractional delay", "creep (exponential)",
     "creep (logarithmic)", "asymmetric hysteresis", "cubic", "coloured noise"),
)
SEED0 = 1600  # stage i is drawn from seed SEED0 + i


@dataclass(frozen=True)
class Stage:
    """One stage's true parameters (units in the module docstring) and the effects it has."""
    index: int
    seed: int
    effects: tuple
    d: float
    alpha: float
    beta: float
    gamma: float
    fn: float
    zeta: float
    kappa: float = 0.0          # 1/V: asymmetric hysteresis (beta + kappa rising, - falling)
    d2: float = 0.0             # um/V^2
    c3: float = 0.0             # um at v = V_CUBIC
    f_amp: float = 0.0          # Hz, 0: none
    f_sensor: float = 0.0       # Hz, 0: none
    delay: float = 0.0          # samples (whole + j/16)
    creep_gains: tuple = ()     # 1 (of w)
    creep_taus: tuple = ()      # s
    log_creep: float = 0.0      # um/V per decade
    log_t0: float = 1e-3        # s
    noise_white: float = 0.005  # um
    noise_coloured: float = 0.0  # um (stationary standard deviation)
    noise_rho: float = 0.0      # AR(1) pole
    inside: bool = field(init=False)

    def __post_init__(self):
        object.__setattr__(self, "inside", set(self.effects) <= INSIDE)

    def as_dict(self):
        return asdict(self)

    def simulate(self, u, substeps=SUBSTEPS, bw_substeps=BW_SUBSTEPS):
        """y_true[k] [um] for the held drive u[k] [V], from rest (the module docstring)."""
        u = np.ascontiguousarray(u, dtype=float)
        y = np.empty(len(u))
        simulate_into(u, y, self.state(), self.vector(), substeps, bw_substeps)
        return y

    def measure(self, y_true, seed):
        """y as the sensor and the ADC report it: + white and coloured noise, quantised."""
        y_true = np.asarray(y_true, dtype=float)
        out = np.empty(len(y_true))
        noise = NoiseStream(seed)
        e = np.zeros(1)
        for start in range(0, len(y_true), NOISE_BLOCK):
            z = noise.block(start // NOISE_BLOCK)
            stop = min(start + NOISE_BLOCK, len(y_true))
            measure_into(y_true[start:stop], z, self.noise_vector(), e, out[start:stop],
                         start == 0)
        return out

    def noise_rms(self, y_true, seed, skip=0):
        """RMS of measure(y_true, seed) - y_true from sample `skip` on: the noise floor."""
        e = (self.measure(y_true, seed) - np.asarray(y_true))[skip:]
        return float(np.sqrt(np.mean(e * e)))

    # ---- the flat numbers the kernels take -------------------------------------------------
    def vector(self):
        """The parameters as the kernels' float array (layout: stage_sim.P_*)."""
        p = np.zeros(P_SIZE)
        p[:P_DELAY_J + 1] = (self.d, self.alpha, self.beta, self.gamma, self.kappa, self.d2,
                             self.c3, 2 * math.pi * self.fn, self.zeta, 2 * math.pi * self.f_amp,
                             2 * math.pi * self.f_sensor, int(self.delay),
                             round((self.delay - int(self.delay)) * 16))
        p[P_N_KV] = len(self.creep_gains)
        p[P_KV:P_KV + len(self.creep_gains)] = self.creep_gains
        p[P_KV + KV_MODES:P_KV + KV_MODES + len(self.creep_taus)] = self.creep_taus
        p[P_LOG_C] = self.log_creep
        rates, weights = log_creep_modes(self.log_t0)
        p[P_LOG:P_LOG + LOG_MODES] = rates
        p[P_LOG + LOG_MODES:P_LOG + 2 * LOG_MODES] = weights
        return p

    def noise_vector(self):
        return np.array([self.noise_white, self.noise_coloured, self.noise_rho,
                         ADC_RANGE[0], ADC_LSB])

    @staticmethod
    def state():
        """The state at rest, unpowered (layout: stage_sim.S_*)."""
        return np.zeros(S_SIZE)

    def output(self, s):
        """y_true of the state s (the sample it stands at)."""
        return output(s, self.vector())



def log_creep_modes(t0, n=LOG_MODES, rate_min=1e-3, tail=30.0):
    """(rates r_i [1/s], weights p_i) with sum p_i (1 - exp(-r_i t)) ~= log10(1 + t/t0).

    ln(1 + t/t0) = integral over sigma of (1 - exp(-e^sigma t)) exp(-e^sigma t0) d sigma
    (d/dt of both sides is 1/(t + t0)); the trapezoidal rule on sigma from ln(rate_min) to
    ln(tail/t0). From t = 0.1 t0 to 10 s its error is below 0.005 in log10 units, 0.2 % of the
    log (test_stages), most of it the slowest rates left out."""
    sigma = np.linspace(math.log(rate_min), math.log(tail / t0), n)
    rates = np.exp(sigma)
    h = sigma[1] - sigma[0]
    weights = h * np.exp(-rates * t0) / math.log(10.0)
    weights[0] *= 0.5
    weights[-1] *= 0.5
    return rates, weights


def _log_uniform(rng, lo, hi):
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def draw(index):
    """Stage `index` (0..9) of the family: RECIPES[index]'s effects, numbers from its seed."""
    if not 0 <= index < len(RECIPES):
        raise ValueError(f"stage index {index!r}: accepted are 0..{len(RECIPES) - 1}")
    effects = RECIPES[index]
    seed = SEED0 + index
    rng = np.random.default_rng(seed)
    # the hysteresis and resonance as tests/identification/platform.py draws them
    gamma = float(rng.choice([-1.0, 1.0]) * rng.uniform(0.1, 0.4))
    beta = rng.uniform(abs(gamma) + 0.3, 1.6)
    p = dict(d=rng.uniform(0.8, 1.4), alpha=rng.uniform(-0.8, -0.3), beta=beta, gamma=gamma,
             fn=rng.uniform(500.0, 1500.0), zeta=rng.uniform(0.3, 0.8))
    stroke = 36.0 * p["d"]  # um: an upper estimate, to scale the few-percent effects
    sign = lambda: float(rng.choice([-1.0, 1.0]))  # noqa: E731
    if "quadratic" in effects:  # d2 v^2 bows the 0..36 V chord by d2 * 324 V^2
        p["d2"] = sign() * rng.uniform(0.02, 0.04) * stroke / 324.0
    if "asymmetric hysteresis" in effects:
        p["kappa"] = sign() * rng.uniform(0.1, 0.25) * (beta - abs(gamma))
    if "cubic" in effects:
        p["c3"] = sign() * rng.uniform(0.02, 0.04) * stroke
    if "amplifier pole" in effects:
        p["f_amp"] = rng.uniform(1000.0, 5000.0)
    if "sensor pole" in effects:
        p["f_sensor"] = rng.uniform(2000.0, 8000.0)
    if "delay" in effects:
        p["delay"] = float(rng.integers(0, 4))
    if "fractional delay" in effects:
        p["delay"] = float(rng.integers(0, 3)) + int(rng.integers(1, 16)) / 16.0
    if "creep (exponential)" in effects:
        n = 1 + index % 3 if index < 4 else int(rng.integers(1, 4))
        total = rng.uniform(0.02, 0.05)
        share = rng.dirichlet(np.ones(n))
        p["creep_gains"] = tuple(float(g) for g in total * share)
        p["creep_taus"] = tuple(sorted(_log_uniform(rng, 0.02, 3.0) for _ in range(n)))
    if "creep (logarithmic)" in effects:
        p["log_creep"] = rng.uniform(0.01, 0.02) * p["d"]
        p["log_t0"] = _log_uniform(rng, 1e-3, 2e-2)
    p["noise_white"] = rng.uniform(0.003, 0.008)
    if "coloured noise" in effects:
        p["noise_coloured"] = rng.uniform(0.002, 0.004)
        p["noise_rho"] = rng.uniform(0.98, 0.998)
    return Stage(index=index, seed=seed, effects=("resonance",) + effects
                 + ("white noise", "adc"), **p)


def family():
    """The 10 stages."""
    return [draw(i) for i in range(len(RECIPES))]
