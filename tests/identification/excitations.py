"""The experiments' identification excitations (pmp/experiments.py) and other sines, sampled at
t = k*DT as a recording scenario feeds them to the rig: helpers for the identification tests."""
import numpy as np

from cosim.references import Chirp, Sine, Triangle
from fmus.pmp_model.linear import DT
from pmp.experiments import (IDENT_SINE, IDENT_SINE_DURATION, IDENT_SWEEP, IDENT_SWEEP_DURATION,
                             IDENT_WIDE, IDENT_WIDE_DURATION)


def _sampled(ref, duration):
    n = int(round(duration / DT))
    return np.arange(n) * DT, ref.sample(n, DT)


def ident_sine(duration=IDENT_SINE_DURATION):
    """(t, u) of the 1 Hz identification sine 18 sin(2 pi t + 1.5 pi) + 18 V."""
    return _sampled(IDENT_SINE, duration)


def ident_sweep(duration=IDENT_SWEEP_DURATION):
    """(t, u) of the 1..100 Hz swept sine; a shorter duration is the first part of the 5 s one."""
    return _sampled(IDENT_SWEEP, duration)


def ident_wide(duration=IDENT_WIDE_DURATION):
    """(t, u) of the wide chirp of a stage of your own: 1 Hz -> 3 kHz, 18 -> 2 V about 18 V."""
    return _sampled(IDENT_WIDE, duration)


def sine(frequency, duration, amplitude=18.0, offset=18.0):
    """(t, u) of A sin(2 pi f t - pi/2) + offset, from its minimum."""
    return _sampled(Sine(amplitude=amplitude, frequency=frequency, offset=offset), duration)


def sweep(f0, f1, duration, amplitude=18.0, offset=18.0):
    """(t, u) of a linear sweep f0..f1 Hz over `duration`."""
    return _sampled(Chirp(amplitude=amplitude, frequency=f0, frequency_end=f1, offset=offset,
                          duration=duration), duration)


# The unseen runs a model is judged on (issue 8's and 16's acceptance): sines and triangles of
# 0..36 V from rest, {frequency [Hz]: duration [s]} (one period skipped, then >= 1 s / 5).
VALIDATION = {1: 2.0, 10: 0.3, 50: 0.1, 100: 0.05}
WAVES = {"sine": Sine, "triangle": Triangle}


def validation_inputs(amplitude=18.0):
    """{(wave, f): (t, u)} of the unseen sines and triangles, 0..2*amplitude V from 0 V."""
    return {(wave, f): _sampled(cls(amplitude=amplitude, frequency=f), seconds)
            for wave, cls in WAVES.items() for f, seconds in VALIDATION.items()}
