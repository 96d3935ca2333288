"""Recordings for identification: the core's loader and validator, plus what only the fit needs.

Loading and the checks live in the model core (`fmus/pmp_model/recording.py`) because the DAQ
FMU ships them; this module adds a stricter minimum length, arrays given in place of a file, and
telling a 1 Hz identification sine from a swept sine. The excitation signals themselves are the
master's reference generators (`cosim.references.Sine`, `Chirp`); which ones the experiments use
is `pmp/experiments.py`'s (docs/identification.md).
"""
import os

import numpy as np

from fmus.pmp_model.recording import (DEFAULT_COLUMNS, DT, Recording, load_recording as _load,
                                      read_csv, read_mat, validate, write_csv)

__all__ = ["DEFAULT_COLUMNS", "DT", "Recording", "load_recording", "read_csv", "read_mat",
           "validate", "write_csv", "as_recording", "first_period_samples", "dominant_frequency",
           "classify"]

MIN_SAMPLES = 1000  # 0.1 s: less cannot hold a period of the slowest excitation worth fitting


def load_recording(path, columns=None, dt=DT, dt_rtol=1e-3, min_samples=MIN_SAMPLES,
                   check_input=True):
    """Load a recording (CSV or .mat) for identification; see fmus.pmp_model.recording."""
    return _load(path, columns=columns, dt=dt, dt_rtol=dt_rtol, min_samples=min_samples,
                 check_input=check_input)


def as_recording(data, name):
    """A Recording from a Recording, a file path, or (u, y) / (t, u, y) arrays (t = k*DT if absent)."""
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


# ---- inspection ----------------------------------------------------------------------------
def _crossings(u):
    """Sample indices where u crosses its mid-range (either direction)."""
    s = np.signbit(u - 0.5 * (u.max() + u.min()))
    return np.flatnonzero(s[1:] != s[:-1]) + 1


def first_period_samples(u):
    """Samples in the first period of a periodic or swept input (the metrics skip them).

    One period is the distance between the first and the third mid-range crossing (for the
    identification sine 0.25 s to 1.25 s: 1 s). 0 if the input crosses fewer than three times.
    """
    c = _crossings(np.asarray(u, float))
    if len(c) < 3:
        return 0
    return int(min(c[2] - c[0], len(u) - 1))


def dominant_frequency(u, dt=DT):
    """Frequency [Hz] of the largest non-DC FFT bin (interpolated), for labelling validations."""
    u = np.asarray(u, float) - np.mean(u)
    n = len(u)
    spec = np.abs(np.fft.rfft(u * np.hanning(n)))
    k = int(np.argmax(spec[1:])) + 1
    if 1 <= k < len(spec) - 1:  # parabolic interpolation of the peak
        a, b, c = np.log(spec[k - 1:k + 2] + 1e-300)
        k = k + 0.5 * (a - c) / (a - 2 * b + c) if (a - 2 * b + c) != 0 else k
    return float(k / (n * dt))


def classify(rec):
    """'sine' for a constant-frequency recording, 'sweep' for one whose frequency rises.

    Compares the mid-range crossing rate of the first and last thirds of the input.
    """
    c = _crossings(rec.u)
    n = len(rec.u)
    first = np.count_nonzero(c < n / 3)
    last = np.count_nonzero(c >= 2 * n / 3)
    if len(c) >= 4 and last > 2 * max(first, 1):
        return "sweep"
    return "sine"
