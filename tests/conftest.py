"""Shared fixtures: the project's FMUs built once per test session, and an fmpy opener that keeps
the FMU's log messages."""
import os

# As `pmp` does (pmp/cli.py), before numpy loads OpenBLAS: its thread pool spins on the fits'
# small least-squares problems and, on a loaded 2-core machine, doubled an identification's CPU
# time (the default platform's two standard files: 62 s against 25 s, the same fit)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from ctypes import byref  # noqa: E402

import signal  # noqa: E402

import pytest  # noqa: E402
from fmpy import extract, read_model_description  # noqa: E402
from fmpy.fmi2 import (FMU2Slave,  # noqa: E402
                       addLoggerProxy, calloc, fmi2CallbackAllocateMemoryTYPE,
                       fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE,
                       free)


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory):
    """PmpPlant.fmu, PmpController.fmu (and the others of fmus.build.FMUS), built for this session."""
    from fmus.build import build_all
    out = tmp_path_factory.mktemp("fmus")
    build_all(out)
    return out


class OpenFMU:
    """An instantiated FMU through fmpy, with its variables by name and its log messages."""

    def __init__(self, path, instance="inst"):
        self.md = read_model_description(str(path))
        self.unzipped = extract(str(path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.types = {v.name: v.type for v in self.md.modelVariables}
        self.messages = []

        def log(env, name, status, category, message):
            self.messages.append((status, message.decode("utf-8", "replace")))

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(log)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        addLoggerProxy(byref(cb))
        self._cb = cb  # keep the ctypes callbacks alive
        self.s = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzipped,
                           modelIdentifier=self.md.coSimulation.modelIdentifier,
                           instanceName=instance)
        self.s.instantiate(callbacks=cb, loggingOn=True)

    def init(self, **params):
        self.s.setupExperiment(startTime=0.0)
        self.s.enterInitializationMode()
        self.set(**params)
        self.s.exitInitializationMode()
        return self

    def set(self, **values):
        for name, v in values.items():
            if self.types[name] == "Integer":
                self.s.setInteger([self.vr[name]], [int(v)])
            else:
                self.s.setReal([self.vr[name]], [float(v)])

    def get(self, *names):
        return self.s.getReal([self.vr[n] for n in names])

    def close(self):
        try:
            self.s.terminate()
        except Exception:
            pass
        self.s.freeInstance()


@pytest.fixture
def open_fmu():
    opened = []

    def _open(path, instance="inst"):
        f = OpenFMU(path, instance)
        opened.append(f)
        return f

    yield _open
    for f in opened:
        try:
            f.close()
        except Exception:
            pass


@pytest.fixture(scope="session")
def fmusim():
    """Path of fmusim (the Reference FMUs' C host), built once with ../shared/hosts/build-fmusim.sh
    into ~/.cache/pmp-cosim/fmusim (FMI). Under CI=true a failed build FAILS the test, else it skips."""
    import os
    from tests.fmus import fmusim as host
    try:
        return host.build()
    except (RuntimeError, OSError) as exc:
        if os.environ.get("CI") == "true":
            pytest.fail(f"fmusim cannot be built: {exc}")
        pytest.skip(f"fmusim cannot be built: {exc}")


@pytest.fixture(scope="session")
def reference_fmus():
    """{model: path} of the Reference FMUs (VanDerPol, BouncingBall, Dahlquist, Stair; FMI 2.0),
    built once from ../shared/hosts/reference-fmus-0.0.39 into ~/.cache/pmp-cosim. Under CI=true
    a failed build FAILS the test, else it skips."""
    import os
    from tests.fmus import reference_fmus as ref
    try:
        return ref.build()
    except (RuntimeError, OSError) as exc:
        if os.environ.get("CI") == "true":
            pytest.fail(f"the Reference FMUs cannot be built: {exc}")
        pytest.skip(f"the Reference FMUs cannot be built: {exc}")


@pytest.fixture(scope="session")
def foreign_stage_fmu(tmp_path_factory):
    """ForeignStage.fmu: the hidden stage family's plant FMU (tests/fixtures/foreign_stage), not
    built from the model core; `stage` (default 9, every effect) picks one. Built once a session."""
    from tests.fixtures.foreign_stage.build import build
    return build(tmp_path_factory.mktemp("foreign_stage"))


@pytest.fixture(autouse=True)
def _signal_handlers_restored():
    """Every test leaves SIGINT and SIGTERM as it found them: a command run in-process installs
    its own handlers (and check's workers ignore SIGINT), and the master's signal tests assert
    the defaults, so one test's leftover must not decide another's result."""
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    # and starts with the interpreter's own (something before it, e.g. a pool's set-up, may have
    # left SIGINT ignored in this process)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    yield
    for s, handler in saved.items():
        if signal.getsignal(s) is not handler:
            signal.signal(s, handler)
