"""The fast engine: a whole scenario of the project's FMUs (PmpPlant, PmpController, PmpDaq) as one
numba-compiled loop over the model core's own kernels (docs/scale.md).

    from engine import fast
    res = fast.run(Scenario.load("scenarios/tracking/sine_100hz_ibw_mrac.toml"))  # a cosim.Result

What is the master's, unchanged: the scenario and its parameter values (each FMU's model
description gives the defaults), the reference samples (`Reference.sample`, N + 1 values), the
buffer's columns and row offsets (`cosim.Plan`: recording alignment, Gauss-Seidel or Jacobi
order), the recording and the metrics (`cosim.Result`). What is the FMUs': the model objects are
made by the same constructors the FMU scripts call (`RBWPlant.from_parameters`,
`Controller.from_parameters`), and each step calls the core's kernels on their own state arrays
(engine/jit.py compiles them). The sensor noise is drawn up front by the core's own generator
scheme (`noise_samples`) and passed as an array. So the samples equal the FMU path's (the suite
checks every scenario in scenarios/ to 1e-12).

`record="metrics"` records only what the [expect] bounds need (the same compiled loop).
"""
from __future__ import annotations

import contextlib
import dataclasses
import time
from pathlib import Path

import numpy as np

from cosim import Plan, Result, memory
from cosim.master import SignalTrap
from cosim.setfiles import CORES
from cosim.plan import Kind
from fmus.pmp_model import DT
from fmus.pmp_model.recording import load_recording

from . import loopgen, models
from .feed import Feed, sampled

FEED_STEPS = loopgen.CHUNK  # runs longer than this draw their inputs beside the loop (feed.py),
# where there is a core beside the loop's (setfiles.CORES: the cores this process may run on)

INPUTS = {"PmpPlant": ("u",), "PmpController": ("r", "y", "r_next"), "PmpDaq": ()}
OUTPUTS = {"PmpPlant": ("y", "w"), "PmpController": ("u", "ym", "kc", "e"),
           "PmpDaq": ("u", "y", "t_data", "end_of_data")}


def unsupported(sc, key=None):
    """None if the fast engine runs this scenario, else the reason (one line); key: its
    _structure if the caller has it."""
    key = _structure(sc) if key is None else key
    if key not in _why:
        _why[key] = _unsupported(sc)
    return _why[key]


_why = {}


def _unsupported(sc):
    for f in sc.fmus:
        name = f.model.model_name
        if name not in INPUTS:
            return f"{f.name} is {name}, not one of the project's FMUs (fast engine)"
        ins = set(f.model.names(("input",)))
        outs = set(f.model.names(("output",)))
        if ins != set(INPUTS[name]) or not outs <= set(OUTPUTS[name]):
            return f"{f.name} ({name}) has other inputs/outputs than the fast engine knows"
        if name == "PmpDaq":
            path = Path(str(f.parameters.get("file", "")))
            if not path.is_file():
                return f"{f.name}: recording {str(path)!r} is not a file here (the FMU may " \
                       "find it in its resources)"
    if abs(sc.step_size - DT) > 1e-15:
        return f"step size {sc.step_size:g} s (the fast engine steps at {DT:g} s)"
    if any(n.kind == Kind.LOCAL for n in plan_of(sc).nodes):
        return "it records FMU locals"
    return None


_plans = {}


def _structure(sc):
    """What a scenario's plan and the engine's support depend on: its structure, the values of
    unconnected inputs and the DAQ's file (a sweep's variants differ in other values only).
    The last one is kept (engines.run_with asks `unsupported` before `run` builds)."""
    last = _last_structure
    if last[0] is sc:
        return last[1]
    key = _structure_of(sc)
    globals()["_last_structure"] = (sc, key)
    return key


_last_structure = (None, None)


def _structure_of(sc):
    inputs = {f.name: tuple(sorted((k, v) for k, v in f.parameters.items()
                                   if k in f.model.variables
                                   and f.model.variables[k].causality == "input"))
              for f in sc.fmus}
    return (sc.source, sc.text, sc.record, sc.expect, sc.algorithm, sc.connections, sc.step_size,
            sc.n_steps,  # Plan.fill writes N + 2 rows
            sc.reference and (sc.reference.name, sc.reference.targets, sc.reference.ahead),
            tuple((f.name, str(f.path), f.model.model_name, f.timing,
                   tuple(sorted(f.output_timing.items())), inputs[f.name],
                   str(f.parameters.get("file", ""))) for f in sc.fmus))


def plan_of(sc):
    """cosim.Plan of the scenario, memoised on _structure (a sweep's variants share it)."""
    key = _structure(sc)
    if key not in _plans:
        if len(_plans) > 64:
            _plans.clear()
        _plans[key] = Plan(sc)
    return _plans[key]


def _fresh(args):
    """Memoised kernel arguments (engine.models.model) with their state arrays copied: a run
    steps its own state."""
    return [a.copy() if isinstance(a, np.ndarray) else a for a in args]


def _noise(seed, n):
    """The plant's n noise samples (zeros when it has no sensor noise)."""
    return models.noise(seed, n) if seed is not None else np.zeros(n)


class _Fmu:
    """One FMU of the scenario as kernel arguments, initial outputs and its lines of the loop."""

    def __init__(self, j, f, sc, feed=None):
        self.j, self.spec, self.kind = j, f, f.model.model_name
        self.args, self.initial, self.mode = [], {}, None
        try:
            if self.kind == "PmpDaq":
                params = models.values(f)
                self.recording = load_recording(
                    params.get("file", ""), columns={c: params.get(f"column_{c}") for c in "tuy"},
                    dt=DT, check_input=False)
                return
            args, initial, seed = models.model_of(f)
        except ValueError as e:
            raise ValueError(f"{sc.source}: {f.name} ({self.kind}): {e}") from None
        self.args = _fresh(args)
        self.initial = dict(initial)
        if self.kind == "PmpPlant":
            noise = _noise(seed, sc.n_steps + 2) if feed is None or seed is None else \
                feed.noise(seed, sc.n_steps + 2)
            self.args.append(noise)
            self.initial["y"] = models.initial_y(self.args, noise)
        elif self.kind == "PmpController":
            self.mode = int(self.args[0])

    def lines(self, o, read, write):
        return _lines(self.kind, o, len(self.args), read, write, self.mode)

    def prefill(self, buf, plan, n):
        """The DAQ's outputs: after step k it shows sample min(k + 1, last) of its recording."""
        rec = self.recording
        data = {"u": rec.u, "y": rec.y, "t_data": rec.t,
                "end_of_data": (np.arange(len(rec.t)) >= len(rec.t) - 1).astype(float)}
        idx = np.minimum(np.arange(1, n + 1), len(rec.t) - 1)
        for var in OUTPUTS["PmpDaq"]:
            name = f"{self.spec.name}.{var}"
            col, _ = plan.column(name)
            off = plan.node(name).offset
            buf[1 + off:1 + off + n, col] = data[var][idx]
            buf[1 if off else 0, col] = data[var][0]


def _lines(kind, o, nargs, read, write, mode=None):
    """The loop lines of one FMU whose kernel arguments are a{o} .. a{o+nargs-1} (a controller's
    first one is its `mode`); read(var) is the expression of an input, write(var, expr) the lines
    that store an output."""
    a = [f"a{o + i}" for i in range(nargs)]
    if kind == "PmpPlant":
        return [f"w = plant_step({', '.join(a[:7])}, {read('u')})", *write("w", "w"),
                *write("y", f"plant_measure({a[4]}, {a[5]}, {a[6]}, {a[7]}[k + 1])")]
    if kind == "PmpController":
        ins = ", ".join(read(v) for v in INPUTS[kind])
        # the mode as a literal: numba keeps only that controller's branch (1.5x per step; one
        # compiled loop per mode, each cached on disk)
        a[0] = str(int(mode))
        return [f"u, e, ym, kc = controller_step({', '.join(a)}, {ins})",
                *[line for v in ("u", "e", "ym", "kc") for line in write(v, v)]]
    return []


def _fill(buf, sc, plan):
    """The reference, r[k+1] and the held inputs, as the master fills them (cosim.Plan.fill)."""
    r = None
    if sc.reference is not None:
        r = sampled(sc.reference.signal, 0, sc.n_steps + 1, sc.step_size, sc.duration)
        if not np.all(np.isfinite(r)):
            bad = int(np.argmax(~np.isfinite(r)))
            raise ValueError(f"{sc.source}: reference: not finite at t = {bad * sc.step_size:g} s")
    plan.fill(buf, r)


class _Layout:
    """What every run of one scenario structure, record mode and set of controller modes shares
    (memoised on them: a sweep's runs differ in values only): the plan, the compiled loop, the
    buffer cells of each FMU's initial outputs, the recorded columns and, per reference, the
    buffer with the reference and the held inputs filled (cosim.Plan.fill)."""

    def __init__(self, sc, rec_sc, fmus):
        self.plan = plan = plan_of(rec_sc)
        self.cells, steps, nargs = [], [], 0
        cells = loopgen.Cells(_carried(plan, fmus))
        for fm in fmus:
            name = fm.spec.name
            inputs = {x.var: x for x in plan.inputs[fm.j]}

            def read(var, name=name, inputs=inputs):
                if var in inputs:
                    x = inputs[var]
                    return cells.read(1 + x.offset, plan.nodes[x.node].col)
                return cells.read(1, plan.column(f"{name}.{var}")[0])  # held at its value

            def write(var, expr, name=name):
                if expr.isidentifier():
                    cells.assigned(expr)  # the kernel call assigned it
                full = f"{name}.{var}"
                try:
                    col, _ = plan.column(full)
                except KeyError:
                    return []
                return cells.write(1 + plan.node(full).offset, col, expr)

            steps.append(fm.lines(nargs, read, write))
            nargs += len(fm.args)
            # the outputs after initialisation: (variable, row, column) of each
            self.cells.append([(var, 1 if plan.node(f"{name}.{var}").offset else 0,
                                plan.column(f"{name}.{var}")[0]) for var in fm.initial])
        # the batched loop's text too (engine/batch.py)
        self.steps, self.nargs, self.pre = steps, nargs, tuple(cells.pre)
        self.rereadable, self.written = cells.rereadable(), cells.written()
        # a native library of the engine cache, else numba's dispatcher (engine/native.py)
        self.loop = loopgen.Loop(loopgen.source(steps, nargs, self.pre))
        self.warm = False  # the loop has run once in this process (compiled or loaded)
        self._filled = {}

    def buffer(self, sc, feed=None):
        """A fresh run buffer with the reference and the held inputs in it, column-major: each
        signal's samples are contiguous, so copying the recording out of it (Result.from_run,
        one column a signal) takes half the time (20,000 steps: 1.07 -> 0.52 ms), and the loop
        steps it as fast (77 vs 79 ns a step)."""
        if sc.n_steps > loopgen.CHUNK:  # a long run: filled for itself (a copy costs as much)
            filled = np.zeros((sc.n_steps + 2, self.plan.ncols), order="F")
            if feed is None:
                _fill(filled, sc, self.plan)
            else:  # beside the loop (engine/feed.py)
                feed.reference(self.plan, filled)
            return filled
        try:
            key = (sc.reference and sc.reference.signal, sc.duration)
            filled = self._filled.get(key)
        except TypeError:  # an unhashable reference (a CSV trajectory's arrays)
            key = filled = None
        if filled is None:
            filled = np.zeros((sc.n_steps + 2, self.plan.ncols), order="F")
            _fill(filled, sc, self.plan)
            if key is not None:
                if len(self._filled) > 32:
                    self._filled.clear()
                filled.flags.writeable = False
                self._filled[key] = filled
        return filled.copy(order="F")


def _carried(plan, fmus):
    """Columns the loop writes at row 2 (a state offset) and reads at row 1 (loopgen.Cells)."""
    reads, writes = set(), set()
    for fm in fmus:
        if fm.kind == "PmpDaq":  # no loop lines: its outputs are in the buffer before the loop
            continue
        reads.update((1 + x.offset, plan.nodes[x.node].col) for x in plan.inputs[fm.j])
        for var in OUTPUTS[fm.kind]:
            full = f"{fm.spec.name}.{var}"
            try:
                writes.add((1 + plan.node(full).offset, plan.column(full)[0]))
            except KeyError:
                continue
    return {c for r, c in writes if r == 2 and (1, c) in reads and (1, c) not in writes}


_layouts = {}


def _prepare(sc, record, feed=None):
    """(layout, kernel arguments, buffer, scenario as recorded, its _Fmu objects) of one run; with
    a Feed, a long run's noise and reference are left to it."""
    if record not in ("all", "metrics"):
        raise ValueError(f"record={record!r}: accepted are 'all' and 'metrics'")
    key = _structure(sc)
    why = unsupported(sc, key)
    if why is not None:
        raise ValueError(f"{sc.source}: the fast engine cannot run it: {why}")
    rec_sc = sc if record == "all" else dataclasses.replace(sc, record=())
    fmus = [_Fmu(j, f, sc, feed) for j, f in enumerate(sc.fmus)]
    lkey = (key, record, tuple((fm.kind, len(fm.args), fm.mode) for fm in fmus))
    lay = _layouts.get(lkey)
    if lay is None:
        if len(_layouts) > 64:
            _layouts.clear()
        lay = _layouts[lkey] = _Layout(sc, rec_sc, fmus)
    memory.check_run(sc.n_steps, lay.plan.ncols, sc.source)  # before, not at the OOM killer
    buf = lay.buffer(sc, feed)
    args = []
    for fm, cells in zip(fmus, lay.cells):
        args.extend(fm.args)
        if fm.kind == "PmpDaq":
            fm.prefill(buf, lay.plan, sc.n_steps)
        for var, row, col in cells:
            buf[row, col] = fm.initial[var]
    return lay, args, buf, rec_sc, fmus


def build(sc, record="all"):
    """(loop, args, buf, plan, scenario as recorded): everything of a run but the stepping."""
    lay, args, buf, rec_sc, _ = _prepare(sc, record)
    return lay.loop, args, buf, lay.plan, rec_sc


def run(sc, record="all", progress=None, **_):
    """Run the scenario; returns a cosim.Result (metadata engine = "fast"). Ctrl-C or SIGTERM
    stops it between chunks, as the master (cosim.master.SignalTrap): the KeyboardInterrupt
    (cosim.Interrupted for a trapped signal) carries the samples so far in `.result`, marked
    incomplete."""
    try:
        return _run(sc, record)
    except loopgen.Replay:  # the native loop raised: again from the start on numba's dispatcher
        return _run(sc, record)


def _run(sc, record):
    started = time.perf_counter()
    # a long run's noise and reference are drawn by a thread beside the loop (engine/feed.py),
    # its rows those of the buffer (N + 2) and of the noise (N + 2 samples)
    feed = Feed(sc.n_steps + 2) if sc.n_steps > FEED_STEPS and CORES > 1 else None
    try:
        lay, args, buf, rec_sc, _ = _prepare(sc, record, feed)
        if feed is not None:
            feed.start()
        k, loop_wall, stopped, error = _step(sc, lay, args, buf, feed)
    finally:
        if feed is not None:
            feed.close()
    wall = time.perf_counter() - started
    # record="metrics": the samples the bounds need and a brief metadata (a sweep makes thousands)
    res = Result.from_run(rec_sc, lay.plan, buf, k, complete=stopped is None, stopped=stopped,
                          wall=wall, loop_wall=loop_wall, brief=record == "metrics")
    res.metadata["engine"] = "fast"
    res.metadata["record"] = record
    if error is not None:  # worded as the master's (cosim.master.Master.run)
        error.args = (f"{getattr(error, 'what', 'interrupted')} at t = {k * sc.step_size:.4g} s: "
                      f"{k} of {sc.n_steps} samples recorded",)
        error.result = res
        raise error
    return res


def _step(sc, lay, args, buf, feed):
    """(samples done, s in the loop's calls, the signal that stopped it or None, its
    KeyboardInterrupt) of stepping the run's buffer to the end or to Ctrl-C / SIGTERM."""
    loop, N, k, waited = lay.loop, sc.n_steps, 0, 0.0
    if not lay.warm:  # compile (or load) for these argument types outside the timing
        loop(buf, 0, 0, *args)
        lay.warm = True
    t0 = time.perf_counter()
    error = None
    # the trap (a no-op outside the main thread: a sweep's workers) costs ~15 us in it, and a
    # run of one chunk (<= 10 ms) has no point between chunks to stop at: it goes without
    trap = SignalTrap() if N > loopgen.CHUNK else None
    with trap or contextlib.nullcontext():
        try:
            while k < N:
                k1 = min(N, k + loopgen.CHUNK)
                if feed is not None:  # its rows through k1 + 1: r[k1], noise[k1], held inputs
                    waited += feed.wait(k1 + 2)
                k = loop(buf, k, k1, *args)
                if trap is not None:
                    trap.raise_if_caught()
            if feed is not None:
                waited += feed.wait(N + 2)  # the recording's last rows
        except KeyboardInterrupt as e:
            error = e
    stopped = None if error is None else getattr(error, "signame", "KeyboardInterrupt")
    return k, time.perf_counter() - t0 - waited, stopped, error
