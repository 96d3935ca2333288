"""Structure selection: which of the extended plant's optional parts the data ask for
(docs/identification.md, "Structure selection"; the parts: docs/model.md, "Extended plant").

A candidate structure is (creep modes 0 or 3, asymmetry off/on, extra real poles 0..2, input delay
0..3 samples). Every candidate's parameters are fitted by output error (scipy least_squares,
trust region reflective, within bounds) on the estimation part of both records, the first
(1 - HOLD_OUT) of each; its held-out RMS is the output error on the rest, simulated on through
the whole record. The linear block is parametrised by its continuous poles (fn, zeta > 0 and
corner frequencies > 0), so every estimate is stable by construction: no unstable G can come
out, whatever the data. The search runs in two stages, since the linear structure is cheap to
fit and the nonlinear one is not:

1. linear: for each (poles, delay), G alone from w = BW(u) (the first CMTPDE fit) to y on the
   sweep, multi-started in fn;
2. nonlinear: for the chosen (poles, delay), creep and asymmetry on/off, all parameters jointly.

The chosen candidate is the lowest held-out RMS, a more complex one needing to beat a simpler one
by PARSIMONY; it is then refitted on all samples.
"""
import itertools
import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import lfilter, lfilter_zi

from fmus.pmp_model.linear import DT, MAX_DELAY, plant_poles, zoh_poles

from . import plantsim
from .refine import FN_BOUNDS, PENALTY, ZETA_BOUNDS

HOLD_OUT = 0.2  # the last fifth of each record is never fitted, only predicted
PARSIMONY = 0.03  # a candidate with more parameters must lower the held-out RMS by 3 %
CREEP_TAUS = (1.0, 0.1, 0.01)  # s: the three modes' starts, a decade apart
CREEP_TAU_SPAN = 10.0 ** 0.5  # each tau within half a decade of its start either way
BOUNDS = {"d2": (-0.02, 0.02), "fn": FN_BOUNDS, "zeta": ZETA_BOUNDS,
          "fp1": (100.0, 50000.0), "fp2": (100.0, 50000.0),
          "creep_gain": (-0.3, 0.5), "creep_gain2": (-0.3, 0.5), "creep_gain3": (-0.3, 0.5)}
FN_STARTS = (300.0, 1000.0, 3000.0)
REJECT = 3.0  # the linear stage: no longer delay once one predicts the held-out part 3x worse
LINEAR_NAMES = ("fn", "zeta", "fp1", "fp2")  # G: its resonance, then the extra real poles
CREEP_SUFFIXES = ("", "2", "3")  # PmpPlant's creep modes: creep_gain, creep_gain2, ...


@dataclass(frozen=True)
class Structure:
    creep: int = 0        # creep modes: 0 or 3
    asymmetry: bool = False
    poles: int = 0        # extra real poles of G: 0..2
    delay: int = 0        # input delay [samples]: 0..MAX_DELAY

    def names(self, taus=False):
        """The fitted parameters; the creep modes' time constants only with taus (else they stay
        at CREEP_TAUS: the gains then enter linearly, which the candidates' short fits need)."""
        n = ["d", "alpha", "beta", "gamma"] + (["d2"] if self.asymmetry else [])
        n += LINEAR_NAMES[:2 + self.poles]
        for s in CREEP_SUFFIXES[:self.creep]:
            n += [f"creep_gain{s}"] + ([f"creep_tau{s}"] if taus else [])
        return n

    @property
    def label(self):
        return (f"creep {'on' if self.creep else 'off'}, asymmetry "
                f"{'on' if self.asymmetry else 'off'}, order {2 + self.poles}, delay {self.delay}")

    def values(self, x, names=None):
        """{PmpPlant parameter: value} of the parameter vector x (delay included)."""
        v = dict(zip(names or self.names(), (float(t) for t in x)))
        for i, s in enumerate(CREEP_SUFFIXES[:self.creep]):
            v.setdefault(f"creep_tau{s}", CREEP_TAUS[i])
        v["delay"] = self.delay
        return v


def bounds_of(names, bw_bounds):
    out = dict(zip(("d", "alpha", "beta", "gamma"), bw_bounds))
    for i, s in enumerate(CREEP_SUFFIXES):
        t = CREEP_TAUS[i]
        out[f"creep_tau{s}"] = (t / CREEP_TAU_SPAN, t * CREEP_TAU_SPAN)
    out.update(BOUNDS)
    return [tuple(map(float, out[n])) for n in names]


class _Residuals:
    """What both problems share: a refused or non-finite parameter set's residuals, the RMS."""

    def penalised(self, r=None):
        """r when it is finite, else (or with no r: the core refused the set) PENALTY's."""
        if r is not None and np.all(np.isfinite(r)):
            return r
        return np.full(self.n, PENALTY / math.sqrt(self.n))

    def rms(self, x):
        return float(np.sqrt(np.sum(self.residuals(x) ** 2)))


class OutputErrorProblem(_Residuals):
    """Residuals of a structure's plant output over records, per sqrt(samples), with a mask: the
    estimation samples (fit) or the held-out ones (judge)."""

    def __init__(self, records, structure, part="fit", hold_out=HOLD_OUT, dt=DT, taus=False):
        self.u = [np.ascontiguousarray(u, dtype=float) for u, _ in records]
        self.y = [np.asarray(y, dtype=float) for _, y in records]
        cut = [int(round(len(u) * (1.0 - hold_out))) for u in self.u]
        if part == "fit":  # the plant is causal: the estimation part is a record's head alone
            self.u = [u[:c] for u, c in zip(self.u, cut)]
            self.y = [y[:c] for y, c in zip(self.y, cut)]
        self.mask = [np.arange(len(u)) >= c if part == "judge" else np.ones(len(u), bool)
                     for u, c in zip(self.u, cut)]
        self.n = int(sum(m.sum() for m in self.mask))
        self.structure, self.names, self.dt = structure, structure.names(taus), dt

    def simulate(self, x):
        v = self.structure.values(x, self.names)
        kp = plantsim.kernel_parameters(v, self.dt)
        out = []
        for u in self.u:
            y = np.empty_like(u)
            plantsim.simulate_plant_into(*kp, u, y)
            out.append(y)
        return out

    def residuals(self, x):
        try:
            sims = self.simulate(x)
        except ValueError:  # beta <= |gamma|, a repeated pole: the core refuses the set
            return self.penalised()
        r = np.concatenate([(s - y)[m] for s, y, m in zip(sims, self.y, self.mask)])
        r /= math.sqrt(self.n)
        return self.penalised(r)


def least_squares_fit(problem, x0, bounds, max_nfev=200):
    """(x, rms, info) by trf within bounds from x0 (clipped inside); never worse than x0."""
    lo = np.array([b[0] for b in bounds])
    hi = np.array([b[1] for b in bounds])
    x0 = np.clip(np.asarray(x0, float), lo + 1e-9 * (hi - lo), hi - 1e-9 * (hi - lo))
    before = problem.rms(x0)
    scale = np.maximum(np.abs(x0), 1e-3 * (hi - lo))
    res = least_squares(problem.residuals, x0, bounds=(lo, hi), x_scale=scale, method="trf",
                        diff_step=1e-7, ftol=1e-10, xtol=1e-10, gtol=1e-10, max_nfev=max_nfev)
    x = res.x if problem.rms(res.x) <= before else x0
    # a creep mode's time constant on its bound says only that the mode is small or slower
    # than the record: its gain carries what the data show, so it is not a bound to report
    at_bound = [problem.names[i] for i in np.flatnonzero(res.active_mask)
                if not problem.names[i].startswith("creep_tau")]
    return x, problem.rms(x), {"nfev": int(res.nfev), "status": int(res.status),
                               "at_bound": at_bound, "cost_before_um": before}


# ---- stage 1: the linear structure ------------------------------------------------------------
class LinearProblem(_Residuals):
    """G alone (fn, zeta, fp...) from a given static output w to y: cheap (lfilter)."""

    def __init__(self, w, y, poles, delay, part="fit", hold_out=HOLD_OUT, dt=DT):
        self.w, self.y = np.asarray(w, float), np.asarray(y, float)
        cut = int(round(len(w) * (1.0 - hold_out)))
        if part == "fit":  # (causal, as OutputErrorProblem's)
            self.w, self.y = self.w[:cut], self.y[:cut]
        idx = np.arange(len(self.w))
        self.mask = idx >= cut if part == "judge" else np.ones(len(self.w), bool)
        self.n = int(self.mask.sum())
        self.poles, self.delay, self.dt = poles, delay, dt
        self.names = list(LINEAR_NAMES[:2 + poles])

    def residuals(self, x):
        try:
            b, a = zoh_poles(plant_poles(x[0], x[1], tuple(x[2:])), self.dt)
        except ValueError:
            return self.penalised()
        b, a = (0.0,) * self.delay + b, a + (0.0,) * self.delay
        # from the steady state of the first input (unit DC gain), as the plant starts at rest
        ym, _ = lfilter(b, a, self.w, zi=lfilter_zi(b, a) * self.w[0])
        r = (ym - self.y)[self.mask] / math.sqrt(self.n)
        return self.penalised(r)


def fit_linear(w, y, poles, delay, dt=DT, starts=None):
    """(x = [fn, zeta, fp...], held-out RMS, estimation RMS) of one linear structure, from each
    start (default: fn over FN_STARTS) of its first two or all parameters."""
    fit = LinearProblem(w, y, poles, delay, "fit", dt=dt)
    bounds = [BOUNDS[n] for n in fit.names]
    best = None
    for x0 in starts or [[fn0, 0.7] for fn0 in FN_STARTS]:
        x0 = list(x0[:2 + poles]) + [4000.0, 9000.0][len(x0) - 2:poles]
        x, rms, _ = least_squares_fit(fit, x0, bounds, max_nfev=30)
        if best is None or rms < best[1]:
            best = (x, rms)
    judge = LinearProblem(w, y, poles, delay, "judge", dt=dt)
    return best[0], judge.rms(best[0]), best[1]


def select_linear(w_sweep, y_sweep, dt=DT):
    """Stage 1: every (poles, delay), each started from its simpler neighbours' fits (the
    simplest from FN_STARTS); returns (rows, (poles, delay), x of the chosen). (Stage 3 started
    from stage 1's fits instead: 25 % faster, but it chose another structure on stage 0 of the
    hidden family, a worse one on the 100 Hz triangle without the wide chirp.) A longer delay
    is not tried once one predicts the held-out part REJECT times worse than the best shorter
    one of its order: a delay only lags further (the rejected were pinned on zeta, ~30 % of
    the stage's time)."""
    rows, fitted = [], {}
    for poles in range(3):
        best = math.inf
        for delay in range(MAX_DELAY + 1):
            starts = [fitted[k] for k in ((poles - 1, delay), (poles, delay - 1)) if k in fitted]
            x, held, est = fit_linear(w_sweep, y_sweep, poles, delay, dt, starts or None)
            fitted[(poles, delay)] = list(x)
            rows.append({"poles": poles, "delay": delay, "x": x, "held_out_rms_um": held,
                         "estimation_rms_um": est, "n_parameters": 2 + poles + (delay > 0),
                         "pinned": linear_pinned(x)})
            if held > REJECT * best:
                break
            best = min(best, held)
    chosen = parsimonious([r for r in rows if not r["pinned"]] or rows)
    return rows, (chosen["poles"], chosen["delay"]), chosen["x"]


def linear_pinned(x):
    """A linear fit whose zeta or a corner ended on its bound: the data did not set it (a corner
    at 50 kHz is a pole the data do not want; the structure with one fewer says the same)."""
    names = LINEAR_NAMES[:len(x)]
    return any(not (BOUNDS[n][0] * 1.001 < v < BOUNDS[n][1] * 0.999)
               for n, v in zip(names, x) if n != "fn")


def parsimonious(rows):
    """The row of least held-out RMS, unless one with fewer parameters is within PARSIMONY."""
    best = min(rows, key=lambda r: r["held_out_rms_um"])
    simpler = [r for r in rows if r["n_parameters"] < best["n_parameters"]
               and r["held_out_rms_um"] <= best["held_out_rms_um"] * (1.0 + PARSIMONY)]
    if simpler:
        return parsimonious(simpler)
    return best


# ---- stage 2: creep and asymmetry, all parameters jointly -------------------------------------
def start_vector(structure, bw, linear_x, previous=None):
    """x0 of a structure: the BW fit, the linear stage's G, small creep, no asymmetry; values of
    a previous fit (a dict) where it has them."""
    start = dict(zip(("d", "alpha", "beta", "gamma"), bw))
    start.update(zip(LINEAR_NAMES, linear_x))
    start["d2"] = 0.0
    for i, s in enumerate(CREEP_SUFFIXES):
        start[f"creep_gain{s}"], start[f"creep_tau{s}"] = 0.005, CREEP_TAUS[i]
    start.update(previous or {})
    return [start[n] for n in structure.names()]


def fit_candidate(records, structure, x0, bw_bounds, dt=DT, max_nfev=120):
    """One candidate on the estimation samples: its row (x, RMS, held-out RMS, bounds hit)."""
    fit = OutputErrorProblem(records, structure, "fit", dt=dt)
    bounds = bounds_of(fit.names, bw_bounds)
    x, est, info = least_squares_fit(fit, x0, bounds, max_nfev=max_nfev)
    held = OutputErrorProblem(records, structure, "judge", dt=dt).rms(x)
    return {"structure": structure, "x": x, "estimation_rms_um": est, "held_out_rms_um": held,
            "n_parameters": len(fit.names), "at_bound": info["at_bound"], "nfev": info["nfev"]}


def static_and_creep(records, structure, x, dt=DT):
    """(w, target) on the linear stage's record (the last: the sweep, or the wide chirp) for the
    linear stage: the static block's output of the fitted structure, and y less its creep (the
    creep modes add to y after G)."""
    u, y = records[-1]
    v = structure.values(x)
    w = plantsim.static(v, u)
    creep = plantsim.simulate(v, u, dt) - plantsim.simulate(
        {k: val for k, val in v.items() if not k.startswith("creep")}, u, dt)
    return w, y - creep


def select(records, bw, w_sweep, y_sweep, bw_bounds, dt=DT, progress=None, max_nfev=40):
    """The stages of the module docstring: (candidate rows, the chosen row refitted on every
    sample with the creep time constants free, the linear stage's rows).
    records: [(u, y) of the sine, (u, y) of the sweep] and (u, y) of the wide chirp if there is
    one; w_sweep, y_sweep: the static output and y on the last record, the linear stage's."""
    say = progress or (lambda text: None)
    say("structure selection, stage 1: linear block orders 2-4 and delays 0-3 on the "
        + ("wide chirp" if len(records) > 2 else "sweep"))
    _, (poles, delay), lin_x = select_linear(w_sweep, y_sweep, dt)
    rows = []
    for creep, asym in ((0, False), (0, True), (3, False), (3, True)):
        st = Structure(creep, asym, poles, delay)
        say(f"structure selection, stage 2: {st.label}")
        rows.append(fit_candidate(records, st, start_vector(st, bw, lin_x, _simpler(rows, st)),
                                  bw_bounds, dt, max_nfev))
    best = choose(rows)
    say("structure selection, stage 3: the linear block again, with that hysteresis and creep")
    w, target = static_and_creep(records, best["structure"], best["x"], dt)
    lin_rows, _, _ = select_linear(w, target, dt)
    st0 = best["structure"]
    done = {(r["structure"].poles, r["structure"].delay) for r in rows}
    ranked = sorted((r for r in lin_rows if not r["pinned"]), key=lambda r: r["held_out_rms_um"])
    for lr in ranked[:2]:  # the two best linear structures, as full candidates
        if (lr["poles"], lr["delay"]) in done:
            continue
        st = Structure(st0.creep, st0.asymmetry, lr["poles"], lr["delay"])
        say(f"structure selection, stage 3: {st.label}")
        prev = {k: v for k, v in st0.values(best["x"]).items() if k in Structure(
            st0.creep, st0.asymmetry).names()}
        prev.update(zip(LINEAR_NAMES, lr["x"]))
        rows.append(fit_candidate(records, st, start_vector(st, bw, lr["x"], prev), bw_bounds,
                                  dt, max_nfev))
    best = choose(rows)
    st = best["structure"]
    say(f"structure chosen: {st.label}; refitting on every sample")
    problem = OutputErrorProblem(records, st, "all", dt=dt, taus=True)
    x0 = [st.values(best["x"])[n] for n in problem.names]
    x, rms, info = least_squares_fit(problem, x0, bounds_of(problem.names, bw_bounds),
                                     max_nfev=3 * max_nfev)
    final = {**best, "x": x, "names": problem.names, "rms_um": rms, "at_bound": info["at_bound"],
             "cost_before_um": info["cost_before_um"], "nfev": info["nfev"]}
    return rows, final, lin_rows


def _simpler(rows, st):
    """Values of the fitted candidates nested in st (a start inside st's basin)."""
    prev = {}
    for other in rows:
        o = other["structure"]
        if o.creep <= st.creep and o.asymmetry <= st.asymmetry:
            prev.update({k: v for k, v in o.values(other["x"]).items()
                         if k in st.names() and k != "delay"})
    return prev


def choose(rows):
    """The parsimonious candidate; one that ended on a structural bound yields to the best of
    the others only where that one is within PINNED_MARGIN of it (a bound hit by a far better
    candidate says a part is near its limit, not that the structure is wrong: the warning
    names it)."""
    best = parsimonious(rows)
    free = [r for r in rows if not pinned(r)]
    if pinned(best) and free:
        alt = parsimonious(free)
        if alt["held_out_rms_um"] <= PINNED_MARGIN * best["held_out_rms_um"]:
            return alt
    return best


PINNED_MARGIN = 1.2


def pinned(row):
    """True when a structural parameter (not a creep gain near 0) ended on its bound."""
    return any(n in LINEAR_NAMES or n == "d2" for n in row["at_bound"])
