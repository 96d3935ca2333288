"""PmpPlant.fmu: the virtual PMP platform, an RBW model with rig effects (FMI 2.0 co-simulation).

Input u [V] (held over the step); outputs y [um] (the measured displacement, no direct
feedthrough: after doStep(t, h) it is y(t+h)) and w [um] (the static Bouc-Wen output for the
held u: direct feedthrough). Every model parameter is an FMI parameter with the model core's
default (docs/model.md): RBWPlant.from_parameters' signature and PlatformExtras' fields.
"""
import dataclasses
import inspect

from pythonfmu import Fmi2Slave

import pmp_fmi_glue as glue
from pmp_fmi_glue import Var
from pmp_model import PlatformExtras, RBWPlant

# The parameters and their start values come from the core (the one place the defaults are
# written): RBWPlant.from_parameters' named parameters, then PlatformExtras' fields (its **extras).
# This table adds what neither can say: unit and description.
META = {
    "d": ("um/V", "Bouc-Wen actuator factor d (eq. 2)"),
    "alpha": ("um/V", "Bouc-Wen alpha (eq. 2)"),
    "beta": ("1/V", "Bouc-Wen beta (eq. 2); must exceed |gamma|"),
    "gamma": ("1/V", "Bouc-Wen gamma (eq. 2)"),
    "d2": ("um/V2", "asymmetry: w = d*u + d2*u^2 + H (0: the paper's symmetric block)"),
    "fn": ("Hz", "natural frequency of the linear block G(s) (eq. 11)"),
    "zeta": ("1", "damping ratio of the linear block G(s)"),
    "fp1": ("Hz", "corner of a real pole of the linear block, e.g. the amplifier's (0: none)"),
    "fp2": ("Hz", "corner of a second real pole, e.g. the sensor's (0: none)"),
    "delay": (None, "input delay of the linear block in whole samples (0..3)"),
    "u_min": ("V", "lower limit of the drive voltage"),
    "u_max": ("V", "upper limit of the drive voltage"),
    "noise_std": ("um", "standard deviation of the sensor noise (0: off)"),
    "noise_seed": (None, "seed of the sensor noise"),
    "adc_lsb": ("um", "ADC quantisation step (0: off)"),
    "y_min": ("um", "lower travel limit of the measured displacement"),
    "y_max": ("um", "upper travel limit of the measured displacement"),
    "gain_drift": ("1", "relative drift of d reached at gain_drift_time (0.1 = +10 %)"),
    "gain_drift_time": ("s", "duration of the linear gain drift ramp"),
    "disturbance": ("um", "additive displacement step"),
    "disturbance_time": ("s", "time of the displacement step"),
    "creep_gain": ("1", "creep reaches creep_gain*w (0: off)"),
    "creep_tau": ("s", "time constant of the creep"),
    "creep_gain2": ("1", "second creep mode's gain (0: off; needs creep_gain)"),
    "creep_tau2": ("s", "second creep mode's time constant"),
    "creep_gain3": ("1", "third creep mode's gain (0: off; needs creep_gain2)"),
    "creep_tau3": ("s", "third creep mode's time constant"),
}
# an FMI start value is a finite number: +-1e30 stands for the core's unlimited travel (+-inf)
FINITE = {"y_min": -1e30, "y_max": 1e30}
DEFAULTS = {name: p.default for name, p in inspect.signature(RBWPlant.from_parameters).parameters.items()
            if name != "dt" and p.default is not inspect.Parameter.empty}
DEFAULTS.update({f.name: FINITE.get(f.name, f.default) for f in dataclasses.fields(PlatformExtras)})


def _parameter(name):
    unit, description = META[name]
    kind = "integer" if isinstance(DEFAULTS[name], int) else "real"
    return Var(name, "parameter", kind, DEFAULTS[name], unit, description)


SPECS = [
    Var("u", "input", "real", 0.0, "V", "piezo drive voltage after the 15x amplifier"),
    Var("y", "output", "real", 0.0, "um", "measured displacement (sensor noise, ADC, limits)"),
    Var("w", "output", "real", 0.0, "um", "output of the static Bouc-Wen block, w = d*u + H"),
] + [_parameter(name) for name in DEFAULTS]
# outputs and the inputs they depend on within one step (ModelStructure/Outputs)
DEPENDENCIES = {"y": [], "w": ["u"]}
PARAMETER_NAMES = [s.name for s in SPECS if s.causality == "parameter"]


@glue.pmp_slave
class PmpPlant(Fmi2Slave):
    description = "Piezoelectric micro-positioning platform: rate-dependent Bouc-Wen (RBW) model with rig effects"
    SPECS = SPECS

    def make_model(self):
        p = {n: getattr(self, n) for n in PARAMETER_NAMES}
        return RBWPlant.from_parameters(**p)

    def publish(self):
        """Outputs at the start time: y[0] of the plant at rest (w follows the first step)."""
        self.y = self.model.output()

    def do_step(self, current_time, step_size):
        m = self.model
        if step_size != m.dt:
            n = glue.substeps(self, step_size, m.dt)
            if n is None:
                return False
            for _ in range(n - 1):
                m.step(self.u)
        self.w = m.step(self.u)
        self.y = m.output()
        return True
