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
  in the fast engine (engine.fast.closed_loop: the model core's kernels compiled, the same
  samples as the FMUs);
- ICC has no gains. Every controller gets the same budget of cost evaluations.
"""
import math
from pathlib import Path

import numpy as np

from fmus.pmp_model import DT, error_figures
from fmus.pmp_model.files import dumps_toml, read_fmu_tables, write_text_atomic

GAINS_FILE = Path(__file__).resolve().parents[1] / "scenarios" / "gains.toml"
TUNED = {"ibw_pid": ("kp", "ki", "kd"), "ipi_pid": ("kp", "ki", "kd"),
         "rdi_pid": ("kp", "ki", "kd"), "ibw_mrac": ("mu",), "rdi_mrac": ("mu",)}
START = {"kp": 0.1, "ki": 300.0, "kd": 1e-5, "mu": 0.01}
MAX_EVALUATIONS = 120
T_TUNE = 0.7
SKIP = 0.05


def tuning_reference():
    t = np.arange(int(round(T_TUNE / DT)) + 1) * DT
    return (18.0 - 9.0 * np.cos(2 * np.pi * 3 * t) - 5.0 * np.cos(2 * np.pi * 23 * t)
            - 4.0 * np.cos(2 * np.pi * 70 * t))


def tuning_cost(mode, gains, plant_params=None, controller_params=None):
    """The tuning cost: the worse RMS error of the gains and of the gains doubled."""
    doubled = {k: 2.0 * v for k, v in gains.items()}
    return max(tracking_rms(mode, gains, plant_params, controller_params),
               tracking_rms(mode, doubled, plant_params, controller_params))


def tracking_rms(mode, gains, plant_params=None, controller_params=None):
    """RMS tracking error of one controller on the tuning reference."""
    from engine.fast import closed_loop  # why: numba loads only when a tuning runs
    r = tuning_reference()
    plant = {"noise_std": 0.01, "noise_seed": 1, **(plant_params or {})}
    ctrl = {"mode": mode, **(controller_params or {}), **gains}
    with np.errstate(all="ignore"):  # a diverging trial gain set just scores badly
        # the fast engine: simulate_closed_loop compiled, the same samples (tests/engine)
        out = closed_loop(plant, ctrl, r[:-1], r[1:])
        rms = error_figures(r[:-1] - out["y"], r[:-1], skip=int(round(SKIP / DT)))[1]
    return rms if math.isfinite(rms) else 1e9


def tune(mode, plant_params=None, controller_params=None, max_evaluations=MAX_EVALUATIONS):
    """Gains of one feedback controller by the procedure above: ({name: value}, cost)."""
    names = TUNED[mode]
    x0 = np.log10([START[n] for n in names])

    def cost(x):
        return tuning_cost(mode, dict(zip(names, (10.0 ** x).tolist())), plant_params,
                           controller_params)

    from scipy.optimize import minimize  # why: ~0.5 s to import; only a tuning needs it
    res = minimize(cost, x0, method="Nelder-Mead",
                   options={"maxfev": max_evaluations, "xatol": 1e-3, "fatol": 1e-6,
                            "initial_simplex": np.vstack([x0] + [x0 + 0.5 * e for e in np.eye(len(x0))])})
    return {n: float(10.0 ** v) for n, v in zip(names, res.x)}, float(res.fun)


def tune_all(plant_params=None, controller_params=None, max_evaluations=MAX_EVALUATIONS):
    """{mode: {gain: value, ..., "tuning": {"rms_um": ..., "cost_um": ...}}} for every feedback
    controller; the figures sit in a nested table, so a gains file applies as a parameter_file
    (the master skips nested tables)."""
    out = {}
    for mode in TUNED:
        gains, cost = tune(mode, plant_params, controller_params, max_evaluations)
        rms = tracking_rms(mode, gains, plant_params, controller_params)
        out[mode] = {**gains, "tuning": {"rms_um": rms, "cost_um": cost}}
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
