"""Population fitness of the Bouc-Wen identification (paper eq. 5), compiled with numba.

The fitness of one parameter vector [d, alpha, beta, gamma] is the RMS of model output minus
measured output over all T samples (docs/model.md, "Equations"):

    forward BW  (section 2.2):  w[k] = d*u[k] + H[k],    fitted against the measured y
    inverse IBW (section 3.1):  u[k] = d'*y[k] - H'[k],  fitted against the measured u

optionally followed by the identified linear block G (Hammerstein alternation, see
docs/identification.md): the model output is then G{w}. No equation is written here: the kernel
calls the model core's `bw_increment`, `df2t_rest` and `df2t_step` as engine/jit.py compiles them,
so the identification, the FMUs and the fast engine share one equation each.

The kernel loops over (population, time). The time loop cannot be vectorised (H[k] needs
H[k-1]); the population loop is what `vectorized=True` of CMTPDE and scipy's
differential_evolution hand over in one call.
"""
import glob
import math
import os

import numba
import numpy as np

from engine import jit
from fmus.pmp_model.linear import LinearBlock

bw_increment = jit.bw_increment
df2t_rest = jit.df2t_rest
df2t_step = jit.df2t_step


def _drop_stale_cache():
    """Delete this package's numba cache when the sources of the compiled kernels have changed.

    numba checks only the cached function's own source file for changes, not the functions it
    calls (nor the globals they read); without this an edited core equation would keep running
    in its old, cached form. engine.jit.sources_digest() covers the core's modules, jit.py and
    elementary.py (the expm1 the kernels are compiled with).
    """
    digest = jit.sources_digest()
    cache = os.path.join(os.path.dirname(os.path.abspath(__file__)), "__pycache__")
    stamp = os.path.join(cache, "kernels.sha256")
    try:
        with open(stamp) as fh:
            if fh.read().strip() == digest:
                return
    except OSError:
        pass
    try:
        for name in glob.glob(os.path.join(cache, "*.nb[ic]")):
            os.remove(name)
        os.makedirs(cache, exist_ok=True)
        with open(stamp, "w") as fh:
            fh.write(digest)
    except OSError:  # read-only install: numba then caches elsewhere, or compiles each time
        pass


_drop_stale_cache()

PARAMETER_NAMES = ("d", "alpha", "beta", "gamma")


@numba.njit(cache=True)
def simulate_into(p, v, sign, b, a, v0, H0, out):
    """out[k] = G{d*v + sign*H}[k] for p = [d, alpha, beta, gamma]: the one simulation of the
    static block and G over a record, here and in identification/refine.py.

    H starts at H0 and the first increment is from v0; G (DF2T, b, a normalised to a[0] = 1;
    b = [1], a = [1] for none) starts in the steady state of its first input d*v0 + sign*H0.
    """
    d = p[0]
    alpha = p[1]
    beta = p[2]
    gamma = p[3]
    z = np.zeros(a.shape[0] - 1)
    H = H0
    v_prev = v0
    df2t_rest(b, a, z, d * v0 + sign * H0)
    for k in range(v.shape[0]):
        vk = v[k]
        H = bw_increment(H, vk - v_prev, alpha, beta, gamma)
        v_prev = vk
        out[k] = df2t_step(b, a, z, d * vk + sign * H)


@numba.njit(cache=True)
def _population_rms(P, v, target, sign, b, a, v0, H0, skip):
    """RMS over k >= skip of G{d*v + sign*H} - target, for every row [d, alpha, beta, gamma] of P.

    b, a: DF2T coefficients of G normalised to a[0] = 1 (b = [1], a = [1] for no linear block).
    A parameter set with beta <= |gamma| (unbounded H, rejected by the core's
    check_bw_parameters) or whose output overflows gets +inf.
    """
    S = P.shape[0]
    N = v.shape[0]
    out = np.empty(S)
    ym = np.empty(N)
    for s in range(S):
        if not P[s, 2] > abs(P[s, 3]):
            out[s] = np.inf  # unbounded loop: check_bw_parameters rejects it, so must the fit
            continue
        simulate_into(P[s], v, sign, b, a, v0, H0, ym)
        acc = 0.0
        for k in range(skip, N):
            e = ym[k] - target[k]
            acc += e * e
        r = math.sqrt(acc / (N - skip))
        out[s] = r if math.isfinite(r) else np.inf
    return out


class BoucWenFitness:
    """RMS fitness of Bouc-Wen parameter vectors on one recording (paper eq. 5).

    Called with x of shape (4,) it returns a float; with x of shape (4, S) (scipy's
    `vectorized=True` convention: one column per individual) it returns shape (S,).

    v: model input (u for the forward fit), target: measured output (y); `linear` (a LinearBlock)
    puts the linear dynamics after the static block; `skip` leaves the first samples out of the
    sum (0 by default: the model starts from rest as the platform does, so the initial curve
    carries information).
    """

    sign = 1.0

    def __init__(self, v, target, linear=None, skip=0, v0=None, H0=0.0):
        self.v = np.ascontiguousarray(v, dtype=float)
        self.target = np.ascontiguousarray(target, dtype=float)
        if self.v.ndim != 1 or self.v.shape != self.target.shape:
            raise ValueError(f"fitness: input and target must be 1-D of equal length "
                             f"(got shapes {self.v.shape} and {self.target.shape})")
        self.skip = int(skip)
        if not 0 <= self.skip < len(self.v):
            raise ValueError(f"fitness: skip = {skip} must be in 0..{len(self.v) - 1}")
        # the platform starts at rest: the first increment is from v0 (default the first sample,
        # so a recording that starts at a non-zero input does not see a step)
        self.v0 = float(self.v[0] if v0 is None else v0)
        self.H0 = float(H0)
        self.set_linear(linear)
        self.nfev = 0

    def set_linear(self, linear):
        if linear is None:
            self.b, self.a = np.ones(1), np.ones(1)
        else:
            self.b = np.ascontiguousarray(linear.b, dtype=float)
            self.a = np.ascontiguousarray(linear.a, dtype=float)
        self.linear = linear

    @property
    def n_samples(self):
        return len(self.v)

    def __call__(self, x):
        x = np.asarray(x, dtype=float)
        single = x.ndim == 1
        P = np.ascontiguousarray(x[None, :] if single else x.T)
        if P.shape[1] != 4:
            raise ValueError(f"fitness: expected 4 parameters {PARAMETER_NAMES}, got {P.shape[1]}")
        self.nfev += P.shape[0]
        f = _population_rms(P, self.v, self.target, self.sign, self.b, self.a,
                            self.v0, self.H0, self.skip)
        return float(f[0]) if single else f

    def model_output(self, p):
        """Static-block output for one parameter vector (before the linear block)."""
        out = np.empty_like(self.v)
        simulate_into(np.asarray(p, dtype=float), self.v, self.sign, np.ones(1), np.ones(1),
                      self.v0, self.H0, out)
        return out

    def predict(self, p):
        """Model output compared with the target: G{static output} (or the static output alone)."""
        x = self.model_output(p)
        if self.linear is None:
            return x
        block = LinearBlock(self.b, self.a, self.linear.dt, x0=float(p[0] * self.v0 + self.sign * self.H0))
        return block.simulate(x)


class InverseBoucWenFitness(BoucWenFitness):
    """RMS fitness of IBW parameter vectors: u_model = d'*y - H'(y) against the measured u (eq. 12)."""

    sign = -1.0
