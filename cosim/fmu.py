"""FMI 2.0 co-simulation FMUs as the master sees them: a parsed model description and an instance.

`ModelInfo` is read once per FMU file (fmpy's `read_model_description`) into plain objects.
`FmuInstance` wraps one `fmpy.fmi2.FMU2Slave`, keeps the FMU's logged messages (fmi2 logger
callback, FMI 2.0 sec. 2.1.5), sets typed start values, and exposes ctypes prototypes built on the
same function addresses for the master's hot loop.
"""
from __future__ import annotations

import ctypes
import itertools
import logging
import os
import shutil
import stat
import sys
import tempfile
import zipfile
from collections import deque
from ctypes import CFUNCTYPE, PYFUNCTYPE, c_double, c_int, c_size_t, c_void_p
from dataclasses import dataclass
from pathlib import Path

from fmpy import calloc, extract, free, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
from fmpy.logging import addLoggerProxy

from .errors import (STATUS_NAMES, FMUError, fmi2Discard, fmi2Error, fmi2Fatal, fmi2OK,
                     fmi2Pending, fmi2Warning)

log = logging.getLogger("cosim.fmu")

TYPES = ("Real", "Integer", "Boolean", "String")


@dataclass(frozen=True)
class Variable:
    """One ScalarVariable (FMI 2.0 sec. 2.2.7); Enumeration is treated as Integer."""
    name: str
    vr: int
    type: str
    causality: str
    variability: str
    start: object
    unit: str | None = None
    description: str | None = None
    min: float | None = None  # the model description's range (FMI 2.0 sec. 2.2.7), if given
    max: float | None = None


@dataclass(frozen=True)
class ModelInfo:
    """What the master needs from modelDescription.xml."""
    path: Path
    guid: str
    model_name: str
    model_identifier: str
    fmi_version: str
    variables: dict  # name -> Variable, in model description order
    dependencies: dict  # output name -> tuple of input names, or None = depends on all inputs
    # why the FMU cannot run on this machine (no shared library for this platform, or one not
    # named after the model identifier: FMI 2.0 sec. 2.3), or None
    binary_problem: str | None = None

    def names(self, causality=None, types=None):
        return [v.name for v in self.variables.values()
                if (causality is None or v.causality in causality)
                and (types is None or v.type in types)]

    @property
    def inputs(self):
        return self.names(("input",))

    @property
    def outputs(self):
        return self.names(("output",))

    def has(self, causality=None, limit=12):
        """A short list of variable names for error messages: 'PmpController has: a, b, ...'."""
        names = self.names(causality)
        text = ", ".join(names[:limit]) + (f", ... ({len(names)} in all)" if len(names) > limit
                                           else "")
        return f"{self.model_name} has: {text or 'none'}"

    def output_depends_on_inputs(self, output: str) -> bool:
        """ModelStructure/Outputs: no `dependencies` attribute means all inputs (FMI 2.0 2.2.8)."""
        deps = self.dependencies.get(output)
        if deps is None:
            return bool(self.inputs)
        return len(deps) > 0


_MD_CACHE: dict = {}


def _start_value(v):
    s = v.start
    if s is None:
        return None
    try:
        if v.type == "Real":
            return float(s)
        if v.type in ("Integer", "Enumeration"):
            return int(s)
        if v.type == "Boolean":
            return s in (True, "true", "1", 1)
    except (TypeError, ValueError):
        return None
    return s


def _number(text):
    try:
        return None if text is None else float(text)
    except (TypeError, ValueError):
        return None


def binary_problem(path, identifier):
    """None if the FMU holds `binaries/<platform>/<modelIdentifier><ext>` for this machine (FMI
    2.0 sec. 2.3; fmpy's platform names), else one line saying what it holds instead."""
    import fmpy  # why here: its platform names only (fmpy is loaded already by the imports above)
    want = f"binaries/{fmpy.platform}/{identifier}{fmpy.sharedLibraryExtension}"
    try:
        with zipfile.ZipFile(path) as z:
            names = z.namelist()
    except (OSError, zipfile.BadZipFile):
        return None  # read_model_description has read it: nothing more to say here
    if want in names:
        return None
    have = sorted(n for n in names if n.startswith("binaries/") and not n.endswith("/"))
    return (f"{path}: no shared library {want} for this machine (model identifier "
            f"{identifier!r}); the FMU holds " + (", ".join(have[:4]) + (" ..." if len(have) > 4
                                                                         else "")
                                                if have else "no binaries")
            + ": rebuild it for this platform (pmp build) or name the library after the model "
            "identifier")


def read_model_info(path) -> ModelInfo:
    """Parse an FMU's model description once per (path, mtime, size)."""
    path = Path(path).resolve()
    st = path.stat()
    key = (str(path), st.st_mtime_ns, st.st_size)
    info = _MD_CACHE.get(key)
    if info is not None:
        return info
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as e:  # fmpy raises zipfile's, KeyError, lxml's...: one line for any of them
        raise ValueError(f"{path}: not a readable FMU ({type(e).__name__}: {e}); an FMI 2.0 "
                         "co-simulation .fmu (a zip with modelDescription.xml) is accepted") from None
    if md.coSimulation is None:
        raise ValueError(f"{path}: the FMU has no CoSimulation interface (model exchange only)")
    variables = {}
    for v in md.modelVariables:
        vtype = "Integer" if v.type == "Enumeration" else v.type
        variables[v.name] = Variable(v.name, int(v.valueReference), vtype, v.causality or "local",
                                     v.variability or "continuous", _start_value(v),
                                     getattr(v, "unit", None), v.description,
                                     _number(getattr(v, "min", None)),
                                     _number(getattr(v, "max", None)))
    deps = {}
    for u in md.outputs:
        deps[u.variable.name] = (None if u.dependencies is None
                                 else tuple(d.name for d in u.dependencies))
    for name, v in variables.items():
        if v.causality == "output" and name not in deps:
            deps[name] = None
    info = ModelInfo(path, md.guid, md.modelName, md.coSimulation.modelIdentifier,
                     md.fmiVersion, variables, deps,
                     binary_problem(path, md.coSimulation.modelIdentifier))
    _MD_CACHE[key] = info
    return info


# --- the fmi2 logger: one dispatcher for every instance -------------------------------------------
#
# fmpy's native proxy (fmpy.logging.addLoggerProxy) formats the variadic message and forwards it to
# ONE process-wide Python logger, so all instances share this dispatcher; componentEnvironment
# carries the instance's id.

_INSTANCES: dict = {}
_IDS = itertools.count(1)
# discard and worse go to DEBUG: the FMUError that follows carries them (printed once, not twice)
_LEVELS = {fmi2OK: logging.DEBUG, fmi2Warning: logging.WARNING, fmi2Discard: logging.DEBUG,
           fmi2Error: logging.DEBUG, fmi2Fatal: logging.DEBUG, fmi2Pending: logging.INFO}


def _dispatch(env, instance_name, status, category, message):
    try:
        text = message.decode("utf-8", "replace") if message else ""
        owner = _INSTANCES.get(env or 0)
        name = instance_name.decode("utf-8", "replace") if instance_name else "?"
        cat = category.decode("utf-8", "replace") if category else ""
        if owner is not None:
            owner.messages.append((int(status), cat, text))
        logging.getLogger(f"cosim.fmu.{name}").log(_LEVELS.get(status, logging.DEBUG),
                                                   "%s: [%s] %s", name,
                                                   cat or STATUS_NAMES.get(status, status), text)
    except Exception:  # a logger callback must never raise into the FMU
        pass


def _callbacks():
    cb = fmi2CallbackFunctions()
    cb.logger = _LOGGER_FN.setdefault("fn", fmi2CallbackLoggerTYPE(_dispatch))
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    try:
        addLoggerProxy(ctypes.byref(cb))
    except Exception as e:  # without the proxy, messages arrive unformatted: still useful
        log.debug("fmpy logger proxy unavailable: %s", e)
    return cb


_LOGGER_FN: dict = {}

# --- the unpacked FMUs: in folders of our own, swept when their process is gone ---------------------
UNPACK_PREFIX = "pmp-fmu-"  # <temp>/pmp-fmu-<pid>-<random>/: the process that unpacked it
_swept: list = []


def unpack(path):
    """The FMU unzipped into a temp folder named after this process (free() removes it); the
    first unpack of a process first sweeps the folders of processes that are gone (a SIGKILL'd
    run cannot remove its own)."""
    if not _swept:
        _swept.append(sweep_unpacked())
    folder = tempfile.mkdtemp(prefix=f"{UNPACK_PREFIX}{os.getpid()}-")
    try:
        return extract(str(path), unzipdir=folder)
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise


def sweep_unpacked(tmp=None):
    """Remove `pmp-fmu-<pid>-*` folders in the temp folder that this user owns and whose process
    no longer runs; returns how many. Folders of live processes, of other users and links are
    left alone."""
    removed = 0
    for d in Path(tmp or tempfile.gettempdir()).glob(f"{UNPACK_PREFIX}*-*"):
        pid = d.name[len(UNPACK_PREFIX):].split("-", 1)[0]
        try:
            st = os.lstat(d)
            if not pid.isdigit() or not stat.S_ISDIR(st.st_mode) or st.st_uid != os.geteuid():
                continue
            os.kill(int(pid), 0)  # alive (or another user's: PermissionError): keep
            continue
        except ProcessLookupError:
            shutil.rmtree(d, ignore_errors=True)
            removed += 1
        except OSError:
            continue
    return removed


class FmuInstance:
    """One instantiated co-simulation FMU (fmi2Instantiate .. fmi2FreeInstance).

    `raw(name)` gives the fmi2 function as a ctypes prototype on the same address with c_void_p
    arguments: `hold_gil=True` (PYFUNCTYPE) keeps the GIL across the call, which saves the
    release/re-acquire a Python FMU (pythonfmu) would otherwise pay on every call."""

    def __init__(self, name: str, model: ModelInfo, *, logging_on: bool = True,
                 hold_gil: bool = True):
        self.name = name
        self.model = model
        self.messages = deque(maxlen=200)
        self.env_id = next(_IDS)
        self.unzipdir = unpack(model.path)
        self.slave = None
        self.instantiated = False
        self.terminated = False
        self.fatal = False
        _INSTANCES[self.env_id] = self
        try:
            self.slave = FMU2Slave(guid=model.guid, unzipDirectory=self.unzipdir,
                                   modelIdentifier=model.model_identifier, instanceName=name)
            self._cb = _callbacks()
            self._cb.componentEnvironment = self.env_id
            self.call("fmi2Instantiate",
                      lambda: self.slave.instantiate(callbacks=self._cb, loggingOn=logging_on))
            self.instantiated = True
        except BaseException:
            self.free()
            raise
        self.component = ctypes.cast(self.slave.component, c_void_p).value
        self._kind = PYFUNCTYPE if hold_gil else CFUNCTYPE

    # --- calls through fmpy (setup and teardown: not timed) ---------------------------------------
    def call(self, function: str, thunk, t=None):
        """Run an fmpy call; turn FMICallException (status > warning) into FMUError."""
        try:
            return thunk()
        except FMICallException as e:
            if e.status == fmi2Fatal:
                self.fatal = True
            raise FMUError(self.name, self.model.model_name, function, e.status, t,
                           self.texts()) from None
        except FMUError:
            raise
        except Exception as e:  # e.g. fmi2Instantiate returned NULL
            raise FMUError(self.name, self.model.model_name, function, fmi2Error, t,
                           self.texts() + [str(e)]) from None

    def texts(self):
        """The messages that explain a failure: those logged at discard or worse, else the last
        three."""
        bad = [m for s, _, m in self.messages if s >= fmi2Discard]
        return bad[-5:] if bad else [m for _, _, m in list(self.messages)[-3:]]

    def set_values(self, values: dict):
        """Set start values by the model description's type (before initialization mode)."""
        groups = {t: ([], []) for t in TYPES}
        for name, value in values.items():
            v = self.model.variables[name]
            groups[v.type][0].append(v.vr)
            groups[v.type][1].append(value)
        s = self.slave
        setters = {"Real": s.setReal, "Integer": s.setInteger, "Boolean": s.setBoolean,
                   "String": s.setString}
        for t, (vrs, vals) in groups.items():
            if vrs:
                if t == "Boolean":
                    vals = [1 if x else 0 for x in vals]
                self.call(f"fmi2Set{t}", lambda f=setters[t], a=vrs, b=vals: f(a, b))

    def get_values(self, names):
        out = {}
        s = self.slave
        getters = {"Real": s.getReal, "Integer": s.getInteger, "Boolean": s.getBoolean,
                   "String": s.getString}
        for name in names:
            v = self.model.variables[name]
            out[name] = self.call(f"fmi2Get{v.type}", lambda g=getters[v.type], r=v.vr: g([r]))[0]
        return out

    def setup(self, start: float, stop: float | None):
        self.call("fmi2SetupExperiment",
                  lambda: self.slave.setupExperiment(startTime=start, stopTime=stop))

    def enter_initialization(self):
        self.call("fmi2EnterInitializationMode", self.slave.enterInitializationMode)

    def exit_initialization(self):
        self.call("fmi2ExitInitializationMode", self.slave.exitInitializationMode)

    # --- raw prototypes for the hot loop ----------------------------------------------------------
    def raw(self, function: str):
        addr = ctypes.cast(getattr(self.slave.dll, function), c_void_p).value
        if function == "fmi2DoStep":
            proto = self._kind(c_int, c_void_p, c_double, c_double, c_int)
        else:  # fmi2Get/Set{Real,Integer,Boolean}(c, const vr*, size_t nvr, value*)
            proto = self._kind(c_int, c_void_p, c_void_p, c_size_t, c_void_p)
        return proto(addr)

    # --- teardown ---------------------------------------------------------------------------------
    def terminate(self):
        if self.instantiated and not self.terminated and not self.fatal:
            self.terminated = True
            self.call("fmi2Terminate", self.slave.terminate)

    def free(self):
        """fmi2FreeInstance (skipped after fmi2Fatal, FMI 2.0 sec. 2.1.3), unload, delete files."""
        try:
            # after fmi2Fatal nothing may be called: the instance and its library stay loaded
            if self.slave is not None and not self.fatal:
                try:
                    if self.instantiated:
                        self.slave.freeInstance()  # also unloads the shared library
                    else:
                        self.slave.freeLibrary()
                except Exception as e:
                    log.warning("%s: fmi2FreeInstance failed: %s", self.name, e)
        finally:
            self.instantiated = False
            self.slave = None
            _INSTANCES.pop(self.env_id, None)
            # a Python FMU (pythonfmu) puts its resources folder on sys.path: take it off again
            sys.path[:] = [p for p in sys.path if not str(p).startswith(str(self.unzipdir))]
            if self.unzipdir and os.path.isdir(self.unzipdir):
                shutil.rmtree(self.unzipdir, ignore_errors=True)
            # ... and forget the modules it imported from there (its script, the packages it
            # ships): left in sys.modules they point into a deleted folder, and the next FMU
            # that ships a module of the same name would get the stale one, whose lazily
            # imported submodules can no longer be found
            if self.unzipdir:
                root = os.path.realpath(self.unzipdir) + os.sep
                for mname, mod in list(sys.modules.items()):
                    mfile = getattr(mod, "__file__", None)
                    if mfile and os.path.realpath(mfile).startswith(root):
                        del sys.modules[mname]
