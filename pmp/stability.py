"""A warning before a run whose feedback gains make the loop unstable on the nominal model
(issue 12.7), as a hook of the master's range warnings (`cosim.ranges.HOOKS`).

The check runs the scenario's own controller (PmpController's parameters, any mode) on the
nominal platform (the scenario's PmpPlant model parameters, without noise, drift, disturbance or
creep) in the model core's fast simulator (`simulate_closed_loop`, the FMUs' step code) for
TEST_SECONDS on a test tone r = 18 - 9 cos(2 pi 23 t) um, and compares the RMS error of its
second half with that of the same inverse without feedback (ICC). A stable loop does no worse than
ICC (the tuned gains: 0.006 um against 0.26 um); an unstable one, limited by the PID's output
limit and the amplifier, cycles at several um (kp = 5 on IBW+PID: 3.0 um).
"""
import inspect
import math

import numpy as np

from engine.models import values as _values
from fmus.pmp_model import BW_DEFAULTS, DT, Controller, RBWPlant, simulate_closed_loop

TEST_SECONDS = 0.1
UNSTABLE_UM = 1.0  # and at least twice ICC's error: a limit cycle, not the inverse's lag
CONTROLLER_MODELS = ("PmpController",)
PLANT_MODELS = ("PmpPlant",)
NOMINAL = (*BW_DEFAULTS, "fn", "zeta")  # the plant's model parameters; the rig effects stay off
_ACCEPTED = set(inspect.signature(Controller.from_parameters).parameters)
FEEDBACK = ("kp", "ki", "kd", "mu")


def _error_rms(controller, plant, r):
    with np.errstate(all="ignore"):  # an unstable trial only scores badly
        e = r - simulate_closed_loop(plant, controller, r)["y"]
    rms = float(np.sqrt(np.mean(e[len(e) // 2:] ** 2)))
    return rms if math.isfinite(rms) else math.inf


def _test_tone():
    n = int(round(TEST_SECONDS / DT))
    return 18.0 - 9.0 * np.cos(2 * np.pi * 23.0 * np.arange(n) * DT)


def unstable(rms, base):
    """A limit cycle: the loop's error above UNSTABLE_UM and twice that of ICC."""
    return rms > UNSTABLE_UM and rms > 2 * base


def loop_figures(controller_params, plant_params):
    """(loop's r - y RMS, ICC's) [um] on the test tone, second half: a controller (the core's
    Controller.from_parameters names, any mode) on a plant (RBWPlant.from_parameters names,
    e.g. an identified model; nothing of it is switched off here). ValueError/TypeError as
    the core's constructors raise them."""
    own = Controller.from_parameters(**controller_params)
    icc = Controller.from_parameters(**{**controller_params, "mode": 0})
    plant = RBWPlant.from_parameters(**plant_params)
    r = _test_tone()
    rms = _error_rms(own, plant, r)
    plant.reset()
    return rms, _error_rms(icc, plant, r)


def loop_warnings(sc):
    """[message] for each PmpController of the scenario whose loop is unstable on the nominal
    model; [] when it is stable, has no feedback, or its parameters are refused (the FMU says
    why at initialisation)."""
    plants = [f for f in sc.fmus if f.model.model_name in PLANT_MODELS]
    nominal = {k: v for k, v in (_values(plants[0]) if plants else {}).items() if k in NOMINAL}
    out = []
    for f in sc.fmus:
        if f.model.model_name not in CONTROLLER_MODELS:
            continue
        try:
            values = _values(f)  # the scenario's, else the start values; pi_r[i] -> pi_r list
            params = {k: v for k, v in values.items() if k in _ACCEPTED}
            if Controller.from_parameters(**params).mode == 0:
                continue
            rms, base = loop_figures(params, nominal)
        except (ValueError, TypeError):
            continue
        if unstable(rms, base):
            known = [k for k in FEEDBACK if k in values]
            shown = [k for k in known if k in f.parameters] or known  # the scenario's first
            gains = ", ".join(f"{k} = {values[k]:g}" for k in shown)
            out.append(f"{sc.source}: {f.name} ({f.model.model_name}) {gains or 'its gains'}: "
                       f"the loop is unstable on the nominal model (r - y RMS {rms:.2f} um on "
                       f"a 23 Hz test tone, {base:.2f} um without feedback)")
    return out


def register(hooks):
    """Add loop_warnings to a hook list (cosim.ranges.HOOKS) once."""
    if loop_warnings not in hooks:
        hooks.append(loop_warnings)
