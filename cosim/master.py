"""The fixed-step co-simulation master (FMI 2.0 CS) for any set of FMUs.

Sampled-data order (Gauss-Seidel, the default): at step k the FMUs are stepped in the order the
scenario lists them; each one first gets its inputs (the latest values of the outputs driving them),
then fmi2DoStep(t[k], h), then gives its outputs. A controller listed before the plant thus reads
y[k], writes u[k], and the plant advances from t[k] to t[k+1] with u[k] held. With
algorithm = "jacobi" every FMU reads the outputs of the previous step.

Recording alignment and the calls of one step: `cosim.plan.Plan` (this module only renders the
plan's call records into code and runs it).

Speed: the whole run writes into one preallocated float64 buffer (one row per sample, one column
per signal; a connected input shares its source's column). Columns are laid out so that each FMU's
outputs and, where possible, each FMU's inputs are contiguous: fmi2GetReal then writes straight
into the buffer row and fmi2SetReal reads straight from it, through ctypes prototypes on the fmi2
function addresses. The per-step code is generated once per run (no per-call dispatch), every
status return is checked with one int test, and non-contiguous inputs fall back to a gather into a
small staging array.
"""
from __future__ import annotations

import logging
import signal
import threading
import time
from ctypes import addressof, c_double, c_int, c_uint

import numpy as np

from . import memory
from .errors import FMUError, fmi2Fatal, fmi2Warning
from .fmu import FmuInstance
from .plan import GET, Plan
from .progress import Progress
from .ranges import warn
from .realtime import Pacer, realtime_process, timing_report
from .results import Result
from .resultset import FORMATS, check_names, run_into_set
from .scenario import Scenario

log = logging.getLogger("cosim.master")

CHUNK = 1000  # steps between progress / Ctrl-C checks (about 20 ms of wall time)


class Master:
    """Runs one scenario: instantiate, initialise, step N times, terminate, free."""

    def __init__(self, scenario: Scenario, *, progress=None, hold_gil=True, logging_on=True,
                 max_warnings=10, real_time=False):
        self.sc = scenario
        self.real_time = real_time
        self.pacer = None
        self.progress = progress
        self.hold_gil = hold_gil
        self.logging_on = logging_on
        self.max_warnings = max_warnings
        self.plan = Plan(scenario)
        self.instances: list[FmuInstance] = []
        self.warnings = 0
        self._interrupted = False

    # --- the run ----------------------------------------------------------------------------------
    def run(self) -> Result:
        """The recording; on an FMU error or a signal, raises it with `.result` (the samples so
        far, marked incomplete), or with `.result = None` if the step loop never started."""
        sc, plan = self.sc, self.plan
        N = sc.n_steps
        # row k+1 = sample k; row 0 = sample -1 (initial); with the stop-time row, one more
        # for an input that reads an output of this step ahead (Plan.hold_feedthrough)
        memory.check_run(N + sc.stop_time_row, plan.ncols, sc.source)  # not at the OOM killer
        buf = np.zeros((N + 2 + sc.stop_time_row, plan.ncols))
        self.buf = buf
        at = [0]
        started = time.perf_counter()
        loop_wall, error, looping = 0.0, None, False
        with SignalTrap() as trap:
            try:
                self._start(buf)
                trap.raise_if_caught()  # a signal while loading: the run never started
                loop = self._compile(buf)
                looping = True
                loop_wall = self._loop(loop, at, trap)
                for inst in self.instances:
                    inst.terminate()
            except (FMUError, KeyboardInterrupt) as e:
                error = e
            finally:
                for inst in reversed(self.instances):
                    inst.free()
        if error is not None and not looping:
            error.result = None
            raise error
        n = N if error is None else at[0]
        rows = n
        if error is None and sc.stop_time_row:  # one more row: t = duration (docs/master.md)
            plan.hold_feedthrough(buf)
            rows = N + 1
        result = Result.from_run(sc, plan, buf, rows, complete=error is None,
                                 stopped=None if error is None else _describe(error),
                                 guids={i.name: i.model.guid for i in self.instances},
                                 wall=time.perf_counter() - started, loop_wall=loop_wall,
                                 warnings=self.warnings)
        if self.pacer is not None:
            result.metadata["real_time"] = self._timing(n)
        if error is not None:
            if isinstance(error, KeyboardInterrupt):
                what = error.what if isinstance(error, Interrupted) else "interrupted"
                error.args = (f"{what} at t = {n * sc.step_size:.4g} s: {n} of {N} samples "
                              "recorded",)
            error.result = result
            raise error
        return result

    def _loop(self, loop, at, trap):
        """Step in chunks of CHUNK, checking for a caught signal between them; returns the
        loop's wall time."""
        if self.real_time:
            return self._loop_real_time(loop, at, trap)
        N = self.sc.n_steps
        prog = Progress(self.sc.name, N, self.sc.step_size, self.progress)
        t0 = time.perf_counter()
        try:
            k = 0
            while k < N:
                k = loop(k, min(N, k + CHUNK), at)
                at[0] = k
                trap.raise_if_caught()
                prog.update(k)
        finally:
            prog.close()
        return time.perf_counter() - t0

    def _loop_real_time(self, loop, at, trap):
        """`pmp run --real-time`: step k starts at its absolute deadline t0 + k h on the wall
        clock (cosim.realtime.Pacer: sleep, then spin), as the real-time modes of libcosim and
        OMSimulator pace theirs; each step's lateness and duration are kept for the report."""
        N = self.sc.n_steps
        self.pacer = pacer = Pacer(round(self.sc.step_size * 1e9), N)
        prog = Progress(self.sc.name, N, self.sc.step_size, self.progress)
        with realtime_process() as self.rt_notes:
            try:
                t0 = time.perf_counter()
                pacer.start()
                for k in range(N):
                    start = pacer.wait(k)
                    loop(k, k + 1, at)
                    at[0] = k + 1
                    pacer.done(k, start)
                    if k % CHUNK == 0:
                        trap.raise_if_caught()
                        prog.update(k)
            finally:
                prog.close()
        return time.perf_counter() - t0

    def _timing(self, n):
        """The manifest's "real_time" table of the n steps run (docs/master.md)."""
        p = self.pacer
        out = timing_report(p.lateness_ns[:n], p.period_ns, p.busy_ns[:n])
        out["process"] = list(getattr(self, "rt_notes", []))
        return out

    # --- initialisation ---------------------------------------------------------------------------
    def _start(self, buf):
        sc, plan = self.sc, self.plan
        for f in sc.fmus:
            self.instances.append(FmuInstance(f.name, f.model, logging_on=self.logging_on,
                                              hold_gil=self.hold_gil))
        for inst, f in zip(self.instances, sc.fmus):
            if f.parameters:
                inst.set_values(f.parameters)
        for inst in self.instances:
            inst.setup(0.0, sc.duration)
        for inst in self.instances:
            inst.enter_initialization()
        r = plan.reference_samples()
        if r is not None:
            for inst, f in zip(self.instances, sc.fmus):
                vals = {t.split(".", 1)[1]: float(r[0]) for t in sc.reference.targets
                        if t.split(".", 1)[0] == f.name}
                vals.update({t.split(".", 1)[1]: float(r[1]) for t in sc.reference.ahead
                             if t.split(".", 1)[0] == f.name})
                if vals:
                    inst.set_values(vals)
        for inst in self.instances:
            inst.exit_initialization()
        plan.fill(buf, r)
        for j, inst in enumerate(self.instances):
            names = plan.outputs_of(j)
            if names:
                values = inst.get_values([n.var for n in names])
                for n in names:  # after initialization: the state at t = 0 (row 0 = sample -1 for
                    buf[1 if n.offset else 0, n.col] = float(values[n.var])  # feedthrough outputs)

    # --- the generated step loop ------------------------------------------------------------------
    def _compile(self, buf):
        """The plan's calls rendered as one Python function (see `_Loop`), compiled once."""
        loop = _Loop(buf, self.plan, self.sc, self._status)
        for c in self.plan.calls:
            loop.render(c, self.instances[c.fmu])
        self.calls = list(self.plan.calls)
        self.source = loop.source()
        self._keep = loop.keep
        ns = {}
        exec(compile(self.source, f"<cosim loop: {self.sc.name}>", "exec"), ns)
        return ns["_factory"](**loop.env)

    def _status(self, j, function, s, k):
        """A non-OK status from the hot loop: warning -> log and go on; anything else stops."""
        inst = self.instances[j]
        t = k * self.sc.step_size
        if s == fmi2Warning:
            self.warnings += 1
            if self.warnings <= self.max_warnings:
                said = inst.texts()[-1:] or ["(no message)"]
                log.warning("%s: %s returned fmi2Warning at t = %.6g s: %s%s", inst.name,
                            function, t, said[0],
                            " (further warnings not shown)" if self.warnings == self.max_warnings
                            else "")
            return
        if s == fmi2Fatal:
            inst.fatal = True
        raise FMUError(inst.name, inst.model.model_name, function, s, t, inst.texts())


def _describe(error):
    if isinstance(error, Interrupted):
        return error.signame
    if isinstance(error, KeyboardInterrupt):
        return "KeyboardInterrupt"
    return f"FMUError: {error}"


class Interrupted(KeyboardInterrupt):
    """SIGINT (Ctrl-C) or SIGTERM (a CI timeout, `kill`) during a run; `exit_code` = 128 + the
    signal number, as a shell reports a process that the signal ended."""

    def __init__(self, signum):
        self.signum = signum
        self.signame = signal.Signals(signum).name
        self.what = "interrupted" if signum == signal.SIGINT else f"stopped by {self.signame}"
        # the text of a run stopped before its first step (Master.run words one stopped later)
        super().__init__(f"{self.what} before the first step: nothing recorded")
        self.exit_code = 128 + signum
        self.result = None

    def __reduce__(self):  # pickled by a `check --workers` process for the parent
        return _interrupted, (self.signum, self.args)


def _interrupted(signum, args):
    e = Interrupted(signum)
    e.args = args
    return e


class SignalTrap:
    """SIGINT and SIGTERM set a flag, checked every CHUNK steps, so that neither is raised inside
    a Python FMU (pythonfmu would turn it into fmi2Fatal); the run then stops and keeps what it
    recorded. A second one acts at once (SIGINT: KeyboardInterrupt; SIGTERM: the default, exit).
    Only in the main thread (elsewhere signals cannot be trapped)."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.caught = None
        self.old = {}

    def __enter__(self):
        if threading.current_thread() is not threading.main_thread():
            return self
        for s in self.SIGNALS:
            try:
                self.old[s] = signal.signal(s, self._handler)
            except (ValueError, OSError):
                pass
        return self

    def _handler(self, signum, frame):
        if self.caught is None:
            self.caught = signum
            signal.signal(signum, signal.default_int_handler if signum == signal.SIGINT
                          else signal.SIG_DFL)

    def raise_if_caught(self):
        if self.caught is not None:
            raise Interrupted(self.caught)

    def __exit__(self, *exc):
        for s, old in self.old.items():
            signal.signal(s, old)


def run(scenario: Scenario, out_dir=None, *, progress=None, formats=FORMATS, hold_gil=True,
        logging_on=True, real_time=False) -> Result:
    """Run a scenario; with out_dir, write its result set there (cosim/resultset.py).

    The folder is checked and the set's lock taken before the run (OutputError: nothing is run).
    A run stopped by an FMU error or a signal writes the samples so far as the incomplete set and
    re-raises the error with `.result`; one that never started writes nothing. real_time: each
    step starts at its deadline on the wall clock, and the metadata gets the timing report."""
    check_names(lambda: Result.empty(scenario), scenario.name, out_dir, formats)  # before any work
    memory.check_scenario(scenario)  # before the range warnings sample its reference
    warn(scenario)
    master = Master(scenario, progress=progress, hold_gil=hold_gil, logging_on=logging_on,
                    real_time=real_time)
    if out_dir is None:
        return master.run()
    return run_into_set(master.run, scenario.name, out_dir, formats)


class _Loop:
    """The per-step code: one line per fmi2 call with its arguments as constants.

    Pointers: p is the address of sample k's row (buffer row k+1), so the value of a column at
    sample k+d sits at p + (1+d)*stride + col*8; mv is the buffer as a flat memoryview for the
    staged (gather/scatter) calls, with i = k*ncols."""

    def __init__(self, buf, plan, sc, status):
        self.stride, self.ncols = buf.strides[0], plan.ncols
        self.env = {"base": buf.ctypes.data, "stride": self.stride, "ncols": self.ncols,
                    "times": [k * sc.step_size for k in range(sc.n_steps)], "h": sc.step_size,
                    "status": status, "mv": memoryview(buf).cast("B").cast("d")}
        self.keep = []  # ctypes arrays the generated code points into
        self.fns, self.body = {}, []

    def bind(self, obj, prefix):
        name = f"{prefix}{len(self.env)}"
        self.env[name] = obj
        return name

    def c_array(self, ctype, values):
        a = (ctype * max(1, len(values)))(*values)
        self.keep.append(a)
        return addressof(a), self.bind(a, "st")

    def flat(self, offset, col):
        """Index into mv of a column at sample k + offset."""
        return f"i + {(1 + offset) * self.ncols + col}"

    def render(self, c, inst):
        if (c.fmu, c.function) not in self.fns:
            self.fns[c.fmu, c.function] = self.bind(inst.raw(c.function), f"f{c.fmu}_")
        after = []
        if c.function == "fmi2DoStep":
            args = f"{inst.component}, t, h, 1"
        else:
            vr, _ = self.c_array(c_uint, c.vrs)
            if c.direct is not None:
                offset, col = c.direct
                at = (1 + offset) * self.stride + col * 8
                where = "p" if at == 0 else f"p + {at}"
            else:
                where, stn = self.c_array(c_double if c.type == "Real" else c_int,
                                          [0] * len(c.staged))
                cells = [(m, f"mv[{self.flat(o, col)}]") for m, (o, col) in enumerate(c.staged)]
                if c.function.startswith(GET):  # scattered after the call
                    after = [f"{cell} = {stn}[{m}]" for m, cell in cells]
                else:  # gathered before it
                    conv = {"Real": "{}", "Integer": "int({})", "Boolean": "bool({})"}[c.type]
                    self.body.extend(f"{stn}[{m}] = " + conv.format(cell) for m, cell in cells)
            args = f"{inst.component}, {vr}, {len(c.vrs)}, {where}"
        self.body.append(f"s = {self.fns[c.fmu, c.function]}({args})")
        self.body.append(f"if s: status({c.fmu}, {c.function!r}, s, k)")
        self.body.extend(after)

    def source(self):
        uses_i = any("mv[" in line for line in self.body)
        head = ["p = base + k * stride"] + (["i = k * ncols"] if uses_i else []) + ["t = times[k]"]
        pad = " " * 16
        return ("def _factory(" + ", ".join(self.env) + "):\n"
                "    def _loop(k0, k1, at):\n"
                "        k = k0\n"
                "        try:\n"
                "            for k in range(k0, k1):\n"
                + "".join(pad + line + "\n" for line in head + self.body) +
                "        except BaseException:\n"
                "            at[0] = k\n"
                "            raise\n"
                "        return k1\n"
                "    return _loop\n")
