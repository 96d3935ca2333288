"""PmpPlant.fmu: the virtual PMP platform, an RBW model with rig effects (FMI 2.0 co-simulation).

Input u [V] (held over the step); outputs y [um] (the measured displacement, no direct
feedthrough: after doStep(t, h) it is y(t+h)) and w [um] (the static Bouc-Wen output for the
held u: direct feedthrough). Every model parameter is an FMI parameter with DESIGN.md's default.
"""
from pythonfmu import Fmi2Slave

import pmp_fmi_glue as glue
from pmp_fmi_glue import Var
from pmp_model import BW_DEFAULTS, FN_DEFAULT, ZETA_DEFAULT, PlatformExtras, RBWPlant

_X = PlatformExtras()
SPECS = [
    Var("u", "input", "real", 0.0, "V", "piezo drive voltage after the 15x amplifier"),
    Var("y", "output", "real", 0.0, "um", "measured displacement (sensor noise, ADC, limits)"),
    Var("w", "output", "real", 0.0, "um", "output of the static Bouc-Wen block, w = d*u + H"),
    Var("d", "parameter", "real", BW_DEFAULTS["d"], "um/V", "Bouc-Wen actuator factor d (eq. 2)"),
    Var("alpha", "parameter", "real", BW_DEFAULTS["alpha"], "um/V", "Bouc-Wen alpha (eq. 2)"),
    Var("beta", "parameter", "real", BW_DEFAULTS["beta"], "1/V", "Bouc-Wen beta (eq. 2); must exceed |gamma|"),
    Var("gamma", "parameter", "real", BW_DEFAULTS["gamma"], "1/V", "Bouc-Wen gamma (eq. 2)"),
    Var("fn", "parameter", "real", FN_DEFAULT, "Hz", "natural frequency of the linear block G(s) (eq. 11)"),
    Var("zeta", "parameter", "real", ZETA_DEFAULT, "1", "damping ratio of the linear block G(s)"),
    Var("u_min", "parameter", "real", _X.u_min, "V", "lower limit of the drive voltage"),
    Var("u_max", "parameter", "real", _X.u_max, "V", "upper limit of the drive voltage"),
    Var("noise_std", "parameter", "real", _X.noise_std, "um", "standard deviation of the sensor noise (0: off)"),
    Var("noise_seed", "parameter", "integer", _X.noise_seed, None, "seed of the sensor noise"),
    Var("adc_lsb", "parameter", "real", _X.adc_lsb, "um", "ADC quantisation step (0: off)"),
    Var("y_min", "parameter", "real", -1e30, "um", "lower travel limit of the measured displacement"),
    Var("y_max", "parameter", "real", 1e30, "um", "upper travel limit of the measured displacement"),
    Var("gain_drift", "parameter", "real", _X.gain_drift, "1", "relative drift of d reached at gain_drift_time (0.1 = +10 %)"),
    Var("gain_drift_time", "parameter", "real", _X.gain_drift_time, "s", "duration of the linear gain drift ramp"),
    Var("disturbance", "parameter", "real", _X.disturbance, "um", "additive displacement step"),
    Var("disturbance_time", "parameter", "real", _X.disturbance_time, "s", "time of the displacement step"),
    Var("creep_gain", "parameter", "real", _X.creep_gain, "1", "creep reaches creep_gain*w (0: off)"),
    Var("creep_tau", "parameter", "real", _X.creep_tau, "s", "time constant of the creep"),
]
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
