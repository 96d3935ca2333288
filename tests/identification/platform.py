"""A hidden platform the identification never sees, simulated independently of the model core.

The platform is the continuous RBW model driven by the zero-order-held amplifier voltage u(t)
(u[k] held over [k dt, (k+1) dt)), sampled at 10 kHz:

    Bouc-Wen (n = 1):  dH/dt = alpha du/dt - beta |du/dt| H - gamma du/dt |H|,  w = d u + H
    G(s) = wn^2 / (s^2 + 2 zeta wn s + wn^2):  x'' = wn^2 (w - x) - 2 zeta wn x',  y = x

A held u jumps at each sample instant and is constant between, so H moves only at the jumps,
along the ODE in u (dH/du = alpha - beta s H - gamma |H|, s the jump's sign), and w is constant
over each sample. This file integrates both with classical Runge-Kutta on fine sub-steps
(BW_SUBSTEPS per jump in u, G_SUBSTEPS per sample in t): it shares no code or discretisation
with fmus/pmp_model (no ZOH formula, no Bouc-Wen recursion), which is the point. y[k] is x at
t = k dt: it has seen u[0..k-1], as the plant's output does.

The measurement adds Gaussian sensor noise and a 16-bit ADC over ADC_RANGE.
"""
from dataclasses import asdict, dataclass

import numba
import numpy as np

DT = 1e-4
BW_SUBSTEPS = 256
G_SUBSTEPS = 16
NOISE_UM = 0.005  # 5 nm
ADC_RANGE = (-10.0, 90.0)  # um over 2**16 counts: 1.5 nm per count
ADC_LSB = (ADC_RANGE[1] - ADC_RANGE[0]) / 2 ** 16


@dataclass(frozen=True)
class Platform:
    d: float
    alpha: float
    beta: float
    gamma: float
    fn: float
    zeta: float

    def as_dict(self):
        return asdict(self)

    def phase_deg(self, f):
        """Phase of the continuous G at f Hz."""
        r = f / self.fn
        return float(np.degrees(np.angle(1.0 / complex(1.0 - r * r, 2.0 * self.zeta * r))))


def draw(seed):
    """A platform from a seeded generator: fn 500-1500 Hz, zeta 0.3-0.8, Bouc-Wen well inside
    identification.fit.BW_BOUNDS (|gamma| >= 0.1 so that 1 % of it is a fair target)."""
    rng = np.random.default_rng(seed)
    gamma = rng.choice([-1.0, 1.0]) * rng.uniform(0.1, 0.4)
    return Platform(d=rng.uniform(0.8, 1.4), alpha=rng.uniform(-0.8, -0.3),
                    beta=rng.uniform(abs(gamma) + 0.3, 1.6), gamma=float(gamma),
                    fn=rng.uniform(500.0, 1500.0), zeta=rng.uniform(0.3, 0.8))


@numba.njit(cache=True)
def _dH(H, s, alpha, beta, gamma):
    return alpha - beta * s * H - gamma * abs(H)


@numba.njit(cache=True)
def _simulate(u, d, alpha, beta, gamma, wn, zeta, m_bw, m_g, dt):
    n = u.shape[0]
    y = np.empty(n)
    H = 0.0
    u_prev = 0.0  # at rest, unpowered, before the first sample
    x = 0.0
    xd = 0.0
    h_t = dt / m_g
    for k in range(n):
        y[k] = x
        # the jump of the held voltage at t = k dt: H along the ODE in u
        du = u[k] - u_prev
        if du != 0.0:
            s = 1.0 if du > 0.0 else -1.0
            h = du / m_bw
            for _ in range(m_bw):
                k1 = _dH(H, s, alpha, beta, gamma)
                k2 = _dH(H + 0.5 * h * k1, s, alpha, beta, gamma)
                k3 = _dH(H + 0.5 * h * k2, s, alpha, beta, gamma)
                k4 = _dH(H + h * k3, s, alpha, beta, gamma)
                H += h * (k1 + 2.0 * k2 + 2.0 * k3 + k4) / 6.0
        u_prev = u[k]
        w = d * u[k] + H
        # G over the sample with w held
        for _ in range(m_g):
            a1 = xd
            b1 = wn * wn * (w - x) - 2.0 * zeta * wn * xd
            a2 = xd + 0.5 * h_t * b1
            b2 = wn * wn * (w - (x + 0.5 * h_t * a1)) - 2.0 * zeta * wn * a2
            a3 = xd + 0.5 * h_t * b2
            b3 = wn * wn * (w - (x + 0.5 * h_t * a2)) - 2.0 * zeta * wn * a3
            a4 = xd + h_t * b3
            b4 = wn * wn * (w - (x + h_t * a3)) - 2.0 * zeta * wn * a4
            x += h_t * (a1 + 2.0 * a2 + 2.0 * a3 + a4) / 6.0
            xd += h_t * (b1 + 2.0 * b2 + 2.0 * b3 + b4) / 6.0
    return y


def simulate(platform, u, m_bw=BW_SUBSTEPS, m_g=G_SUBSTEPS):
    """The true displacement y[k] [um] for the held voltages u[k] [V], from rest."""
    p = platform
    return _simulate(np.ascontiguousarray(u, dtype=float), p.d, p.alpha, p.beta, p.gamma,
                     2.0 * np.pi * p.fn, p.zeta, m_bw, m_g, DT)


def measure(y_true, seed, noise=NOISE_UM):
    """y as the sensor and a 16-bit ADC report it: + Gaussian noise, quantised, clipped."""
    y = y_true + noise * np.random.default_rng(seed).standard_normal(len(y_true))
    counts = np.clip(np.round((y - ADC_RANGE[0]) / ADC_LSB), 0, 2 ** 16 - 1)
    return ADC_RANGE[0] + counts * ADC_LSB


def plant_scenario(duration, params, fmu, reference, name=None):
    """The TOML text of a run of PmpPlant.fmu with the [plant] table of the parameter file
    `params`, recording plant.u and plant.y; `reference`: the [reference] table's own lines
    (its `to = "plant.u"` is added). The validation runs of the test and of
    benchmarks/bench_identify.py."""
    head = f'name = "{name}"\n' if name else ""
    return f'''{head}duration = {duration}
record = ["plant.u", "plant.y"]

[[fmu]]
name = "plant"
path = "{fmu}"
parameter_file = "{params}"
parameter_prefix = {{ plant = "" }}

[reference]
{reference.strip()}
to = "plant.u"
'''
