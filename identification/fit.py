"""The whole identification of section 2 of the paper, as one estimator.

`RBWIdentification(...).fit(sine, sweep)` (or `identify(sine, sweep)`) learns

    bw_          Bouc-Wen [d, alpha, beta, gamma]     CMTPDE on the 1 Hz identification sine
    linear_      the linear block (LinearBlock), fn_, zeta_   RLS (ARX 2/2/1) on the swept sine
    ibw_         inverse Bouc-Wen [d', a', b', g']     CMTPDE, u fitted from the measured y
    pi_weights_  Prandtl-Ishlinskii weights on pi_thresholds_   NNLS on play operators

and knows its fit quality (quality_: RMS [um] and MAX error rate [%], docs/model.md Metrics,
first period skipped). Its parameter file is params.py's, its tables and figure report.py's.

Hammerstein alternation. The measured y is G{w}, not w: even at 1 Hz the linear block lags by
about two samples (one of ZOH delay, about 1.5 of phase). Fitting BW to y directly, as the paper
states, biases gamma by about 60 % on the default platform (docs/identification.md has the
measurements), so the fit alternates: BW against y with no linear block, RLS of G from the
resulting w on the sweep, then BW again with G in the fitness (model output G{d*u + H}), and RLS
again, `alternations` times. Two rounds bring noiseless data to the parameters' last digits;
with the output-error refinement after them (the default) the first BW fit and its RLS start it
inside its basin, and it ends where two more rounds would (docs/identification.md).
"""
import math
import time

import numpy as np

from fmus.pmp_model.linear import DT, FN_DEFAULT, ZETA_DEFAULT, LinearBlock
# max_error_percent is re-exported for callers of this module
from fmus.pmp_model.metrics import error_figures, max_error_percent, rms_error  # noqa: F401
from fmus.pmp_model.prandtl_ishlinskii import PI_DEFAULT_THRESHOLDS, fit_weights, play_operators

from . import params, report
from .cmtpde import cmtpde
from .data import Recording, as_recording, dominant_frequency, first_period_samples
from .fitness import PARAMETER_NAMES, BoucWenFitness, InverseBoucWenFitness
from .guards import bound_warnings, check_stable, checked_records, unit_warnings
from .extended import fit_extended, inverse_asymmetry
from .outputs import bw_output, rbw_output, smooth  # noqa: F401  (re-exported)
from .plantsim import simulate as plant_output
from .refine import refine_output_error, response_figures
from .rls import ARXRLS

# Search ranges [Pmin, Pmax] (the paper gives none): wide around the paper's values for a
# 0..36 V excitation of a platform of about 1 um/V; pass bw_bounds / ibw_bounds for others.
BW_BOUNDS = ((0.5, 2.0), (-2.0, 1.0), (0.0, 3.0), (-3.0, 3.0))
IBW_BOUNDS = ((0.3, 2.0), (-2.0, 1.0), (0.0, 10.0), (-10.0, 10.0))
# The population searches (CMTPDE) use at most this much of the sine [s], the standard
# excitation's length: they only start the output-error refinement, which then fits the whole of
# both records; a 60 s recording would cost them 20 times the evaluations for nothing.
MAX_CMTPDE_SECONDS = 3.0


def fit_quality(model, measured, skip=0):
    """{'rms_um', 'max_percent'} of model - measured from sample `skip` on (the first period)."""
    e = np.asarray(model, float) - np.asarray(measured, float)
    mx, rm = error_figures(e, measured, skip)
    return {"rms_um": rm, "max_percent": mx}


# ---- the single steps ---------------------------------------------------------------------
def _params(x):
    return {k: float(v) for k, v in zip(PARAMETER_NAMES, x)}


def _check_bounded(res, what, popsize):
    """ValueError unless CMTPDE found a parameter set of finite fitness.

    Every set with beta <= |gamma| (an unbounded loop) or an overflowing output scores +inf; a
    population too small or too short-lived may never leave that region, and its "best" is then
    one of them, which the model classes refuse later with a message that names no fit.
    """
    if not np.isfinite(res.fun):
        raise ValueError(f"{what} fit: no bounded parameter set found (beta > |gamma|) in "
                         f"{res.nit} generations of {popsize}; raise --popsize/--maxiter "
                         "(popsize, maxiter) or check the bounds")


def fit_bouc_wen(u, y, linear=None, bounds=BW_BOUNDS, popsize=20, maxiter=200, K=10, F1=0.5,
                 F2=0.8, CR=0.9, Pcm=0.5, rng=0, x0=None, extra=()):
    """BW parameters by CMTPDE on u -> y (paper section 2.2); returns the OptimizeResult.

    linear: a LinearBlock after the static block (None: compare d*u + H with y directly, as the
    paper writes eq. 5). extra: further (u, y) records whose squared errors join the sum.
    The result carries `params` (a dict) besides x.
    """
    fits = [BoucWenFitness(u, y, linear)] + [BoucWenFitness(ue, ye, linear) for ue, ye in extra]
    n = np.array([f.n_samples for f in fits], float)

    def fitness(X):
        if len(fits) == 1:
            return fits[0](X)
        ms = sum(ni * f(X) ** 2 for ni, f in zip(n, fits))
        return np.sqrt(ms / n.sum())

    res = cmtpde(fitness, bounds, popsize=popsize, maxiter=maxiter, K=K, F1=F1, F2=F2, CR=CR,
                 Pcm=Pcm, rng=rng, x0=x0, vectorized=True)
    _check_bounded(res, "Bouc-Wen", popsize)
    res.params = _params(res.x)
    res.samples = int(n.sum())
    return res


def fit_inverse_bouc_wen(u, y, bounds=IBW_BOUNDS, smooth_hz=50.0, popsize=20, maxiter=200, K=10,
                         F1=0.5, F2=0.8, CR=0.9, Pcm=0.5, rng=0, dt=DT):
    """IBW parameters by CMTPDE: u_model = d'*y - H'(y) against the measured u (section 3.1).

    The IBW is driven by increments of the measured y; sensor noise in those increments adds to
    |dy| in every sample and destroys the fit (10 nm of noise is as large as the 1 Hz sine's
    increment per sample). y is therefore low-passed without phase (smooth_hz; None: raw).
    """
    y_in = smooth(y, smooth_hz, dt)
    res = cmtpde(InverseBoucWenFitness(y_in, u), bounds, popsize=popsize, maxiter=maxiter, K=K,
                 F1=F1, F2=F2, CR=CR, Pcm=Pcm, rng=rng, vectorized=True)
    _check_bounded(res, "inverse Bouc-Wen", popsize)
    res.params = _params(res.x)
    return res


def fit_prandtl_ishlinskii(u, y, thresholds=PI_DEFAULT_THRESHOLDS, skip=0):
    """PI weights by non-negative least squares on the play operators: y ~ Z(u) @ w, w >= 0.

    The core's `prandtl_ishlinskii.fit_weights` (operators over the whole input, the first `skip`
    samples left out); returns (thresholds, weights) as lists of floats.
    """
    w, _ = fit_weights(u, y, thresholds, skip)
    return [float(x) for x in thresholds], [float(x) for x in w]


def _head(rec, seconds):
    """The first `seconds` of a recording (the recording itself when it is no longer)."""
    n = int(round(seconds / rec.dt))
    if len(rec.u) <= n:
        return rec
    return Recording(rec.t[:n], rec.u[:n], rec.y[:n], source=rec.source, dt=rec.dt)


# ---- the estimator --------------------------------------------------------------------------
class RBWIdentification:
    """Identification of the RBW model, IBW and PI from a 1 Hz sine and a 1..100 Hz sweep.

    Hyper-parameters: CMTPDE settings (popsize = D per population, maxiter = Gmax, K, F1, F2, CR,
    Pcm, rng seed), search bounds, `alternations` (BW/RLS rounds after the first BW fit; None:
    0 with the refinement, 2 without),
    `bw_records` ("sine": BW fitted on the identification sine as the paper does; "sine+sweep":
    the rounds with G in the loop also use the sweep, which lowers the scatter under noise),
    the ARX/RLS settings (na, nb, nk, lam, p0, reset_every, iv_iterations), ibw_smooth_hz and
    pi_thresholds.
    """

    def __init__(self, popsize=20, maxiter=200, K=10, F1=0.5, F2=0.8, CR=0.9, Pcm=0.5, rng=0,
                 bw_bounds=BW_BOUNDS, ibw_bounds=IBW_BOUNDS, alternations=None, bw_records="sine",
                 na=2, nb=2, nk=1, lam=1.0, p0=1e8, reset_every=0, iv_iterations=2,
                 ibw_smooth_hz=50.0, pi_thresholds=PI_DEFAULT_THRESHOLDS, refine=True,
                 max_cmtpde_seconds=MAX_CMTPDE_SECONDS, progress=None, structure="rbw"):
        self.popsize, self.maxiter, self.K = popsize, maxiter, K
        self.F1, self.F2, self.CR, self.Pcm, self.rng = F1, F2, CR, Pcm, rng
        self.bw_bounds, self.ibw_bounds = bw_bounds, ibw_bounds
        self.alternations, self.bw_records = alternations, bw_records
        self.na, self.nb, self.nk, self.lam, self.p0 = na, nb, nk, lam, p0
        self.reset_every, self.iv_iterations = reset_every, iv_iterations
        self.ibw_smooth_hz, self.pi_thresholds = ibw_smooth_hz, pi_thresholds
        self.refine, self.max_cmtpde_seconds, self.progress = refine, max_cmtpde_seconds, progress
        self.structure = structure

    def get_params(self):
        keys = ("popsize", "maxiter", "K", "F1", "F2", "CR", "Pcm", "rng", "bw_bounds",
                "ibw_bounds", "alternations", "bw_records", "na", "nb", "nk", "lam", "p0",
                "reset_every", "iv_iterations", "ibw_smooth_hz", "pi_thresholds", "refine",
                "max_cmtpde_seconds", "progress", "structure")
        return {k: getattr(self, k) for k in keys}

    def _de(self):
        return dict(popsize=self.popsize, maxiter=self.maxiter, K=self.K, F1=self.F1, F2=self.F2,
                    CR=self.CR, Pcm=self.Pcm)

    def _rls(self):
        return ARXRLS(na=self.na, nb=self.nb, nk=self.nk, lam=self.lam, p0=self.p0,
                      reset_every=self.reset_every, iv_iterations=self.iv_iterations)

    def fit(self, sine, sweep, wide=None):
        """Learn every parameter from the identification sine and the swept sine recordings;
        wide: the wide chirp of a stage of your own (pmp/experiments.py IDENT_WIDE), which
        structure selection fits beside them."""
        if self.bw_records not in ("sine", "sine+sweep"):
            raise ValueError(f"bw_records = {self.bw_records!r}: accepted are 'sine' and "
                             "'sine+sweep'")
        if self.structure not in ("auto", "rbw"):
            raise ValueError(f"structure = {self.structure!r}: accepted are 'auto' (structure "
                             "selection) and 'rbw' (the paper's model class)")
        if wide is not None and self.structure != "auto":
            raise ValueError("a wide chirp is fitted by structure selection only (structure "
                             "'auto'); the paper's class ('rbw') takes the sine and the sweep")
        sine, sweep, *wide = checked_records(sine, sweep, wide)
        # the population searches see at most max_cmtpde_seconds of the sine (their cost grows
        # with the samples times 8,040 evaluations); the refinement and the figures see it all
        head = _head(sine, self.max_cmtpde_seconds)
        self.alternations_ = (self.alternations if self.alternations is not None
                              else 0 if self.refine else 2)
        seeds = np.random.SeedSequence(self.rng).spawn(self.alternations_ + 2)
        self.sources_ = {"sine": sine.source, "sweep": sweep.source,
                         **({"wide": wide[0].source} if wide else {})}
        self.timings_, self.rounds_, self.warnings_, self.fit_ = {}, [], [], {}
        self.warnings_ += unit_warnings(sine, "sine") + unit_warnings(sweep, "sweep")
        for note in self.warnings_:  # said before the fit's minutes, and in its summary
            self._say(f"warning: {note}")
        self.extended_ = {}
        t0 = time.perf_counter()
        if self.structure == "auto":
            fit_extended(self, sine, head, sweep, seeds, fit_bouc_wen, *wide)
        else:
            self._alternate(head, sweep, seeds)
        self.timings_["bouc_wen_and_linear"] = time.perf_counter() - t0
        what = ("Bouc-Wen fit (CMTPDE)", self.bw_result_.x, self.bw_bounds)
        if self.structure == "rbw":
            self.warnings_ += bound_warnings(*what)
        else:  # only a start: structure selection refits d..gamma and says its own bounds
            for note in bound_warnings(*what, tail=" (a start; refitted)"):
                self._say(f"note: {note}")
        if self.refine and self.structure == "rbw":
            ts = time.perf_counter()
            self._say(f"output-error refinement of all six parameters on {len(sine.u)} + "
                      f"{len(sweep.u)} samples (least squares)")
            self._refine(sine, sweep)
            self.timings_["output_error"] = time.perf_counter() - ts
        self._fit_inverse_and_pi(head, seeds[-1])
        self._say("fit figures")
        self.quality_ = self._quality(sine, sweep, first_period_samples(sine.u))
        self.fit_.update(response_figures(self.fn_, self.zeta_))
        if self.warnings_:
            self.fit_["warnings"] = list(self.warnings_)
        return self

    def _say(self, text):
        if self.progress is not None:
            self.progress(text)

    def _fit_inverse_and_pi(self, sine, seed):
        """IBW by CMTPDE (u from the measured y) and PI by NNLS, both on the 1 Hz sine."""
        self._say(f"inverse Bouc-Wen fit (CMTPDE, {len(sine.u)} samples)")
        ts = time.perf_counter()
        # the paper's class: the inverse from the measured y; an extended structure: the static
        # inverse of the identified static block (its w, noiseless: creep and G are the loop's)
        y_in, smooth_hz = ((sine.y, self.ibw_smooth_hz) if not self.extended_
                           else (self.static_output(sine.u), None))
        ires = fit_inverse_bouc_wen(sine.u, y_in, bounds=self.ibw_bounds, smooth_hz=smooth_hz,
                                    rng=seed, **self._de())
        self.ibw_result_ = ires
        self.ibw_ = dict(ires.params)
        if "d2" in self.extended_:  # the inverse carries the identified asymmetry
            d, d2 = inverse_asymmetry(self.ibw_, y_in, sine.u)
            self.ibw_.update(d=d, d2=d2)
        self.timings_["inverse_bouc_wen"] = time.perf_counter() - ts
        self.warnings_ += bound_warnings("inverse Bouc-Wen fit (CMTPDE)", ires.x, self.ibw_bounds)
        self._say("Prandtl-Ishlinskii fit (NNLS)")
        ts = time.perf_counter()
        self.pi_thresholds_, self.pi_weights_ = fit_prandtl_ishlinskii(
            sine.u, sine.y, self.pi_thresholds, first_period_samples(sine.u))
        self.timings_["prandtl_ishlinskii"] = time.perf_counter() - ts

    def _refine(self, sine, sweep):
        """Output-error least squares of all six RBW parameters over both records (refine.py)."""
        fn = self.fn_ if math.isfinite(self.fn_) and self.fn_ > 0 else FN_DEFAULT
        zeta = self.zeta_ if math.isfinite(self.zeta_) and self.zeta_ > 0 else ZETA_DEFAULT
        x0 = [self.bw_[k] for k in PARAMETER_NAMES] + [fn, zeta]
        x, info = refine_output_error([(sine.u, sine.y), (sweep.u, sweep.y)], x0,
                                      self.bw_bounds)
        self.bw_ = dict(zip(PARAMETER_NAMES, (float(v) for v in x[:4])))
        self.fn_, self.zeta_ = float(x[4]), float(x[5])
        self.linear_ = LinearBlock.second_order(self.fn_, self.zeta_, sine.dt)
        at_bound = info.pop("at_bound")
        if at_bound:
            self.warnings_.append(f"output-error fit ended on a search bound of "
                                  f"{', '.join(at_bound)}: the bound, not the data, set it "
                                  "(widen bw_bounds or check the data)")
        self.fit_.update(info)

    def _alternate(self, sine, sweep, seeds):
        """Hammerstein alternation: BW (no G) -> RLS -> [BW with G -> RLS] * alternations."""
        linear, x0 = None, None
        extra = ()
        for r in range(self.alternations_ + 1):
            self._say(f"Bouc-Wen fit, round {r + 1}/{self.alternations_ + 1} (CMTPDE, "
                      f"{len(sine.u)} samples), then the linear block (RLS)")
            ts = time.perf_counter()
            if linear is not None and self.bw_records == "sine+sweep":
                extra = ((sweep.u, sweep.y),)
            res = fit_bouc_wen(sine.u, sine.y, linear=linear, bounds=self.bw_bounds, rng=seeds[r],
                               x0=x0, extra=extra, **self._de())
            tb = time.perf_counter() - ts
            x0 = res.x
            w_sweep = bw_output(res.params, sweep.u)
            est = self._rls().fit(w_sweep, sweep.y)
            linear = est.linear_
            check_stable(linear, r, res)
            self.rounds_.append({"bouc_wen": res.params, "fitness": float(res.fun),
                                 "nfev": int(res.nfev), "seconds_bouc_wen": tb,
                                 "fn": est.fn_, "zeta": est.zeta_})
        self.bw_result_ = res
        self.bw_ = dict(res.params)
        self.arx_ = est
        self.linear_ = linear
        self.fn_, self.zeta_ = est.fn_, est.zeta_

    def plant_values(self):
        """The identified plant under PmpPlant.fmu's names (BW, G, and the extended parts)."""
        return {**self.bw_, "fn": self.fn_, "zeta": self.zeta_, **self.extended_}

    def static_output(self, u, inverse=False):
        """The static block's output over u from rest (with the identified asymmetry)."""
        p = self.ibw_ if inverse else {**self.bw_, "d2": self.extended_.get("d2", 0.0)}
        return bw_output(p, u, inverse)

    def _quality(self, sine, sweep, skip):
        q = {}
        w = self.static_output(sine.u)
        q["bouc_wen"] = fit_quality(w, sine.y, skip)  # the static BW model alone (Table 1 "BW")
        q["bouc_wen"]["fitness"] = float(self.bw_result_.fun)
        _, y_sweep = self.predict(sweep.u)
        q["linear"] = fit_quality(y_sweep, sweep.y, first_period_samples(sweep.u))  # whole RBW
        # the inverse, in um: how close BW(IBW(y)) comes to y on the identification sine
        r = sine.y
        q["inverse_bouc_wen"] = fit_quality(self.static_output(self.static_output(r, True)),
                                            r, skip)
        u_model = self.static_output(smooth(sine.y, self.ibw_smooth_hz), True)
        q["inverse_bouc_wen"]["rms_v"] = rms_error((u_model - sine.u)[skip:])
        pi = play_operators(sine.u, self.pi_thresholds_) @ np.asarray(self.pi_weights_)
        q["prandtl_ishlinskii"] = fit_quality(pi, sine.y, skip)
        return q

    # ---- use -------------------------------------------------------------------------------
    def _check_fitted(self):
        if not hasattr(self, "bw_"):
            raise RuntimeError("RBWIdentification: not fitted (call fit() or read a parameter file)")

    def predict(self, u):
        """(w, y): BW-only and RBW model outputs for the input u."""
        self._check_fitted()
        if not getattr(self, "extended_", None):  # the paper's class: its own samples
            return rbw_output(self.bw_, self.linear_, u)
        u = np.asarray(u, float)
        return self.static_output(u), plant_output(self.plant_values(), u, self.linear_.dt)

    def validate(self, recordings):
        """Table 1 rows for validation recordings: BW-only and RBW MAX % and RMS um vs measured y."""
        self._check_fitted()
        rows = []
        for i, rec in enumerate(recordings):
            rec = as_recording(rec, f"validation {i + 1}")
            w, y_model = self.predict(rec.u)
            skip = first_period_samples(rec.u)
            f = dominant_frequency(rec.u, rec.dt)
            for method, model in (("bw", w), ("rbw", y_model)):
                q = fit_quality(model, rec.y, skip)
                rows.append({"source": rec.source, "frequency_hz": f, "method": method, **q})
        return rows

    def plot_validation(self, recordings, path):
        """PNG of the measured loops (y against u) with the BW and RBW model loops (report.py)."""
        self._check_fitted()
        recs = [as_recording(r, f"validation {i + 1}") for i, r in enumerate(recordings)]
        return report.plot_validation(self, recs, path)

    # ---- parameter file (params.py) ----------------------------------------------------------
    def to_dict(self):
        self._check_fitted()
        return params.to_dict(self)

    def fmu_parameters(self):
        """{"plant": {...}, "controller": {...}}: params.fmu_parameters of this fit."""
        self._check_fitted()
        return params.fmu_parameters(self)

    def to_toml(self):
        self._check_fitted()
        return params.dumps(self)

    def write(self, path):
        """Write the parameter file (atomically); returns the path."""
        self._check_fitted()
        return params.write(self, path)

    @classmethod
    def from_dict(cls, d, source="<dict>"):
        return params.from_dict(d, cls(), source)

    @classmethod
    def read(cls, path):
        return params.read(path, cls())

    def summary(self):
        """Human-readable table of the identified parameters and their fit quality (report.py)."""
        self._check_fitted()
        return report.summary(self)


def identify(sine, sweep, wide=None, **hyper):
    """Fit every parameter (BW, linear block, IBW, PI) from the 1 Hz sine and the 1..100 Hz sweep
    (and the wide chirp, if given: structure selection only).

    sine, sweep, wide: Recording, file path, or (u, y) / (t, u, y) arrays. hyper:
    RBWIdentification's.
    """
    return RBWIdentification(**hyper).fit(sine, sweep, wide)


def load_parameters(path):
    """A fitted RBWIdentification from a TOML parameter file written by `write`."""
    return RBWIdentification.read(path)
