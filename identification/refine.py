"""Output-error refinement of the RBW model: all six parameters at once, judged as the model is used.

After the Hammerstein alternation (CMTPDE for the Bouc-Wen block, equation-error RLS for G),
`refine_output_error` fits x = [d, alpha, beta, gamma, fn, zeta] jointly by
`scipy.optimize.least_squares` (trust region reflective, within bounds), started from that
estimate, minimising

    J(x) = sum over both records and every sample k of (y_model[k](x) - y[k])^2

where y_model is the RBW model's simulated output, from rest at the first sample as the platform
starts: the model core's own per-sample functions `bw_increment` and `df2t_step` as engine/jit.py
compiles them, with G's coefficients from the core's ZOH discretisation of (fn, zeta)
(`linear.second_order_coefficients`, what PmpPlant.fmu builds). No part of the model is written
here: the loop (identification/fitness.py's simulate_into, the one the population fitness runs)
only strings the core's steps together, with the plant's sample timing
(y[k] from the inputs before k, G being strictly proper; docs/model.md "Timing").

Why (docs/identification.md, "Output-error refinement"): the RLS sees G only through the
equation error, so a small mismatch of the hysteresis (a real rig's is never the model's own)
lands in G's phase at exactly the frequencies that matter; the output error weighs every
parameter by what it does to the predicted displacement.
"""
import math

import numpy as np
from scipy.optimize import least_squares

from fmus.pmp_model.linear import DT, second_order_coefficients

from .fitness import simulate_into

RESPONSE_HZ = (10.0, 50.0, 100.0)  # where the parameter file reports G's gain and phase
NAMES = ("d", "alpha", "beta", "gamma", "fn", "zeta")
FN_BOUNDS = (20.0, 20000.0)  # Hz: from far below to far above the 10 kHz sample rate's reach
ZETA_BOUNDS = (0.02, 5.0)
METHOD = "output error, scipy.optimize.least_squares (trf), d alpha beta gamma fn zeta jointly"
PENALTY = 1e3  # um: the residual of a parameter set the model refuses (beta <= |gamma|)


class OutputError:
    """Residuals y_model(x) - y over several (u, y) records, concatenated, per sqrt(samples)."""

    def __init__(self, records, dt=DT):
        self.u = [np.ascontiguousarray(u, dtype=float) for u, _ in records]
        self.y = np.concatenate([np.asarray(y, dtype=float) for _, y in records])
        self.n = len(self.y)
        self.dt = dt
        self.nfev = 0

    def simulate(self, x):
        """The model output of x on every record, one array each."""
        b, a = second_order_coefficients(float(x[4]), float(x[5]), self.dt)
        p = np.array(x[:4], dtype=float)
        out = []
        for u in self.u:
            y = np.empty_like(u)
            simulate_into(p, u, 1.0, b, a, u[0], 0.0, y)  # from rest at the first sample
            out.append(y)
        return out

    def residuals(self, x):
        self.nfev += 1
        if not (x[2] > abs(x[3]) and x[4] > 0 and x[5] > 0):  # the core refuses these
            return np.full(self.n, PENALTY / math.sqrt(self.n))
        r = (np.concatenate(self.simulate(x)) - self.y) / math.sqrt(self.n)
        if not np.all(np.isfinite(r)):
            return np.full(self.n, PENALTY / math.sqrt(self.n))
        return r

    def rms(self, x):
        """RMS [um] of y_model - y over all samples of all records."""
        return float(np.sqrt(np.sum(self.residuals(x) ** 2)))


def refine_output_error(records, x0, bw_bounds, fn_bounds=FN_BOUNDS, zeta_bounds=ZETA_BOUNDS,
                        max_nfev=300, dt=DT):
    """Least-squares output-error fit of [d, alpha, beta, gamma, fn, zeta] from x0.

    records: (u, y) pairs fitted at once; bw_bounds: the four (min, max) of the BW search.
    Returns (x, info): info has method, cost_before_um, cost_after_um (RMS over all samples),
    iterations (Jacobian evaluations), nfev, status, and at_bound (the parameters that ended
    on a bound: the bound, not the data, decided them).
    """
    problem = OutputError(records, dt)
    bounds = [tuple(map(float, b)) for b in bw_bounds] + [fn_bounds, zeta_bounds]
    lo = np.array([b[0] for b in bounds])
    hi = np.array([b[1] for b in bounds])
    x0 = np.clip(np.asarray(x0, float), lo, hi)
    before = problem.rms(x0)
    scale = np.maximum(np.abs(x0), 1e-3 * (hi - lo))
    res = least_squares(problem.residuals, x0, bounds=(lo, hi), x_scale=scale, method="trf",
                        diff_step=1e-7, ftol=1e-12, xtol=1e-12, gtol=1e-12, max_nfev=max_nfev)
    x = res.x if problem.rms(res.x) <= before else x0  # never worse than the start
    after = problem.rms(x)
    info = {"method": METHOD, "cost_before_um": before, "cost_after_um": after,
            "iterations": int(res.njev if res.njev is not None else res.nfev),
            "nfev": int(problem.nfev), "status": int(res.status),
            "at_bound": [NAMES[i] for i in np.flatnonzero(res.active_mask)]}
    return x, info


def response_figures(fn, zeta, f_hz=RESPONSE_HZ):
    """{"gain_db_10hz": .., "phase_deg_10hz": .., ...}: G(j 2 pi f) of the second-order G(s)
    = wn^2 / (s^2 + 2 zeta wn s + wn^2) that the FMUs build from (fn, zeta) (docs/model.md)."""
    out = {}
    for f in f_hz:
        r = f / fn
        g = 1.0 / complex(1.0 - r * r, 2.0 * zeta * r)
        out[f"gain_db_{f:g}hz"] = 20.0 * math.log10(abs(g))
        out[f"phase_deg_{f:g}hz"] = math.degrees(math.atan2(g.imag, g.real))
    return out
