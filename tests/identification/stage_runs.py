"""The runs that judge an identification on the stage family (tests/identification/stages.py).

The fit sees the excitations `pmp pipeline --plant` records on a stage of your own
(pmp/experiments.py STAGE_EXCITATIONS: the 3 s 1 Hz sine, the 5 s 1..100 Hz sweep and the 2 s
wide chirp to 3 kHz), measured on the stage; the model is then judged on unseen 1, 10, 50,
100 Hz sines and triangles (excitations.validation_inputs) by RMS(prediction - measured) over the
noise RMS (measured - true), the first period skipped as Table 1 does (<= 2: at the noise floor).
Simulations are cached per process: the benchmark and the tests draw each only once.
"""
import math
from functools import lru_cache

import numpy as np

from fmus.pmp_model.recording import Recording

from .excitations import ident_sine, ident_sweep, ident_wide, validation_inputs
from .stage_sim import DT
from .stages import OUTSIDE, draw

IDENT_SEEDS = {"sine": 100, "sweep": 101, "wide": 102}  # noise seeds of the identification runs
VALIDATION_SEED = {"sine": 1000, "triangle": 1500}  # + f: the validation runs' noise seeds


def _frozen(a):
    a = np.asarray(a, dtype=float)
    a.flags.writeable = False
    return a


@lru_cache(maxsize=None)
def identification_pair(index):
    """(sine, sweep): the stage's Recordings of the two standard excitations."""
    stage = draw(index)
    recs = []
    for name, (t, u) in (("sine", ident_sine()), ("sweep", ident_sweep())):
        y = stage.measure(stage.simulate(u), IDENT_SEEDS[name])
        recs.append(Recording(t, u, y, source=f"stage {index} {name}"))
    return tuple(recs)


@lru_cache(maxsize=None)
def identification_wide(index):
    """The stage's Recording of the wide chirp (the third excitation of a stage of your own)."""
    stage = draw(index)
    t, u = ident_wide()
    return Recording(t, u, stage.measure(stage.simulate(u), IDENT_SEEDS["wide"]),
                     source=f"stage {index} wide chirp")


def identification_records(index, wide=True):
    """(sine, sweep, wide) as `pmp pipeline --plant` records them; (sine, sweep) without wide."""
    return identification_pair(index) + ((identification_wide(index),) if wide else ())


@lru_cache(maxsize=None)
def validation_runs(index):
    """{(wave, f): (u, y_true, y_measured)} of the unseen runs on stage `index`."""
    stage = draw(index)
    runs = {}
    for (wave, f), (_, u) in validation_inputs().items():
        truth = stage.simulate(u)
        runs[(wave, f)] = (_frozen(u), _frozen(truth),
                           _frozen(stage.measure(truth, VALIDATION_SEED[wave] + f)))
    return runs


def model_output(model, u):
    """The identified model's y for the drive u: RBWIdentification.predict's y (its last
    output when it returns several, as today's (w, y))."""
    out = model.predict(np.asarray(u))
    return np.asarray(out[-1] if isinstance(out, tuple) else out, dtype=float)


def prediction_ratios(index, predict):
    """{(wave, f): RMS(predict(u) - measured) / RMS(measured - true)}, first period skipped;
    predict: u -> y (e.g. lambda u: model_output(model, u))."""
    out = {}
    for (wave, f), (u, truth, measured) in validation_runs(index).items():
        skip = int(round(1.0 / f / DT))
        noise = np.sqrt(np.mean((measured - truth)[skip:] ** 2))
        e = (np.asarray(predict(u), dtype=float) - measured)[skip:]
        out[(wave, f)] = float(np.sqrt(np.mean(e * e)) / noise)
    return out


def extended_model_parameters(stage):
    """The stage in the extended plant's flat parameters (RBWPlant.from_parameters' names,
    docs/model.md) for a stage inside the class; ValueError naming the effects for the others.

    The sensor pole is fp1, the whole-sample delay `delay`, the Kelvin-Voigt modes creep_gain*
    with creep_tau* = dt / (1 - exp(-dt / tau)): the model's Euler step of a mode,
    c += dt/tau' (g w - c), is the exact step of the continuous one with that tau'."""
    if not stage.inside:
        raise ValueError(f"stage {stage.index}: effects outside the extended class: "
                         + ", ".join(e for e in stage.effects if e in OUTSIDE))
    p = dict(d=stage.d, alpha=stage.alpha, beta=stage.beta, gamma=stage.gamma, d2=stage.d2,
             fn=stage.fn, zeta=stage.zeta, fp1=stage.f_sensor, delay=int(stage.delay))
    for i, (g, tau) in enumerate(zip(stage.creep_gains, stage.creep_taus)):
        suffix = str(i + 1) if i else ""
        p["creep_gain" + suffix] = g
        p["creep_tau" + suffix] = DT / -math.expm1(-DT / tau)
    return p
