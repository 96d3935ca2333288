"""Recordings for identification: the core's loader and validator, plus the paper's excitations.

Loading and the checks live in the model core (`fmus/pmp_model/recording.py`) because the DAQ
FMU ships them; this module adds what only identification needs: the standard excitation
signals, a stricter minimum length, and telling a 1 Hz identification sine from a swept sine.
"""
import numpy as np

from fmus.pmp_model.recording import (DEFAULT_COLUMNS, DT, Recording, load_recording as _load,
                                      read_csv, read_mat, validate, write_csv)

__all__ = ["DEFAULT_COLUMNS", "DT", "Recording", "load_recording", "read_csv", "read_mat",
           "validate", "write_csv", "identification_sine", "swept_sine", "sine",
           "first_period_samples", "dominant_frequency", "classify"]

MIN_SAMPLES = 1000  # 0.1 s: less cannot hold a period of the slowest excitation worth fitting


def load_recording(path, columns=None, dt=DT, dt_rtol=1e-3, min_samples=MIN_SAMPLES,
                   check_input=True):
    """Load a recording (CSV or .mat) for identification; see fmus.pmp_model.recording."""
    return _load(path, columns=columns, dt=dt, dt_rtol=dt_rtol, min_samples=min_samples,
                 check_input=check_input)


# ---- excitations (section 2.2 and 2.3) --------------------------------------------------------
# The master's reference generators (cosim/references.py) are the one definition of these signals:
# the same formulas, sampled at t = k*dt, so a scenario that drives the virtual platform with
# `kind = "sine"` or `"chirp"` feeds it exactly the input these functions return. (The phase
# -pi/2 is the 1.5*pi of the paper's u, modulo 2*pi.) Imported when called: identification.data
# should not load the master.
def sine(frequency, duration, amplitude=18.0, offset=18.0, dt=DT):
    """u = A*sin(2*pi*f*t - pi/2) + offset: starts at its minimum (0 V for the defaults)."""
    from cosim.references import Sine
    n = int(round(duration / dt))
    return (np.arange(n) * dt,
            Sine(amplitude=amplitude, frequency=frequency, offset=offset).sample(n, dt))


def identification_sine(duration=3.0, dt=DT):
    """The paper's BW identification input u = 18 sin(2 pi t + 1.5 pi) + 18 V."""
    return sine(1.0, duration, dt=dt)


def swept_sine(f0=1.0, f1=100.0, duration=5.0, amplitude=18.0, offset=18.0, dt=DT):
    """Linear sweep f0..f1 Hz over `duration` for the RLS of the linear block (section 2.3)."""
    from cosim.references import Chirp
    n = int(round(duration / dt))
    ref = Chirp(amplitude=amplitude, frequency=f0, frequency_end=f1, offset=offset,
                duration=duration)
    return np.arange(n) * dt, ref.sample(n, dt)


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
