"""PmpController.fmu: hysteresis compensation and feedback for the PMP platform (FMI 2.0 CS).

Inputs r, y [um] at the start of the step and r_next [um] (the reference one sample ahead, for
the rate-dependent inverse's preview); outputs u [V], ym [um], kc [1], e [um], computed in
doStep(t, h) from the inputs at t and held over the step (direct feedthrough: a sampled-data
controller). The Integer parameter `mode` picks the structure:

    0 ICC, 1 IBW+PID, 2 IPI+PID, 3 IBW+MRAC (the paper's), 4 RDI+PID, 5 RDI+MRAC

The Prandtl-Ishlinskii operators are indexed scalar parameters pi_r[1..10] (thresholds, V) and
pi_w[1..10] (weights), so that any FMI tool can set them without files.
"""
import inspect

from pythonfmu import Fmi2Slave

import pmp_fmi_glue as glue
from pmp_fmi_glue import Var
from pmp_model import MODES, PI_DEFAULT_THRESHOLDS, PI_DEFAULT_WEIGHTS, Controller

N_PI = len(PI_DEFAULT_THRESHOLDS)
_modes = ", ".join(f"{v} {k}" for k, v in MODES.items())
# The parameters, their order and their start values are Controller.from_parameters' signature
# (the one place the defaults are written; sklearn's _get_param_names reads __init__ alike);
# this table adds what a signature cannot say: FMI type, unit and description.
META = {
    "mode": ("integer", None, f"controller structure: {_modes}"),
    "d": ("real", "V/um", "inverse Bouc-Wen d' (eq. 12)"),
    "alpha": ("real", "V/um", "inverse Bouc-Wen alpha' (eq. 12)"),
    "d2": ("real", "V/um2", "inverse's asymmetry term: u = d' r + d2 r^2 - H' (0: symmetric)"),
    "beta": ("real", "1/um", "inverse Bouc-Wen beta' (eq. 12); must exceed |gamma'|"),
    "gamma": ("real", "1/um", "inverse Bouc-Wen gamma' (eq. 12)"),
    "fn": ("real", "Hz", "natural frequency of the identified linear block (reference model, inverse)"),
    "zeta": ("real", "1", "damping ratio of the identified linear block"),
    "kp": ("real", "1", "PID proportional gain"),
    "ki": ("real", "1/s", "PID integral gain"),
    "kd": ("real", "s", "PID derivative gain"),
    "tf": ("real", "s", "PID derivative filter time constant"),
    "pid_limit": ("real", "um", "limit of the PID correction (anti-windup)"),
    "mu": ("real", "1/(um2.s)", "MRAC adaptation rate mu (eq. 20)"),
    "km": ("real", "1", "reference model gain km (eq. 14)"),
    "kc0": ("real", "1", "initial adaptive gain kc[0]"),
    "kc_min": ("real", "1", "lower bound of kc"),
    "kc_max": ("real", "1", "upper bound of kc"),
    "u_min": ("real", "V", "lower limit of the drive voltage"),
    "u_max": ("real", "V", "upper limit of the drive voltage"),
    # the inverse creep feed-forward: the identified creep modes under PmpPlant's names
    "creep_gain": ("real", "1", "identified creep mode 1: gain of w (0: no creep compensation)"),
    "creep_tau": ("real", "s", "identified creep mode 1: time constant"),
    "creep_gain2": ("real", "1", "identified creep mode 2: gain (needs creep_gain)"),
    "creep_tau2": ("real", "s", "identified creep mode 2: time constant"),
    "creep_gain3": ("real", "1", "identified creep mode 3: gain (needs creep_gain2)"),
    "creep_tau3": ("real", "s", "identified creep mode 3: time constant"),
}
# not FMI variables: the sample time is the FMU's step; the PI arrays are indexed scalars below
NOT_SCALAR = ("dt", "pi_r", "pi_w")
DEFAULTS = {name: p.default for name, p in inspect.signature(Controller.from_parameters).parameters.items()
            if name not in NOT_SCALAR and p.default is not inspect.Parameter.empty}
DEFAULTS["mode"] = MODES[DEFAULTS["mode"]]  # the signature names it; the FMI variable is its number
SCALARS = list(DEFAULTS)


def _scalar(name):
    kind, unit, description = META[name]
    return Var(name, "parameter", kind, DEFAULTS[name], unit, description)


SPECS = [
    Var("r", "input", "real", 0.0, "um", "desired displacement r[k]"),
    Var("y", "input", "real", 0.0, "um", "measured displacement y[k]"),
    Var("r_next", "input", "real", 0.0, "um", "desired displacement one sample ahead r[k+1] (preview)"),
    Var("u", "output", "real", 0.0, "V", "drive voltage u[k]"),
    Var("ym", "output", "real", 0.0, "um", "reference model output ym[k] = km*Gm{r} (eq. 14)"),
    Var("kc", "output", "real", DEFAULTS["kc0"], "1", "adaptive controller gain kc[k] (eq. 20)"),
    Var("e", "output", "real", 0.0, "um", "error the controller acts on: ym - y under MRAC, r - y otherwise"),
] + [_scalar(name) for name in SCALARS] \
  + [Var(f"pi_r[{i + 1}]", "parameter", "real", PI_DEFAULT_THRESHOLDS[i], "V",
         f"Prandtl-Ishlinskii play threshold {i + 1} (pi_r[1] = 0)") for i in range(N_PI)] \
  + [Var(f"pi_w[{i + 1}]", "parameter", "real", PI_DEFAULT_WEIGHTS[i], "um/V",
         f"Prandtl-Ishlinskii weight {i + 1}") for i in range(N_PI)]
DEPENDENCIES = {"u": ["r", "y", "r_next"], "ym": ["r"], "kc": ["r", "y"], "e": ["r", "y"]}


@glue.pmp_slave
class PmpController(Fmi2Slave):
    description = "Hysteresis inverse compensation (IBW / IPI / rate-dependent) with PID or MRAC feedback"
    SPECS = SPECS

    def make_model(self):
        p = {n: getattr(self, n) for n in SCALARS}
        p["pi_r"] = [getattr(self, f"pi_r_{i + 1}") for i in range(N_PI)]
        p["pi_w"] = [getattr(self, f"pi_w_{i + 1}") for i in range(N_PI)]
        return Controller.from_parameters(**p)

    def publish(self):
        m = self.model
        self.u, self.e, self.ym, self.kc = m.u, m.e, m.ym, m.kc

    def do_step(self, current_time, step_size):
        m = self.model
        if step_size != m.pid.dt:
            # a sampled-data controller at 10 kHz: each communication step is one sample
            n = glue.substeps(self, step_size, m.pid.dt)
            if n is None:
                return False
            if n != 1:
                self.log(f"PmpController '{self.instance_name}': communication step {step_size!r} s "
                         f"is {n} samples; this controller takes exactly one sample ({m.pid.dt!r} s) "
                         "per step: step it at its sample time", glue.Fmi2Status.error)
                return False
        self.u = m.step(self.r, self.y, self.r_next)
        self.e, self.ym, self.kc = m.e, m.ym, m.kc
        return True
