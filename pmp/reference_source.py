"""PmpReference.fmu: a scenario's reference as an FMI 2.0 co-simulation FMU (pythonfmu script).

`pmp export` builds it so an exported loop (container FMU or SSP) needs no input file: the
master's samples r[0..N] of the scenario's `cosim.references` signal are written to
resources/reference.txt (one `repr` float a line, so they round-trip to the bit) and played back.

Outputs (no inputs, so no direct feedthrough: the FMU's state at the end of the step):
after initialisation r = r[0], r_next = r[1]; after fmi2DoStep(t, h) the sample index is
k = round((t + h) / dt), and r = r[k], r_next = r[k+1] (the last sample held past the end).
Rounding t/dt makes the index immune to a host's accumulated time (t += h) and to h = t_next - t
differing from dt in the last bit. With every FMU reading the outputs of the previous step (the
Jacobi order of the container and of SSP hosts), a controller stepped at t[k] thus gets r[k] and
r[k+1], exactly what the master gives its `to` and `ahead` inputs (docs/export.md).

This file is a pythonfmu script: it runs inside the FMU in the host's Python, so it imports only
pythonfmu, the standard library and the FMI glue `pmp_fmi_glue` (fmus/wrappers; shipped in the
FMU's resources with the model core it imports, as in the project's FMUs: pmp/export.py).
"""
import os

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real

from pmp_fmi_glue import hold_script_globals

SAMPLES_FILE = "reference.txt"


class PmpReference(Fmi2Slave):
    author = "pmp-cosim"
    description = "a scenario's reference r[k] (and r[k+1]) played back at the scenario's step"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        # pythonfmu 0.7.0's findClass releases the script module's dict once per instance
        hold_script_globals(self, kwargs)
        self.samples = self._read_samples()
        self.dt = float(self.samples.pop(0))  # first line: the step size of the samples
        self.r = self.samples[0]
        self.r_next = self.samples[min(1, len(self.samples) - 1)]
        self.register_variable(Real("r", causality=Fmi2Causality.output,
                                    variability=Fmi2Variability.continuous,
                                    description="reference r[k] of the present sample"))
        self.register_variable(Real("r_next", causality=Fmi2Causality.output,
                                    variability=Fmi2Variability.continuous,
                                    description="reference one sample ahead, r[k+1]"))

    def _read_samples(self):
        path = os.path.join(self.resources or "", SAMPLES_FILE)
        if not os.path.exists(path):  # pythonfmu instantiates the class to build the FMU
            return [1e-4, 0.0]
        with open(path, encoding="ascii") as f:
            return [float(line) for line in f if line.strip()]

    def do_step(self, current_time, step_size):
        last = len(self.samples) - 1
        k = min(int(round((current_time + step_size) / self.dt)), last)
        self.r = self.samples[k]
        self.r_next = self.samples[min(k + 1, last)]
        return True
