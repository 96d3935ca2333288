"""FMI glue shared by the PmpPlant and PmpController scripts (shipped in each FMU's resources).

pythonfmu finds an FMU's class by the text `class X(Fmi2Slave):` in its script, so the scripts
subclass Fmi2Slave directly and the decorator `pmp_slave` gives them the methods below.

What this adds to pythonfmu:
- variables declared once as `Var` specs (name, causality, type, start, unit, description); the
  build reads the same specs to write units and ModelStructure into the model description;
- get_real / set_real by a value-reference table (pythonfmu's own do isinstance checks and call
  lambdas: measurably slower at 10 kHz);
- the model built from the parameters at exitInitializationMode, where bad values are logged
  with the parameter's name (pythonfmu turns the exception that follows into fmi2Fatal);
- FMU state that holds the model's internal state (H, filter states, integrator, kc), not only
  the registered variables.
"""
import ctypes
import hashlib
import json
import math
import os
import sys
from collections import namedtuple

from pythonfmu import Fmi2Causality, Fmi2Variability, Integer, Real, String
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Status

import pmp_model

# kind: "real", "integer" or "string" ("boolean" too in PmpDaq, which declares its own);
# causality: "parameter", "input", "output"
Var = namedtuple("Var", "name causality kind start unit description")
KINDS = {"real": Real, "integer": Integer, "string": String}  # Var.kind -> pythonfmu's variable


def hold_script_globals(slave, kwargs):
    """Give back the reference pythonfmu 0.7.0's native side takes from the FMU script's module.

    Every fmi2Instantiate runs its `findClass` (PySlaveInstance.cpp), which releases the borrowed
    `PyModule_GetDict(module)` with `Py_DECREF`: the script module's __dict__ ends one reference
    short per instance, is freed while the script's functions still use it, and Py_Finalize
    (or a host dropping the module) then frees it again: heap corruption at unload
    (docs/fmi-hosts.md, "Unload"). Called from the constructor, which the native side runs right
    after findClass; only then (its calls pass `logger`; pythonfmu's builder and Python tests
    construct the class without it). A fixed pythonfmu would leave the dict one reference
    high: it then lives to the end of the process, which a loaded module does anyway.
    """
    if "logger" not in kwargs:
        return
    module = sys.modules.get(type(slave).__module__)
    if module is not None:
        ctypes.pythonapi.Py_IncRef(ctypes.py_object(module.__dict__))


def attr_name(name):
    """pi_r[3] -> pi_r_3: indexed FMI names live in plain attributes."""
    return name.replace("[", "_").replace("]", "")


START_VALUES_FILE = "pmp_start_values.json"  # written into resources/ by fmus/start_values.py


def baked_start_values(resources):
    """{name: value} baked into this FMU at build time (none when the file is not there)."""
    path = os.path.join(resources or "", START_VALUES_FILE)
    if not resources or not os.path.exists(path):
        return {}
    with open(path, encoding="utf-8") as fh:
        return json.load(fh)


def declare(slave, specs):
    """Register every Var with pythonfmu and build the value-reference tables; start values are
    the specs' unless the build baked others into the resources (baked_start_values)."""
    slave._real_attrs = {}
    slave._int_attrs = {}
    baked = baked_start_values(getattr(slave, "resources", None))
    for spec in specs:
        a = attr_name(spec.name)
        setattr(slave, a, baked.get(spec.name, spec.start))
        causality = getattr(Fmi2Causality, spec.causality)
        if spec.causality == "parameter":
            variability = Fmi2Variability.fixed
        elif spec.kind == "integer":
            variability = Fmi2Variability.discrete
        else:
            variability = Fmi2Variability.continuous
        getter = (lambda a=a: getattr(slave, a))
        setter = (lambda v, a=a: setattr(slave, a, v))
        var = KINDS[spec.kind](spec.name, causality=causality, variability=variability,
                               description=spec.description, getter=getter, setter=setter)
        slave.register_variable(var)
        if spec.kind != "string":  # strings go through pythonfmu's own getter/setter
            table = slave._real_attrs if spec.kind == "real" else slave._int_attrs
            table[var.value_reference] = a


def get_real(self, vrs):
    if getattr(self, "_initialising", False):  # (PmpBridge and PmpDaq take get_real alone)
        publish_initial(self)
    try:
        names = [self._real_attrs[vr] for vr in vrs]
    except KeyError as exc:
        raise TypeError(f"{self.modelName}: value reference {exc.args[0]} is not a Real variable") from None
    return [float(getattr(self, n)) for n in names]


def set_real(self, vrs, values):
    table = self._real_attrs
    for vr, v in zip(vrs, values):
        try:
            setattr(self, table[vr], v)
        except KeyError:
            raise TypeError(f"{self.modelName}: value reference {vr} is not a Real variable") from None


def get_integer(self, vrs):
    try:
        return [int(getattr(self, self._int_attrs[vr])) for vr in vrs]
    except KeyError as exc:
        raise TypeError(f"{self.modelName}: value reference {exc.args[0]} is not an Integer variable") from None


def set_integer(self, vrs, values):
    for vr, v in zip(vrs, values):
        try:
            setattr(self, self._int_attrs[vr], int(v))
        except KeyError:
            raise TypeError(f"{self.modelName}: value reference {vr} is not an Integer variable") from None


def build_model(self):
    """Make the model from the parameters; a bad value is logged by name before the failure."""
    try:
        self.model = self.make_model()
    except ValueError as exc:
        self.log(f"{self.modelName} '{self.instance_name}': {exc}", Fmi2Status.error)
        raise
    self.publish()


def source_digest(folder):
    """sha256 of a package folder's Python sources (None if it cannot be read)."""
    h = hashlib.sha256()
    try:
        for name in sorted(os.listdir(folder)):
            if name.endswith(".py"):
                with open(os.path.join(folder, name), "rb") as fh:
                    h.update(name.encode() + b"\0" + fh.read())
    except OSError:
        return None
    return h.hexdigest()


def check_shared_core(self):
    """Python keeps one `pmp_model` per process: the first FMU to import it supplies it to every
    other (pythonfmu puts each FMU's resources on sys.path). Warn if that copy is not this FMU's."""
    if not self.resources:
        return
    mine = os.path.join(self.resources, "pmp_model")
    loaded = os.path.dirname(pmp_model.__file__)
    if os.path.realpath(mine) == os.path.realpath(loaded):
        return
    if source_digest(mine) != source_digest(loaded):
        self.log(f"{self.modelName} '{self.instance_name}': the model code in use ({loaded}) was "
                 f"loaded by another FMU and differs from this FMU's own ({mine}); results follow "
                 "the code in use", Fmi2Status.warning)


def enter_initialization_mode(self):
    self._initialising = True


def publish_initial(self):
    """Outputs read in initialisation mode (FMI 2.0 lets a host read them there; fmpy's
    container copies its connections at fmi2ExitInitializationMode before its components leave
    it): those of the model the parameters set so far make, the values they have once
    initialisation ends (a PID's first step would otherwise see y = 0; docs/export.md)."""
    try:
        self.model = self.make_model()
    except ValueError:
        return  # named when initialisation ends (build_model)
    self.publish()


def exit_initialization_mode(self):
    self._initialising = False
    check_shared_core(self)
    build_model(self)


STEP_TOLERANCE = 1e-9  # relative: hosts step h = t_next - t, off from k*dt in the last bits


def substeps(self, step_size, dt):
    """The model is discrete at dt: a communication step must be a whole number n of samples,
    within STEP_TOLERANCE of n*dt relative (FMI 2.0 4.2.2: the host picks the step; hosts such as
    fmpy's simulate_fmu and fmusim compute it as t_next - t). Returns n, or None (logged)."""
    ratio = step_size / dt
    n = round(ratio) if math.isfinite(ratio) else 0  # a NaN or infinite step: refused below
    if n < 1 or abs(n * dt - step_size) > STEP_TOLERANCE * n * dt:
        self.log(f"{self.modelName} '{self.instance_name}': communication step {step_size!r} s is "
                 f"not a whole number of the model's {dt!r} s samples", Fmi2Status.error)
        return None
    return n


def get_fmu_state(self):
    """Registered variables (parameters included) and the model's inner state, as JSON types."""
    model = getattr(self, "model", None)
    return {"variables": {attr_name(s.name): getattr(self, attr_name(s.name)) for s in self.SPECS},
            "model": model.get_state() if model is not None else None}


def set_fmu_state(self, state):
    for a, v in state["variables"].items():
        setattr(self, a, v)
    if state["model"] is None:
        self.model = None
        return
    # the parameters just restored are those the saved model was made of
    self.model = self.make_model()
    self.model.set_state(state["model"])


def pmp_slave(cls):
    """Class decorator: the FMI side shared by PmpPlant and PmpController.

    The class provides SPECS, make_model() (the core object from the parameters), publish() (the
    outputs at the start time) and do_step; this adds the variables, the fast value-reference
    access, initialisation with named errors and the full FMU state.
    """
    def __init__(self, **kwargs):
        super(cls, self).__init__(**kwargs)
        hold_script_globals(self, kwargs)
        declare(self, cls.SPECS)
        self.model = None
        self._initialising = False

    cls.__init__ = __init__
    cls.author = "pmp-cosim"
    cls.version = pmp_model.__version__
    cls.default_experiment = DefaultExperiment(start_time=0.0, stop_time=1.0, step_size=pmp_model.DT)
    cls.get_real, cls.set_real = get_real, set_real
    cls.get_integer, cls.set_integer = get_integer, set_integer
    cls.enter_initialization_mode = enter_initialization_mode
    cls.exit_initialization_mode = exit_initialization_mode
    cls._get_fmu_state, cls._set_fmu_state = get_fmu_state, set_fmu_state
    return cls
