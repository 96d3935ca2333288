"""Checks that stop or flag an identification that would mislead (docs/identification.md, "Guards").

Each problem is one line naming the recording or the parameter and what is accepted.
"""
import numpy as np

from .data import as_recording, classify
from .fitness import PARAMETER_NAMES

# Smallest input span identification accepts [V]. The Bouc-Wen loop turns over a few volts after
# each reversal (1/beta, about 1 V on the default platform) and its parameters show only in
# that turn: an input that moves less (say 1 mV around 5 V) holds the hysteresis on one branch,
# where d, alpha, beta and gamma trade off freely, and a "fit" would be noise. The standard
# excitations span 0..36 V.
MIN_INPUT_SPAN_V = 1.0


def check_excitation(rec, want):
    """ValueError unless the recording's input spans at least MIN_INPUT_SPAN_V."""
    lo, hi = float(rec.u.min()), float(rec.u.max())
    if hi - lo < MIN_INPUT_SPAN_V:
        raise ValueError(
            f"{rec.source}: the {want} recording's input u spans only {hi - lo:.3g} V "
            f"({lo:.6g}..{hi:.6g} V): too small an excitation to identify from (the hysteresis "
            f"shows only over volts; at least {MIN_INPUT_SPAN_V:g} V is needed, the standard "
            "excitations span 0..36 V)")


def checked_records(sine, sweep, wide=None):
    """The recordings as Recordings (wide: None, or the wide chirp's), each with y, excited
    enough, and of the kind it is given as."""
    recs = [as_recording(sine, "sine"), as_recording(sweep, "sweep")]
    if wide is not None:
        recs.append(as_recording(wide, "wide chirp"))
    for rec, want in zip(recs, ("sine", "sweep", "wide")):
        if rec.y is None:
            raise ValueError(f"{rec.source}: the {want} recording has no measured output y")
        check_excitation(rec, want)
        got = classify(rec)
        if got != want and not (want == "sweep" and got == "wide"):  # a sweep beyond 500 Hz
            raise ValueError(f"{rec.source}: given as the {want} recording but its input looks "
                             f"like a {got} (mid-range crossing rate)")
    return tuple(recs)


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


ON_BOUND = ": the bound, not the data, set it (widen the bounds or check the data)"


def bound_warnings(what, x, bounds, names=PARAMETER_NAMES, rtol=1e-3, tail=ON_BOUND):
    """One line per parameter of x on a bound of its search: within rtol of the search span
    (CMTPDE redraws a component that leaves the bounds, so it presses against a bound without
    reaching it exactly); tail: what the line says of it after the bound."""
    out = []
    for name, v, (lo, hi) in zip(names, x, bounds):
        tol = rtol * (hi - lo)
        for side, b in (("lower", lo), ("upper", hi)):
            if abs(float(v) - b) <= tol:
                out.append(f"{what}: {name} = {float(v):.6g} ended on its {side} search bound "
                           f"{b:g}{tail}")
    return out


# y over u of a piezo stage in its units, um per V: the paper's platform ~1.1 (d), any such stage
# within two decades of it. A ratio far outside says y (or u) is in other units: the fit would
# still run, to parameters that mean nothing.
GAIN_RANGE_UM_PER_V = (0.01, 100.0)
SCALES = (("metres", 1e6), ("millimetres", 1e3), ("nanometres", 1e-3))


def unit_warnings(rec, want):
    """One line if y's span against u's looks like y in other units than um (metres, mm, nm), or
    y does not move at all: identification goes on (the user may know better), the line says
    why its parameters may be nonsense."""
    u_span = float(np.ptp(rec.u))
    y_span = float(np.ptp(rec.y))
    if not u_span > 0:
        return []
    gain = y_span / u_span
    lo, hi = GAIN_RANGE_UM_PER_V
    if lo <= gain <= hi:
        return []
    guess = next((f"; is y in {name}? (times {k:g} gives um)" for name, k in SCALES
                  if lo <= gain * k <= hi), "")
    return [f"{rec.source}: the {want} recording's y spans {y_span:.3g} over u's {u_span:.3g} V "
            f"({gain:.3g} per V): y is expected in um, and a piezo stage moves "
            f"{lo:g}..{hi:g} um per V{guess}; the parameters fitted from it will not describe "
            "the stage"]
