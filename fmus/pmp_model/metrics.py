"""The error figures of the paper's Tables 1-3 (docs/model.md, "Equations")."""
import numpy as np


def max_error_percent(e, r):
    """MAX error rate (%) = 100 * max|e| / (max r - min r)."""
    e = np.asarray(e, dtype=float)
    r = np.asarray(r, dtype=float)
    span = float(np.max(r) - np.min(r))
    if span <= 0.0:
        raise ValueError("MAX error rate: the reference has no span (max r == min r)")
    return 100.0 * float(np.max(np.abs(e))) / span


def rms_error(e):
    """RMS error = sqrt(mean(e^2)), in the unit of e (µm)."""
    e = np.asarray(e, dtype=float)
    return float(np.sqrt(np.mean(e * e)))


def error_figures(e, r, skip=0):
    """(MAX %, RMS) after leaving out the first `skip` samples (the first period: transient)."""
    e = np.asarray(e, dtype=float)[skip:]
    r = np.asarray(r, dtype=float)[skip:]
    if len(e) == 0:
        raise ValueError(f"error figures: nothing left after skipping {skip} samples")
    return max_error_percent(e, r), rms_error(e)
