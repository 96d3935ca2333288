"""The identified plant's simulated output: the model core's own `plant_step` and `plant_measure`
(PmpPlant.fmu's per-sample equations, compiled by engine/jit.py) strung over a record, with no
noise, ADC or limits. No equation is written here (docs/identification.md, "Structure
selection"): the output error of every candidate structure is judged on exactly what the FMU
would compute for its parameters.
"""
import numba
import numpy as np

from engine import jit
from fmus.pmp_model.bouc_wen import BoucWen, check_bw_parameters
from fmus.pmp_model.bouc_wen import bw_step as core_bw_step
from fmus.pmp_model.linear import df2t_rest as core_df2t_rest
from fmus.pmp_model.linear import DT, plant_coefficients, plant_poles, zoh_poles
from fmus.pmp_model.plant import PLANT_PARAMETERS, PlatformExtras

from . import fitness  # noqa: F401  (drops a stale numba cache before this module's kernels load)

plant_step = jit.plant_step
plant_measure = jit.plant_measure

_P = {n: i for i, n in enumerate(PLANT_PARAMETERS)}
_GAINS = (_P["creep_gain"], _P["creep_gain2"], _P["creep_gain3"])


@numba.njit(cache=True, nogil=True, _nrt=False)
def _run(bw_s, bw_p, b, a, z, s, p, u, out):
    # _nrt=False: no reference counting of the arrays at each inlined kernel call (engine/
    # loopgen.py measured 145 -> 76 ns a step; here 125 -> ~20 ns a sample): nothing is allocated
    for k in range(u.shape[0]):
        out[k] = plant_measure(z, s, p, 0.0)
        plant_step(bw_s, bw_p, b, a, z, s, p, u[k])


def simulate_plant_into(bw_p, b, a, p, u, out):
    """out[k] = the plant's y[k] for inputs u[0..k-1], from rest at u[0] (H = 0, G and the creep
    modes in the steady state of the static output at u[0]): the FMU's timing (docs/model.md)."""
    u0 = float(u[0])
    w0 = core_bw_step([0.0, u0], bw_p, u0)  # no increment: H stays 0, the static output at rest
    z = [0.0] * (len(a) - 1)
    core_df2t_rest(list(b), list(a), z, w0)
    g1, g2, g3 = (p[i] for i in _GAINS)
    s = np.array([g1 * w0, 0.0, g2 * w0, g3 * w0])  # creep modes at rest: gain_i * w0
    _run(np.array([0.0, u0]), bw_p, b, a, np.array(z, dtype=float), s, p, u, out)


def quiet_extras(creep=()):
    """PlatformExtras with no clamp, noise, ADC or limits, and the creep modes [(gain, tau)]."""
    kw = {"u_min": -1e300, "u_max": 1e300}
    for i, (g, tau) in enumerate(creep):
        sfx = "" if i == 0 else str(i + 1)
        kw[f"creep_gain{sfx}"], kw[f"creep_tau{sfx}"] = g, tau
    return PlatformExtras(**kw)


def kernel_parameters(values, dt=DT, fast=True):
    """(bw_p, b, a, p) of the plant parameters `values` (PmpPlant.fmu names; creep and the
    linear block's extras optional). fast: G by linear.zoh_poles (to rounding the FMU's
    coefficients, ~400x faster; what the search evaluates), else the FMU's own plant_coefficients."""
    d, alpha, beta, gamma, _ = check_bw_parameters(values["d"], values["alpha"], values["beta"],
                                                   values["gamma"])
    fp = (values.get("fp1", 0.0), values.get("fp2", 0.0))
    delay = int(values.get("delay", 0))
    if fast:
        b, a = zoh_poles(plant_poles(values["fn"], values["zeta"], fp), dt)
        b, a = (0.0,) * delay + b, a + (0.0,) * delay
    else:
        b, a = plant_coefficients(values["fn"], values["zeta"], fp[0], fp[1], delay, dt)
    creep = [(values[f"creep_gain{s}"], values[f"creep_tau{s}"]) for s in ("", "2", "3")
             if f"creep_gain{s}" in values]
    x = quiet_extras(creep)
    p = tuple(float(dt) if n == "dt" else float(getattr(x, n)) for n in PLANT_PARAMETERS)
    bw_p = (d, alpha, beta, gamma, 1.0, 1.0, float(values.get("d2", 0.0)))
    return bw_p, np.ascontiguousarray(b, dtype=float), np.ascontiguousarray(a, dtype=float), p


def simulate(values, u, dt=DT, fast=True):
    """The plant's noiseless y over u (an array) for the parameters `values`."""
    u = np.ascontiguousarray(u, dtype=float)
    out = np.empty_like(u)
    simulate_plant_into(*kernel_parameters(values, dt, fast), u, out)
    return out


def static(values, u):
    """The static block's output (with the asymmetry) over u from rest at u[0]."""
    u = np.asarray(u, float)
    return BoucWen(values["d"], values["alpha"], values["beta"], values["gamma"],
                   v0=float(u[0]), d2=values.get("d2", 0.0)).simulate(u)
