"""The whole identification of section 2 of the paper, as one estimator, and its parameter file.

`RBWIdentification(...).fit(sine, sweep)` (or `identify(sine, sweep)`) learns

    bw_          Bouc-Wen [d, alpha, beta, gamma]     CMTPDE on the 1 Hz identification sine
    linear_      the linear block (LinearBlock), fn_, zeta_   RLS (ARX 2/2/1) on the swept sine
    ibw_         inverse Bouc-Wen [d', a', b', g']     CMTPDE, u fitted from the measured y
    pi_weights_  Prandtl-Ishlinskii weights on pi_thresholds_   NNLS on play operators

and knows its fit quality (quality_: RMS [um] and MAX error rate [%], DESIGN.md Metrics, first
period skipped). It writes and reads a TOML parameter file with the tables [bouc_wen], [linear],
[inverse_bouc_wen] and [prandtl_ishlinskii], plus [plant] and [controller]: the same values under
the parameter names of PmpPlant.fmu and PmpController.fmu, so that a scenario applies the file
with `parameter_prefix = { plant = "" }` (or `{ controller = "" }`).

Hammerstein alternation. The measured y is G{w}, not w: even at 1 Hz the linear block lags by
about two samples (one of ZOH delay, about 1.5 of phase). Fitting BW to y directly, as the paper
states, biases gamma by about 60 % on the default platform (docs/identification.md has the
measurements), so the fit alternates: BW against y with no linear block, RLS of G from the
resulting w on the sweep, then BW again with G in the fitness (model output G{d*u + H}), and RLS
again, `alternations` times. Two rounds bring noiseless data to the parameters' last digits.
"""
import datetime
import json
import math
import os
import time
import tomllib

import numpy as np
from scipy import signal

from fmus.pmp_model.bouc_wen import BoucWen, InverseBoucWen, check_bw_parameters
from fmus.pmp_model.linear import DT, LinearBlock
# max_error_percent is re-exported for callers of this module
from fmus.pmp_model.metrics import error_figures, max_error_percent, rms_error  # noqa: F401
from fmus.pmp_model.prandtl_ishlinskii import (PI_DEFAULT_THRESHOLDS, PrandtlIshlinskii,
                                               fit_weights, play_operators)

from .cmtpde import cmtpde
from .data import (Recording, classify, dominant_frequency, first_period_samples,
                   load_recording)
from .fitness import PARAMETER_NAMES, BoucWenFitness, InverseBoucWenFitness
from .rls import ARXRLS

# Search ranges [Pmin, Pmax] (the paper gives none): wide around the paper's values for a
# 0..36 V excitation of a platform of about 1 um/V; pass bw_bounds / ibw_bounds for others.
BW_BOUNDS = ((0.5, 2.0), (-2.0, 1.0), (0.0, 3.0), (-3.0, 3.0))
IBW_BOUNDS = ((0.3, 2.0), (-2.0, 1.0), (0.0, 10.0), (-10.0, 10.0))

# PmpController.fmu's PI operators: scalar parameters pi_r[1..N], pi_w[1..N], N the length of the
# core's default thresholds (fmus/wrappers/pmp_controller_fmu.py N_PI; a test checks the names)
CONTROLLER_PI_OPERATORS = len(PI_DEFAULT_THRESHOLDS)
FMU_TABLES = ("plant", "controller")


# ---- metrics (DESIGN.md; the core's figures) ----------------------------------------------------
rms = rms_error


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


def smooth(y, cutoff_hz, dt=DT):
    """Zero-phase 2nd-order Butterworth low-pass (scipy.signal.filtfilt): no lag is added."""
    if not cutoff_hz:
        return np.asarray(y, float)
    b, a = signal.butter(2, cutoff_hz, fs=1.0 / dt)
    return signal.filtfilt(b, a, np.asarray(y, float), padtype="odd")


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


def bw_output(params, u, inverse=False):
    """Static (I)BW output over u from rest at u[0] (no step at the first sample)."""
    cls = InverseBoucWen if inverse else BoucWen
    u = np.asarray(u, float)
    return cls(**params, v0=float(u[0])).simulate(u)


def rbw_output(bw, linear, u):
    """RBW model output G{w}, w = BW(u), from the steady state at u[0]; returns (w, y)."""
    w = bw_output(bw, u)
    block = linear.copy()
    block.reset(float(w[0]))
    return w, block.simulate(w)


def _as_recording(data, name):
    if isinstance(data, Recording):
        return data
    if isinstance(data, (str, os.PathLike)):
        return load_recording(data)
    try:
        arrays = [np.asarray(a, float) for a in data]
    except TypeError:
        raise ValueError(f"{name}: expected a Recording, a file path or (u, y) arrays") from None
    if len(arrays) == 2:
        u, y = arrays
        t = np.arange(len(u)) * DT
    elif len(arrays) == 3:
        t, u, y = arrays
    else:
        raise ValueError(f"{name}: expected (u, y) or (t, u, y), got {len(arrays)} arrays")
    if u.shape != y.shape or u.ndim != 1:
        raise ValueError(f"{name}: u and y must be 1-D of equal length ({u.shape}, {y.shape})")
    return Recording(t, u, y, source=name)


# ---- the estimator --------------------------------------------------------------------------
class RBWIdentification:
    """Identification of the RBW model, IBW and PI from a 1 Hz sine and a 1..100 Hz sweep.

    Hyper-parameters: CMTPDE settings (popsize = D per population, maxiter = Gmax, K, F1, F2, CR,
    Pcm, rng seed), search bounds, `alternations` (BW/RLS rounds after the first BW fit),
    `bw_records` ("sine": BW fitted on the identification sine as the paper does; "sine+sweep":
    the rounds with G in the loop also use the sweep, which lowers the scatter under noise),
    the ARX/RLS settings (na, nb, nk, lam, p0, reset_every, iv_iterations), ibw_smooth_hz and
    pi_thresholds.
    """

    def __init__(self, popsize=20, maxiter=200, K=10, F1=0.5, F2=0.8, CR=0.9, Pcm=0.5, rng=0,
                 bw_bounds=BW_BOUNDS, ibw_bounds=IBW_BOUNDS, alternations=2, bw_records="sine",
                 na=2, nb=2, nk=1, lam=1.0, p0=1e8, reset_every=0, iv_iterations=2,
                 ibw_smooth_hz=50.0, pi_thresholds=PI_DEFAULT_THRESHOLDS):
        self.popsize, self.maxiter, self.K = popsize, maxiter, K
        self.F1, self.F2, self.CR, self.Pcm, self.rng = F1, F2, CR, Pcm, rng
        self.bw_bounds, self.ibw_bounds = bw_bounds, ibw_bounds
        self.alternations, self.bw_records = alternations, bw_records
        self.na, self.nb, self.nk, self.lam, self.p0 = na, nb, nk, lam, p0
        self.reset_every, self.iv_iterations = reset_every, iv_iterations
        self.ibw_smooth_hz, self.pi_thresholds = ibw_smooth_hz, pi_thresholds

    def get_params(self):
        keys = ("popsize", "maxiter", "K", "F1", "F2", "CR", "Pcm", "rng", "bw_bounds",
                "ibw_bounds", "alternations", "bw_records", "na", "nb", "nk", "lam", "p0",
                "reset_every", "iv_iterations", "ibw_smooth_hz", "pi_thresholds")
        return {k: getattr(self, k) for k in keys}

    def _de(self):
        return dict(popsize=self.popsize, maxiter=self.maxiter, K=self.K, F1=self.F1, F2=self.F2,
                    CR=self.CR, Pcm=self.Pcm)

    def _rls(self):
        return ARXRLS(na=self.na, nb=self.nb, nk=self.nk, lam=self.lam, p0=self.p0,
                      reset_every=self.reset_every, iv_iterations=self.iv_iterations)

    def fit(self, sine, sweep):
        """Learn every parameter from the identification sine and the swept sine recordings."""
        if self.bw_records not in ("sine", "sine+sweep"):
            raise ValueError(f"bw_records = {self.bw_records!r}: accepted are 'sine' and "
                             "'sine+sweep'")
        sine = _as_recording(sine, "sine")
        sweep = _as_recording(sweep, "sweep")
        for rec, want in ((sine, "sine"), (sweep, "sweep")):
            if rec.y is None:
                raise ValueError(f"{rec.source}: the {want} recording has no measured output y")
            got = classify(rec)
            if got != want:
                raise ValueError(f"{rec.source}: given as the {want} recording but its input looks "
                                 f"like a {got} (mid-range crossing rate)")
        seeds = np.random.SeedSequence(self.rng).spawn(self.alternations + 2)
        self.sources_ = {"sine": sine.source, "sweep": sweep.source}
        self.timings_ = {}
        self.rounds_ = []

        # Hammerstein alternation: BW (no G) -> RLS -> [BW with G -> RLS] * alternations
        t0 = time.perf_counter()
        linear, x0 = None, None
        extra = ()
        for r in range(self.alternations + 1):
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
            # a BW fit far off (too few generations) can leave the RLS an unstable G, whose
            # overflow would then score every BW of the next round +inf: say which fit failed
            pole = float(np.max(np.abs(np.roots(linear.a)))) if len(linear.a) > 1 else 0.0
            if not pole < 1.0:
                raise ValueError(
                    f"linear block fit (RLS, round {r + 1}): the estimate is unstable (pole "
                    f"|z| = {pole:.3g} >= 1), the Bouc-Wen fit before it (fitness "
                    f"{float(res.fun):.3g} um) being too far off; raise --popsize/--maxiter "
                    "(popsize, maxiter)")
            self.rounds_.append({"bouc_wen": res.params, "fitness": float(res.fun),
                                 "nfev": int(res.nfev), "seconds_bouc_wen": tb,
                                 "fn": est.fn_, "zeta": est.zeta_})
        self.bw_result_ = res
        self.bw_ = dict(res.params)
        self.arx_ = est
        self.linear_ = linear
        self.fn_, self.zeta_ = est.fn_, est.zeta_
        self.timings_["bouc_wen_and_linear"] = time.perf_counter() - t0

        ts = time.perf_counter()
        ires = fit_inverse_bouc_wen(sine.u, sine.y, bounds=self.ibw_bounds,
                                    smooth_hz=self.ibw_smooth_hz, rng=seeds[-1], **self._de())
        self.ibw_result_ = ires
        self.ibw_ = dict(ires.params)
        self.timings_["inverse_bouc_wen"] = time.perf_counter() - ts

        skip = first_period_samples(sine.u)
        ts = time.perf_counter()
        self.pi_thresholds_, self.pi_weights_ = fit_prandtl_ishlinskii(
            sine.u, sine.y, self.pi_thresholds, skip)
        self.timings_["prandtl_ishlinskii"] = time.perf_counter() - ts

        self.quality_ = self._quality(sine, sweep, skip)
        return self

    def _quality(self, sine, sweep, skip):
        q = {}
        w = bw_output(self.bw_, sine.u)
        q["bouc_wen"] = fit_quality(w, sine.y, skip)  # the static BW model alone (Table 1 "BW")
        q["bouc_wen"]["fitness"] = float(self.bw_result_.fun)
        _, y_sweep = rbw_output(self.bw_, self.linear_, sweep.u)
        q["linear"] = fit_quality(y_sweep, sweep.y, first_period_samples(sweep.u))  # whole RBW
        # the inverse, in um: how close BW(IBW(y)) comes to y on the identification sine
        r = sine.y
        q["inverse_bouc_wen"] = fit_quality(bw_output(self.bw_, bw_output(self.ibw_, r, True)),
                                            r, skip)
        u_model = bw_output(self.ibw_, smooth(sine.y, self.ibw_smooth_hz), True)
        q["inverse_bouc_wen"]["rms_v"] = rms((u_model - sine.u)[skip:])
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
        return rbw_output(self.bw_, self.linear_, u)

    def validate(self, recordings):
        """Table 1 rows for validation recordings: BW-only and RBW MAX % and RMS um vs measured y."""
        self._check_fitted()
        rows = []
        for i, rec in enumerate(recordings):
            rec = _as_recording(rec, f"validation {i + 1}")
            w, y_model = self.predict(rec.u)
            skip = first_period_samples(rec.u)
            f = dominant_frequency(rec.u, rec.dt)
            for method, model in (("bw", w), ("rbw", y_model)):
                q = fit_quality(model, rec.y, skip)
                rows.append({"source": rec.source, "frequency_hz": f, "method": method, **q})
        return rows

    def plot_validation(self, recordings, path):
        """PNG of the measured loops (y against u) with the BW and RBW model loops."""
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        self._check_fitted()
        recs = [_as_recording(r, f"validation {i + 1}") for i, r in enumerate(recordings)]
        fig, axes = plt.subplots(1, len(recs), figsize=(4.2 * len(recs), 4.0), squeeze=False)
        for ax, rec in zip(axes[0], recs):
            w, y_model = self.predict(rec.u)
            k = first_period_samples(rec.u)
            ax.plot(rec.u[k:], rec.y[k:], "k-", lw=1.6, label="measured")
            ax.plot(rec.u[k:], w[k:], "C0--", lw=1.0, label="BW")
            ax.plot(rec.u[k:], y_model[k:], "C3:", lw=1.2, label="RBW")
            ax.set_title(f"{dominant_frequency(rec.u, rec.dt):.3g} Hz: "
                         f"{os.path.basename(rec.source)}", fontsize=9)
            ax.set_xlabel("u [V]")
            ax.set_ylabel("y [µm]")
            ax.grid(True, alpha=0.3)
        axes[0][0].legend(loc="upper left", fontsize=8)
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        return path

    # ---- parameter file --------------------------------------------------------------------
    def to_dict(self):
        self._check_fitted()
        q = getattr(self, "quality_", {})
        d = {
            "bouc_wen": {**self.bw_, **q.get("bouc_wen", {})},
            "linear": {"fn": self.fn_, "zeta": self.zeta_, "b": [float(x) for x in self.linear_.b],
                       "a": [float(x) for x in self.linear_.a], "dt": float(self.linear_.dt),
                       **q.get("linear", {})},
            "inverse_bouc_wen": {**self.ibw_, **q.get("inverse_bouc_wen", {})},
            "prandtl_ishlinskii": {"thresholds": list(self.pi_thresholds_),
                                   "weights": list(self.pi_weights_),
                                   **q.get("prandtl_ishlinskii", {})},
        }
        meta = {"created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                "method": "CMTPDE (BW, IBW), RLS/IV ARX(2,2,1) (linear), NNLS (PI); "
                          "see docs/identification.md"}
        for k, v in getattr(self, "sources_", {}).items():
            meta[f"{k}_recording"] = v
        return {"identification": meta, **d, **self.fmu_parameters()}

    def fmu_parameters(self):
        """{"plant": {...}, "controller": {...}}: the identified values under the parameter names
        of PmpPlant.fmu (static BW, fn, zeta) and PmpController.fmu (inverse BW, fn, zeta and the
        PI operators "pi_r[i]", "pi_w[i]"). ValueError if the PI fit has not exactly the
        controller's CONTROLLER_PI_OPERATORS operators."""
        self._check_fitted()
        n = len(self.pi_weights_)
        if n != CONTROLLER_PI_OPERATORS or len(self.pi_thresholds_) != n:
            raise ValueError(
                f"the [controller] table needs exactly {CONTROLLER_PI_OPERATORS} PI operators "
                f"(PmpController.fmu's pi_r[1..{CONTROLLER_PI_OPERATORS}], "
                f"pi_w[1..{CONTROLLER_PI_OPERATORS}]); this fit has {len(self.pi_thresholds_)} "
                f"thresholds and {n} weights (pi_thresholds)")
        return self._fmu_tables()

    def _fmu_tables(self):
        lin = {"fn": float(self.fn_), "zeta": float(self.zeta_)}
        ctrl = {**{k: float(v) for k, v in self.ibw_.items()}, **lin}
        ctrl.update({f"pi_r[{i}]": float(r) for i, r in enumerate(self.pi_thresholds_, 1)})
        ctrl.update({f"pi_w[{i}]": float(w) for i, w in enumerate(self.pi_weights_, 1)})
        return {"plant": {**{k: float(v) for k, v in self.bw_.items()}, **lin},
                "controller": ctrl}

    def to_toml(self):
        return dumps_toml(self.to_dict(), header=(
            "pmp-cosim identified parameters (identification/fit.py)\n"
            "rms_um, max_percent: fit quality, first period skipped: bouc_wen = static BW vs y on\n"
            "the 1 Hz sine; linear = RBW vs y on the sweep; inverse_bouc_wen = BW(IBW(y)) vs y;\n"
            "prandtl_ishlinskii = PI vs y on the 1 Hz sine"))

    def write(self, path):
        text = self.to_toml()
        with open(path, "w", encoding="utf-8") as fh:
            fh.write(text)
        return path

    @classmethod
    def from_dict(cls, d, source="<dict>"):
        def table(name, keys):
            if name not in d or not isinstance(d[name], dict):
                raise ValueError(f"{source}: missing table [{name}]")
            t = d[name]
            missing = [k for k in keys if k not in t]
            if missing:
                raise ValueError(f"{source}: table [{name}] lacks {', '.join(missing)}")
            return t

        self = cls()
        bw = table("bouc_wen", PARAMETER_NAMES)
        ibw = table("inverse_bouc_wen", PARAMETER_NAMES)
        lin = table("linear", ("b", "a", "dt"))
        pi = table("prandtl_ishlinskii", ("thresholds", "weights"))
        self.bw_ = {k: float(bw[k]) for k in PARAMETER_NAMES}
        self.ibw_ = {k: float(ibw[k]) for k in PARAMETER_NAMES}
        check_bw_parameters(**self.bw_, prefix="bouc_wen.")
        check_bw_parameters(**self.ibw_, prefix="inverse_bouc_wen.")
        try:
            self.linear_ = LinearBlock(lin["b"], lin["a"], lin["dt"])
        except ValueError as exc:
            raise ValueError(f"{source}: table [linear]: {exc}") from None
        fn, zeta = self.linear_.natural_frequency_and_damping()
        self.fn_ = float(lin.get("fn", fn))
        self.zeta_ = float(lin.get("zeta", zeta))
        self.linear_.fn, self.linear_.zeta = self.fn_, self.zeta_
        PrandtlIshlinskii(pi["thresholds"], pi["weights"], prefix="prandtl_ishlinskii.")
        self.pi_thresholds_ = [float(x) for x in pi["thresholds"]]
        self.pi_weights_ = [float(x) for x in pi["weights"]]
        self.quality_ = {}
        for name, keys in (("bouc_wen", ("rms_um", "max_percent", "fitness")),
                           ("linear", ("rms_um", "max_percent")),
                           ("inverse_bouc_wen", ("rms_um", "max_percent", "rms_v")),
                           ("prandtl_ishlinskii", ("rms_um", "max_percent"))):
            q = {k: float(d[name][k]) for k in keys if k in d[name]}
            if q:
                self.quality_[name] = q
        meta = d.get("identification", {})
        self.sources_ = {k[:-len("_recording")]: v for k, v in meta.items()
                         if k.endswith("_recording")}
        self._check_fmu_tables(d, source)
        return self

    def _check_fmu_tables(self, d, source):
        """[plant] and [controller] (optional: older files lack them) must repeat the fitted
        values exactly: the FMUs get those tables, this class reads the others. Further names
        (other FMU parameters a user adds, e.g. noise_std) are left to the scenario loader."""
        want = self._fmu_tables()
        for name in FMU_TABLES:
            if name not in d:
                continue
            t = d[name]
            if not isinstance(t, dict):
                raise ValueError(f"{source}: [{name}] is not a table")
            for k, ref in want[name].items():
                v = t.get(k)
                if v is None:
                    raise ValueError(f"{source}: table [{name}] lacks {k} (the FMU would use its "
                                     "default, not the identified value)")
                same = (isinstance(v, (int, float)) and not isinstance(v, bool)
                        and (float(v) == ref or (math.isnan(v) and math.isnan(ref))))
                if not same:
                    raise ValueError(f"{source}: [{name}] {k} = {v!r} differs from the identified "
                                     f"value {ref!r} (the other tables); [{name}] is the copy for "
                                     "the FMU: change both, or remove the table")

    @classmethod
    def read(cls, path):
        try:
            with open(path, "rb") as fh:
                d = tomllib.load(fh)
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"{path}: not a valid TOML parameter file ({exc})") from None
        return cls.from_dict(d, source=os.fspath(path))

    def summary(self):
        """Human-readable table of the identified parameters and their fit quality."""
        self._check_fitted()
        q = self.quality_
        lines = ["block               parameters" + " " * 38 + "RMS [um]  MAX [%]"]

        def row(name, text):
            qq = q.get(name, {})
            rm, mx = qq.get("rms_um", math.nan), qq.get("max_percent", math.nan)
            lines.append(f"{name:<19} {text:<48} {rm:8.4f}  {mx:7.3f}")

        row("bouc_wen", " ".join(f"{k}={v:.5g}" for k, v in self.bw_.items()))
        row("linear", f"fn={self.fn_:.5g} Hz zeta={self.zeta_:.4g} (ARX {len(self.linear_.a) - 1})")
        row("inverse_bouc_wen", " ".join(f"{k}={v:.5g}" for k, v in self.ibw_.items()))
        row("prandtl_ishlinskii", f"{len(self.pi_weights_)} play operators, "
                                  f"r <= {max(self.pi_thresholds_):.3g} V")
        return "\n".join(lines)


def identify(sine, sweep, **hyper):
    """Fit every parameter (BW, linear block, IBW, PI) from the 1 Hz sine and the 1..100 Hz sweep.

    sine, sweep: Recording, file path, or (u, y) / (t, u, y) arrays. hyper: RBWIdentification's.
    """
    return RBWIdentification(**hyper).fit(sine, sweep)


def load_parameters(path):
    """A fitted RBWIdentification from a TOML parameter file written by `write`."""
    return RBWIdentification.read(path)


def format_validation(rows):
    """Table 1 layout: frequency, then BW and RBW MAX error rate [%] and RMS error [um]."""
    by_source = {}
    for r in rows:
        by_source.setdefault((r["source"], r["frequency_hz"]), {})[r["method"]] = r
    out = [f"{'input':<28} {'f [Hz]':>7}  {'BW MAX%':>8} {'BW RMS':>8}  {'RBW MAX%':>8} {'RBW RMS':>8}"]
    for (src, f), m in by_source.items():
        bw, rbw = m.get("bw", {}), m.get("rbw", {})
        out.append(f"{os.path.basename(src)[:28]:<28} {f:7.3g}  {bw.get('max_percent', math.nan):8.3f} "
                   f"{bw.get('rms_um', math.nan):8.4f}  {rbw.get('max_percent', math.nan):8.3f} "
                   f"{rbw.get('rms_um', math.nan):8.4f}")
    return "\n".join(out)


# ---- TOML writer (tomllib only reads) ---------------------------------------------------------
def _toml_key(k):
    k = str(k)
    if k and all(c.isalnum() or c in "_-" for c in k):
        return k
    return json.dumps(k)


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v))  # repr round-trips; inf, -inf and nan are TOML too
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)  # a JSON string is a TOML basic string
    if isinstance(v, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"TOML writer: cannot write {type(v).__name__} value {v!r}")


def dumps_toml(tables, header=None):
    """Write {table: {key: value}} as TOML (scalars, strings and flat arrays: all this file needs)."""
    out = []
    if header:
        out += [f"# {line}" if line else "#" for line in header.splitlines()]
        out.append("")
    for name, table in tables.items():
        out.append(f"[{_toml_key(name)}]")
        for k, v in table.items():
            out.append(f"{_toml_key(k)} = {_toml_value(v)}")
        out.append("")
    return "\n".join(out)
