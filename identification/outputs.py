"""The static and RBW model outputs over a record, and the zero-phase smoothing of a measured y:
the identification's helpers that need no fit (fit.py re-exports them)."""
import numpy as np
from scipy import signal

from fmus.pmp_model.bouc_wen import BoucWen, InverseBoucWen
from fmus.pmp_model.linear import DT


def smooth(y, cutoff_hz, dt=DT):
    """Zero-phase 2nd-order Butterworth low-pass (scipy.signal.filtfilt): no lag is added."""
    if not cutoff_hz:
        return np.asarray(y, float)
    b, a = signal.butter(2, cutoff_hz, fs=1.0 / dt)
    return signal.filtfilt(b, a, np.asarray(y, float), padtype="odd")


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
