"""Fair tuning: one procedure for every feedback controller's gains, on a reference that is not in
the comparison, then frozen as data (`scenarios/gains.toml`).

Procedure (the same for each controller):
- tuning reference: a sum of three tones, slow to fast, that is none of the comparison's
  references (those are single sines and triangles at 1/10/50/100 Hz, 1-20 Hz damped chirps and
  a 20 Hz sine); a gain set that is fast but unstable on slow motion, as a large MIT-rule rate
  can be, must not win:
      r(t) = 18 - 9 cos(2 pi 3 t) - 5 cos(2 pi 23 t) - 4 cos(2 pi 70 t)  [um],  0.7 s,
  on the default virtual platform with 10 nm sensor noise (seed 1), so that no gain set earns
  its score by amplifying noise the comparison does not have;
- cost: RMS tracking error r - y after the first 0.05 s, the worse of the gains as found and the
  gains doubled: every controller keeps a 6 dB gain margin (without it the search walks the
  MIT-rule rate up to where sensor noise alone sets off bursting);
- search: Nelder-Mead over log10 of the gains (PID: kp, ki, kd; MRAC: mu) from one fixed start,
  in the fast engine (engine.closedloop.closed_loop: the model core's kernels compiled, the same
  samples as the FMUs);
- ICC has no gains. Every controller gets the same budget of cost evaluations;
- on an identified model (`pmp tune --parameters`, `pmp pipeline` on a stage of your own:
  `against_icc`), a constraint against the feed-forward alone: the gains must track each of the
  comparison's sines and triangles (FREQUENCIES, Tables 2-3, as their scenarios run them) on that
  model no worse than ICC does, in MAX % and in RMS, within ICC_TOLERANCE (ties at the
  remanent-displacement floor of 1-10 Hz). It enters the search as a penalty: the cost times
  1 + ICC_PENALTY * (the worst ratio to ICC's figure - 1 - ICC_TOLERANCE, where > 0), and where
  the search ends with the penalty on, a second search from gains a decade below START (the
  feasible gains may be low ones), the better of the two kept. Without it a
  loop's sensitivity peak near its crossover can make the RMS optimum of the three tones worse
  than ICC at a fast triangle's corners (docs/pipeline.md); detuning all gains by one factor
  does not cure that (a slow integrator then leaves the short fast runs' transient). The default
  platform's frozen gains predate it and stay as they are (its figures do not change): there, in
  MAX %, IBW+PID and IPI+PID are 9-27 % worse than ICC on the 50 and 100 Hz triangles.
"""
import math
from functools import lru_cache
from pathlib import Path

import numpy as np

from cosim.references import Sine, Triangle
from fmus.pmp_model import DT, error_figures
from fmus.pmp_model.files import dumps_toml, read_fmu_tables, write_text_atomic
from pmp.experiments import FREQUENCIES, NOISE, tracking_duration

GAINS_FILE = Path(__file__).resolve().parents[1] / "scenarios" / "gains.toml"
TUNED = {"ibw_pid": ("kp", "ki", "kd"), "ipi_pid": ("kp", "ki", "kd"),
         "rdi_pid": ("kp", "ki", "kd"), "ibw_mrac": ("mu",), "rdi_mrac": ("mu",)}
START = {"kp": 0.1, "ki": 300.0, "kd": 1e-5, "mu": 0.01}
MAX_EVALUATIONS = 120
T_TUNE = 0.7
SKIP = 0.05
ICC_PENALTY = 100.0  # the cost's factor per unit of the worst excess over ICC (against_icc)
LOW_START_DECADES = 1.0  # against_icc: the second search's start, below START (log10 of the gains)
ICC_TOLERANCE = 0.02  # relative: ties at the remanent-displacement floor (docs/model.md) are ties


def tuning_reference():
    t = np.arange(int(round(T_TUNE / DT)) + 1) * DT
    return (18.0 - 9.0 * np.cos(2 * np.pi * 3 * t) - 5.0 * np.cos(2 * np.pi * 23 * t)
            - 4.0 * np.cos(2 * np.pi * 70 * t))


def tuning_cost(mode, gains, plant_params=None, controller_params=None):
    """The tuning cost: the worse RMS error of the gains and of the gains doubled."""
    doubled = {k: 2.0 * v for k, v in gains.items()}
    return max(tracking_rms(mode, gains, plant_params, controller_params),
               tracking_rms(mode, doubled, plant_params, controller_params))


def loop_parameters(mode, gains, plant_params=None, controller_params=None):
    """(plant, controller) parameters of one closed loop: the plant with the rig's sensor noise
    (NOISE, seeded) unless plant_params say otherwise, the controller in `mode` with `gains`."""
    return ({"noise_std": NOISE, "noise_seed": 1, **(plant_params or {})},
            {"mode": mode, **(controller_params or {}), **gains})


def tracking_rms(mode, gains, plant_params=None, controller_params=None):
    """RMS tracking error of one controller on the tuning reference."""
    from engine.closedloop import closed_loop  # why: numba loads only when a tuning runs
    r = tuning_reference()
    plant, ctrl = loop_parameters(mode, gains, plant_params, controller_params)
    with np.errstate(all="ignore"):  # a diverging trial gain set just scores badly
        # the fast engine: simulate_closed_loop compiled, the same samples (tests/engine)
        out = closed_loop(plant, ctrl, r[:-1], r[1:])
        rms = error_figures(r[:-1] - out["y"], r[:-1], skip=int(round(SKIP / DT)))[1]
    return rms if math.isfinite(rms) else 1e9


def tune(mode, plant_params=None, controller_params=None, max_evaluations=MAX_EVALUATIONS,
         icc=None):
    """Gains of one feedback controller by the procedure above: ({name: value}, cost). icc:
    ICC's reference_figures on this plant, the constraint against it (the module doc)."""
    names = TUNED[mode]
    x0 = np.log10([START[n] for n in names])

    def cost(x):
        gains = dict(zip(names, (10.0 ** x).tolist()))
        c = tuning_cost(mode, gains, plant_params, controller_params)
        if icc is not None:
            excess = icc_excess(reference_figures(mode, gains, plant_params, controller_params), icc)
            c *= 1.0 + ICC_PENALTY * max(excess - ICC_TOLERANCE, 0.0)
        return c

    from scipy.optimize import minimize  # why: ~0.5 s to import; only a tuning needs it

    def search(start):
        return minimize(cost, start, method="Nelder-Mead",
                        options={"maxfev": max_evaluations, "xatol": 1e-3, "fatol": 1e-6,
                                 "initial_simplex": np.vstack([start] + [start + 0.5 * e for e in
                                                                         np.eye(len(start))])})
    res = search(x0)
    if icc is not None and res.fun > tuning_cost(mode, dict(zip(names, (10.0 ** res.x).tolist())),
                                                 plant_params, controller_params) * (1 + 1e-9):
        # the constraint still bites: search again from gains a decade lower, keep the better
        low = search(x0 - LOW_START_DECADES)
        res = low if low.fun < res.fun else res
    return {n: float(10.0 ** v) for n, v in zip(names, res.x)}, float(res.fun)


@lru_cache(maxsize=1)  # the same arrays for every cost evaluation (~12 % of one; read only)
def comparison_references():
    """{label: (r, f)} of the comparison's tracking references (Tables 2 and 3: 18 um sines and
    triangles at FREQUENCIES), sampled as their scenarios are: r[0..n], n = duration / DT."""
    out = {}
    for wave, kind in (("sine", Sine), ("triangle", Triangle)):
        for f in FREQUENCIES:
            n = int(round(tracking_duration(f) / DT))
            r = kind(amplitude=18.0, frequency=float(f)).sample(n + 1, DT)
            r.setflags(write=False)  # shared by every call (the cache)
            out[f"{wave} {f} Hz"] = (r, f)
    return out


def reference_figures(mode, gains, plant_params=None, controller_params=None):
    """{label: (MAX %, RMS um)} of one controller on each comparison reference, the first period
    skipped (as the scenarios' metrics), on the plant with the comparison's sensor noise."""
    from engine.closedloop import closed_loop  # why: numba loads only when a tuning runs
    plant, ctrl = loop_parameters(mode, gains, plant_params, controller_params)
    out = {}
    with np.errstate(all="ignore"):
        for label, (r, f) in comparison_references().items():
            y = closed_loop(plant, ctrl, r[:-1], r[1:])["y"]
            mx, rms = error_figures(r[:-1] - y, r[:-1], skip=int(round(1.0 / f / DT)))
            out[label] = (mx, rms) if math.isfinite(mx) and math.isfinite(rms) else (1e9, 1e9)
    return out


def worse_than(figures, icc, tolerance=ICC_TOLERANCE):
    """Labels of the references where `figures` are worse than ICC's (MAX % or RMS) by more than
    the relative tolerance."""
    return [label for label, (mx, rms) in figures.items()
            if mx > icc[label][0] * (1 + tolerance) or rms > icc[label][1] * (1 + tolerance)]


def icc_excess(figures, icc):
    """The worst ratio of `figures` to ICC's over the references and both metrics, less 1."""
    return max(max(mx / icc[k][0], rms / icc[k][1]) for k, (mx, rms) in figures.items()) - 1.0


def tune_all(plant_params=None, controller_params=None, max_evaluations=MAX_EVALUATIONS,
             against_icc=False):
    """{mode: {gain: value, ..., "tuning": {"rms_um": ..., "cost_um": ...}}} for every feedback
    controller; the figures sit in a nested table, so a gains file applies as a parameter_file
    (the master skips nested tables). against_icc (an identified model): the constraint against
    ICC (the module doc); its figure in the nested table, "icc_ratio" (the worst ratio to ICC's
    figures), and "worse_than_icc" (the references) where the search could not meet it."""
    out = {}
    icc = reference_figures("icc", {}, plant_params, controller_params) if against_icc else None
    for mode in TUNED:
        gains, cost = tune(mode, plant_params, controller_params, max_evaluations, icc)
        figures = {"rms_um": tracking_rms(mode, gains, plant_params, controller_params),
                   "cost_um": cost}
        if icc is not None:
            mine = reference_figures(mode, gains, plant_params, controller_params)
            figures["icc_ratio"] = 1.0 + icc_excess(mine, icc)
            worse = worse_than(mine, icc)
            if worse:
                figures["worse_than_icc"] = ", ".join(worse)
        out[mode] = {**gains, "tuning": figures}
    return out


def gains_only(tuned):
    """{mode: {gain: value}} of tune_all's result (or a gains file), the tuning figures dropped."""
    return {mode: {k: float(v) for k, v in values.items() if k in TUNED[mode]}
            for mode, values in tuned.items()}


def write_gains(gains, path=GAINS_FILE, note=""):
    """tune_all's {mode: {gain: value, "tuning": {...}}} as the frozen gains file (TOML: [mode]
    and [mode.tuning]), atomically; returns the path."""
    header = ("Frozen controller gains from pmp.tuning (see its docstring for the procedure).\n"
              "Regenerate with `pmp tune`; never edit by hand." + (f" {note}" if note else ""))
    return write_text_atomic(path, dumps_toml(gains, header=header))


def read_gains(path=GAINS_FILE):
    """{mode: {gain: value}} of a gains file, without the tuning figures (files.read_fmu_tables,
    the one reader of a parameter file's tables: its one-line errors name the file)."""
    if not Path(path).exists():
        raise FileNotFoundError(f"{path}: no frozen gains; run `pmp tune` to make them")
    tables = read_fmu_tables(path)
    for mode, values in tables.items():
        if mode not in TUNED:
            raise ValueError(f"{path}: [{mode}]: unknown controller; accepted: {', '.join(TUNED)}")
        for k in TUNED[mode]:
            v = values.get(k)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
                raise ValueError(f"{path}: [{mode}] {k} = {v!r}: a finite number is expected")
    return gains_only(tables)
