"""Checks that stop or flag an identification that would mislead (docs/identification.md, "Guards").

Each problem is one line naming the recording or the parameter and what is accepted.
"""
import numpy as np

from .data import as_recording, classify
from .fitness import PARAMETER_NAMES


def checked_records(sine, sweep):
    """The two recordings as Recordings, each with y and of the kind it is given as."""
    sine = as_recording(sine, "sine")
    sweep = as_recording(sweep, "sweep")
    for rec, want in ((sine, "sine"), (sweep, "sweep")):
        if rec.y is None:
            raise ValueError(f"{rec.source}: the {want} recording has no measured output y")
        got = classify(rec)
        if got != want:
            raise ValueError(f"{rec.source}: given as the {want} recording but its input looks "
                             f"like a {got} (mid-range crossing rate)")
    return sine, sweep


def check_stable(linear, r, res):
    """A BW fit far off (too few generations) can leave the RLS an unstable G, whose overflow
    would then score every BW of the next round +inf: say which fit failed."""
    pole = float(np.max(np.abs(np.roots(linear.a)))) if len(linear.a) > 1 else 0.0
    if not pole < 1.0:
        raise ValueError(
            f"linear block fit (RLS, round {r + 1}): the estimate is unstable (pole "
            f"|z| = {pole:.3g} >= 1), the Bouc-Wen fit before it (fitness "
            f"{float(res.fun):.3g} um) being too far off; raise --popsize/--maxiter "
            "(popsize, maxiter)")


def bound_warnings(what, x, bounds, names=PARAMETER_NAMES, rtol=1e-6):
    """One line per parameter of x on (within rtol of the span of) a bound of its search."""
    out = []
    for name, v, (lo, hi) in zip(names, x, bounds):
        tol = rtol * (hi - lo)
        for side, b in (("lower", lo), ("upper", hi)):
            if abs(float(v) - b) <= tol:
                out.append(f"{what}: {name} = {float(v):.6g} ended on its {side} search bound "
                           f"{b:g}: the bound, not the data, set it (widen the bounds or check "
                           "the data)")
    return out
