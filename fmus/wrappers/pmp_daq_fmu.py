"""PmpDaq.fmu: a recording of the rig streamed as FMI 2.0 co-simulation outputs u [V], y [um].

The DAQ side of the rig in a co-simulation: it plays back a recording (CSV with a header row, or
MATLAB .mat) at its 10 kHz, so a controller FMU can be driven by measured data, or recorded data
compared with the virtual platform in one master. Loading and every check (columns, NaN/inf,
increasing time, uniform 10 kHz within 0.1 %) are the model core's
(`pmp_model.recording.load_recording`), the same the identification uses.

Parameters (String): `file` (path of the recording; a relative path is tried against the working
directory, then the FMU's resources folder), `column_t`, `column_u`, `column_y` (names of the
columns or .mat variables). Outputs: u [V], y [um] of the present sample (sample k at FMU time
start + k*dt: no direct feedthrough, there are no inputs), t_data [s] (the recording's own time
stamp of that sample) and end_of_data (Boolean: the last sample is out).

At the end of the data the FMU ends cleanly: the last sample is held, end_of_data is true, one
warning is logged if the master steps past it, and doStep keeps returning fmi2OK, so the
master's own stop time decides (no fmi2Discard for a master to misread as a failure).
"""
import os

from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Real, String
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Status

import pmp_model
from pmp_model.recording import DEFAULT_COLUMNS, DT, load_recording

import pmp_fmi_glue as glue
from pmp_fmi_glue import Var  # fmus/build.py reads units and causalities from SPECS

SPECS = [
    Var("u", "output", "real", 0.0, "V", "recorded drive voltage of the present sample"),
    Var("y", "output", "real", 0.0, "um", "recorded displacement of the present sample"),
    Var("t_data", "output", "real", 0.0, "s", "the recording's time stamp of the present sample"),
    Var("end_of_data", "output", "boolean", False, None, "true once the last sample is out"),
    Var("file", "parameter", "string", "", None, "recording to stream: CSV with header row or .mat"),
    Var("column_t", "parameter", "string", DEFAULT_COLUMNS["t"], None, "column or variable of the time [s]"),
    Var("column_u", "parameter", "string", DEFAULT_COLUMNS["u"], None, "column or variable of u [V]"),
    Var("column_y", "parameter", "string", DEFAULT_COLUMNS["y"], None, "column or variable of y [um]"),
]
DEPENDENCIES = {"u": [], "y": [], "t_data": [], "end_of_data": []}


class PmpDaq(Fmi2Slave):
    author = "pmp-cosim"
    description = "DAQ playback: a 10 kHz recording of the PMP rig streamed as outputs u [V], y [um]"
    version = pmp_model.__version__
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=1.0, step_size=DT)
    SPECS = SPECS

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        glue.hold_script_globals(self, kwargs)
        self.dt = DT
        self.rec = None
        self.k = 0
        self.warned_end = False
        for spec in SPECS:
            setattr(self, spec.name, spec.start)
            causality = getattr(Fmi2Causality, spec.causality)
            if spec.kind == "real":
                var = Real(spec.name, causality=causality, description=spec.description,
                           variability=Fmi2Variability.continuous)
            elif spec.kind == "boolean":  # Integer/Boolean must not say continuous (#238)
                var = Boolean(spec.name, causality=causality, description=spec.description,
                              variability=Fmi2Variability.discrete)
            else:
                var = String(spec.name, causality=causality, description=spec.description,
                             variability=Fmi2Variability.fixed)
            self.register_variable(var)

    # ---- loading ---------------------------------------------------------------------------
    def _resolve(self, path):
        if not path:
            raise ValueError("parameter file is empty: set it to the recording's path")
        if os.path.isabs(path) or os.path.exists(path) or not self.resources:
            return path
        in_resources = os.path.join(self.resources, path)
        return in_resources if os.path.exists(in_resources) else path

    def _load(self):
        columns = {"t": self.column_t, "u": self.column_u, "y": self.column_y}
        try:
            self.rec = load_recording(self._resolve(self.file), columns=columns, dt=self.dt,
                                      check_input=False)
        except ValueError as exc:
            self.log(f"PmpDaq '{self.instance_name}': {exc}", Fmi2Status.error)
            raise
        self._u = self.rec.u.tolist()  # plain floats: one list index per step
        self._y = self.rec.y.tolist()
        self._t = self.rec.t.tolist()

    def _publish(self):
        k = self.k
        self.u, self.y, self.t_data = self._u[k], self._y[k], self._t[k]
        self.end_of_data = k >= len(self._u) - 1

    def exit_initialization_mode(self):
        self._load()
        self.k = 0
        self.warned_end = False
        self._publish()

    # ---- stepping --------------------------------------------------------------------------
    def do_step(self, current_time, step_size):
        n = glue.substeps(self, step_size, self.dt)
        if n is None:
            return False
        last = len(self._u) - 1
        if self.k + n > last and not self.warned_end:
            self.warned_end = True
            self.log(f"PmpDaq '{self.instance_name}': end of data ({self.rec.source}, "
                     f"{last + 1} samples) at t = {current_time + (last - self.k) * self.dt:.6g} s; "
                     "holding the last sample", Fmi2Status.warning)
        self.k = min(self.k + n, last)
        self._publish()
        return True

    # ---- FMU state: the position in the data, not only the registered variables ----------
    def _get_fmu_state(self):
        return {"file": self.file, "column_t": self.column_t, "column_u": self.column_u,
                "column_y": self.column_y, "k": self.k, "warned_end": self.warned_end,
                "loaded": self.rec is not None}

    def _set_fmu_state(self, state):
        changed = any(getattr(self, n) != state[n]
                      for n in ("file", "column_t", "column_u", "column_y"))
        for n in ("file", "column_t", "column_u", "column_y"):
            setattr(self, n, state[n])
        if state["loaded"] and (self.rec is None or changed):
            self._load()
        self.k = int(state["k"])
        self.warned_end = bool(state["warned_end"])
        if self.rec is not None:
            self._publish()
