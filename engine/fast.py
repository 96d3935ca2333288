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

import dataclasses
import functools
import inspect
import re
import time
from pathlib import Path

import numpy as np

from cosim import Plan, Result
from cosim.plan import Kind
from fmus.pmp_model import (DT, MRAC, PI_DEFAULT_THRESHOLDS, PI_DEFAULT_WEIGHTS, PID, Controller,
                            InverseBoucWen, LinearBlock, PrandtlIshlinskii, RBWPlant)
from fmus.pmp_model.plant import noise_samples
from fmus.pmp_model.recording import load_recording

from . import loopgen

INPUTS = {"PmpPlant": ("u",), "PmpController": ("r", "y", "r_next"), "PmpDaq": ()}
OUTPUTS = {"PmpPlant": ("y", "w"), "PmpController": ("u", "ym", "kc", "e"),
           "PmpDaq": ("u", "y", "t_data", "end_of_data")}
_INDEXED = re.compile(r"^(\w+)\[(\d+)\]$")


def unsupported(sc):
    """None if the fast engine runs this scenario, else the reason (one line)."""
    key = _structure(sc)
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
    unconnected inputs and the DAQ's file (a sweep's variants differ in other values only)."""
    inputs = {f.name: tuple(sorted((k, v) for k, v in f.parameters.items()
                                   if k in f.model.variables
                                   and f.model.variables[k].causality == "input"))
              for f in sc.fmus}
    return (sc.source, sc.text, sc.record, sc.expect, sc.algorithm, sc.connections, sc.step_size,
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


_TYPES = {"Integer": int, "String": str, "Boolean": bool}


def _parameters(model):
    """[(name, type)] of the model description's parameters, once per model."""
    key = id(model)
    if key not in _params_of or _params_of[key][0] is not model:
        _params_of[key] = (model, [(v.name, _TYPES.get(v.type, float), v.start)
                                   for v in model.variables.values()
                                   if v.causality == "parameter"])
    return _params_of[key][1]


_params_of = {}


def _values(f):
    """The FMU's parameter values: the scenario's, else the model description's start values;
    indexed names (pi_r[1] ...) become lists, as the FMU scripts pass them."""
    out, lists = {}, {}
    given = f.parameters
    for name, typ, start in _parameters(f.model):
        value = typ(given.get(name, start))
        m = _INDEXED.match(name) if "[" in name else None
        if m:
            lists.setdefault(m.group(1), {})[int(m.group(2))] = value
        else:
            out[name] = value
    out.update({k: [d[i] for i in sorted(d)] for k, d in lists.items()})
    return out


def _array(x):
    """Kernel arguments for numba: lists become float64 arrays; numbers and tuples stay."""
    return np.array(x, dtype=np.float64) if isinstance(x, list) else x


def _key(params):
    return tuple(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in params.items()))


@functools.lru_cache(maxsize=256)
def _model(kind, key):
    """(kernel arguments, initial outputs, noise seed or None) of a model made by the core's own
    constructor, memoised on its parameter values (a sweep or a tuning run makes the same plant
    or controller many times; each construction discretises G by scipy). Callers copy the state
    arrays before stepping."""
    params = {k: list(v) if isinstance(v, tuple) else v for k, v in key}
    if kind == "PmpPlant":
        m = RBWPlant.from_parameters(**params)
        args = getattr(m, "kernel_arguments", lambda: m._args)()
        seed = m.extras.noise_seed if m.extras.noise_std > 0.0 else None
        return [_array(a) for a in args], {"y": m.output(), "w": 0.0}, seed
    m = _controller(params)
    return [_array(a) for a in m.kernel_arguments()], \
        {"u": m.u, "e": m.e, "ym": m.ym, "kc": m.kc}, None


@functools.lru_cache(maxsize=64)
def _linear(fn, zeta, dt):
    """LinearBlock.second_order, memoised: its scipy discretisation costs a millisecond (tens
    under a busy BLAS thread pool) and a tuning run changes only the gains."""
    return LinearBlock.second_order(fn, zeta, dt)


_CONTROLLER_DEFAULTS = {k: v.default for k, v in
                        inspect.signature(Controller.from_parameters).parameters.items()}


def _controller(params):
    """Controller.from_parameters(**params), its blocks made by the same constructors in the same
    way, the linear block memoised (the tests check the samples against the FMU)."""
    p = {**_CONTROLLER_DEFAULTS, **params}
    unknown = set(params) - set(_CONTROLLER_DEFAULTS)
    if unknown:
        raise ValueError(f"unknown controller parameter(s) {sorted(unknown)}")
    dt = p["dt"]
    pi = PrandtlIshlinskii(p["pi_r"] if p["pi_r"] is not None else PI_DEFAULT_THRESHOLDS,
                           p["pi_w"] if p["pi_w"] is not None else PI_DEFAULT_WEIGHTS)
    return Controller(p["mode"], InverseBoucWen(p["d"], p["alpha"], p["beta"], p["gamma"]),
                      _linear(p["fn"], p["zeta"], dt).copy(), pi,
                      PID(p["kp"], p["ki"], p["kd"], p["tf"], p["pid_limit"], dt),
                      MRAC(p["mu"], p["km"], p["kc0"], p["kc_min"], p["kc_max"], dt=dt),
                      p["u_min"], p["u_max"], dt)


@functools.lru_cache(maxsize=64)
def _noise(seed, n):
    noise = np.ascontiguousarray(noise_samples(seed, 0, n), dtype=np.float64)
    return noise


class _Fmu:
    """One FMU of the scenario as kernel arguments, initial outputs and its lines of the loop."""

    def __init__(self, j, f, sc):
        self.j, self.spec, self.kind = j, f, f.model.model_name
        params = _values(f)
        self.args, self.initial = [], {}
        try:
            if self.kind == "PmpDaq":
                self.recording = load_recording(
                    params.get("file", ""), columns={c: params.get(f"column_{c}") for c in "tuy"},
                    dt=DT, check_input=False)
                return
            args, self.initial, seed = _model(self.kind, _key(params))
        except ValueError as e:
            raise ValueError(f"{sc.source}: {f.name} ({self.kind}): {e}") from None
        self.args = [a.copy() if isinstance(a, np.ndarray) else a for a in args]  # fresh state
        if self.kind == "PmpPlant":
            n = sc.n_steps + 2
            self.args.append(_noise(seed, n) if seed is not None else np.zeros(n))

    def lines(self, o, read, write):
        return _lines(self.kind, o, len(self.args), read, write)

    def prefill(self, buf, plan, n):
        """The DAQ's outputs: after step k it shows sample min(k + 1, last) of its recording."""
        rec = self.recording
        data = {"u": rec.u, "y": rec.y, "t_data": rec.t,
                "end_of_data": (np.arange(len(rec.t)) >= len(rec.t) - 1).astype(float)}
        idx = np.minimum(np.arange(1, n + 1), len(rec.t) - 1)
        for var in OUTPUTS["PmpDaq"]:
            name = f"{self.spec.name}.{var}"
            col, _ = plan.column(name)
            off = plan.nodes[col_node(plan, name)].offset
            buf[1 + off:1 + off + n, col] = data[var][idx]
            buf[1 if off else 0, col] = data[var][0]


def _lines(kind, o, nargs, read, write):
    """The loop lines of one FMU whose kernel arguments are a{o} .. a{o+nargs-1}; read(var) is
    the expression of an input, write(var, expr) the lines that store an output."""
    a = [f"a{o + i}" for i in range(nargs)]
    if kind == "PmpPlant":
        return [f"w = plant_step({', '.join(a[:7])}, {read('u')})", *write("w", "w"),
                *write("y", f"plant_measure({a[4]}, {a[5]}, {a[6]}, {a[7]}[k + 1])")]
    if kind == "PmpController":
        ins = ", ".join(read(v) for v in INPUTS[kind])
        return [f"u, e, ym, kc = controller_step({', '.join(a)}, {ins})",
                *[line for v in ("u", "e", "ym", "kc") for line in write(v, v)]]
    return []


def col_node(plan, name):
    """Index of the node that holds signal `name` (by its column)."""
    col, _ = plan.column(name)
    return next(i for i, nd in enumerate(plan.nodes) if nd.col == col)


def _reference(signal, n, h, duration):
    """Reference.sample, memoised for hashable references (a sweep samples the same one)."""
    try:
        return _reference_cached(signal, n, h, duration)
    except TypeError:  # unhashable (a CSV trajectory's arrays)
        return signal.sample(n, h, duration)


@functools.lru_cache(maxsize=32)
def _reference_cached(signal, n, h, duration):
    r = np.asarray(signal.sample(n, h, duration), dtype=float)
    r.flags.writeable = False
    return r


def _fill(buf, sc, plan):
    """Reference, r[k+1] and constant columns, as the master fills them."""
    N = sc.n_steps
    r = None
    if sc.reference is not None:
        r = _reference(sc.reference.signal, N + 1, sc.step_size, sc.duration)
        if not np.all(np.isfinite(r)):
            bad = int(np.argmax(~np.isfinite(r)))
            raise ValueError(f"{sc.source}: reference: not finite at t = {bad * sc.step_size:g} s")
    for n in plan.nodes:
        if n.kind == Kind.REF:
            buf[1:, n.col] = r
            buf[0, n.col] = r[0]
        elif n.kind == Kind.AHEAD:
            buf[1:N + 1, n.col] = r[1:]
            buf[N + 1, n.col] = r[N]
            buf[0, n.col] = r[0]
        elif n.kind == Kind.CONST:
            buf[:, n.col] = n.value


def build(sc, record="all"):
    """(loop, args, buf, plan, scenario as recorded): everything of a run but the stepping."""
    if record not in ("all", "metrics"):
        raise ValueError(f"record={record!r}: accepted are 'all' and 'metrics'")
    why = unsupported(sc)
    if why is not None:
        raise ValueError(f"{sc.source}: the fast engine cannot run it: {why}")
    rec_sc = sc if record == "all" else dataclasses.replace(sc, record=())
    plan = plan_of(rec_sc)
    N = sc.n_steps
    buf = np.zeros((N + 2, plan.ncols))
    _fill(buf, sc, plan)
    fmus = [_Fmu(j, f, sc) for j, f in enumerate(sc.fmus)]
    steps, args = [], []
    for fm in fmus:
        name = fm.spec.name
        inputs = {x.var: x for x in plan.inputs[fm.j]}

        def read(var, name=name, inputs=inputs):
            if var in inputs:
                x = inputs[var]
                return f"buf[k + {1 + x.offset}, {plan.nodes[x.node].col}]"
            return f"buf[k + 1, {plan.column(f'{name}.{var}')[0]}]"  # held at its value

        def write(var, expr, name=name):
            full = f"{name}.{var}"
            try:
                col, _ = plan.column(full)
            except KeyError:
                return []
            off = plan.nodes[col_node(plan, full)].offset
            return [f"buf[k + {1 + off}, {col}] = {expr}"]

        steps.append(fm.lines(len(args), read, write))
        args.extend(fm.args)
        if fm.kind == "PmpDaq":
            fm.prefill(buf, plan, N)
        for var, value in fm.initial.items():  # the outputs after initialisation
            col, _ = plan.column(f"{name}.{var}")
            off = plan.nodes[col_node(plan, f"{name}.{var}")].offset
            buf[1 if off else 0, col] = value
    loop = loopgen.compiled(loopgen.source(steps, len(args)))
    return loop, args, buf, plan, rec_sc


def run(sc, record="all", progress=None, **_):
    """Run the scenario; returns a cosim.Result (metadata engine = "fast"). Ctrl-C between chunks
    stops it with the samples so far in `.result` of the KeyboardInterrupt, marked incomplete."""
    started = time.perf_counter()
    loop, args, buf, plan, rec_sc = build(sc, record)
    N, k = sc.n_steps, 0
    loop(buf, 0, 0, *args)  # compile (or load) for these argument types outside the timing
    t0 = time.perf_counter()
    stopped = None
    try:
        while k < N:
            k = loop(buf, k, min(N, k + loopgen.CHUNK), *args)
    except KeyboardInterrupt:
        stopped = "KeyboardInterrupt"
    loop_wall = time.perf_counter() - t0
    wall = time.perf_counter() - started
    if record == "all":
        res = Result.from_run(rec_sc, plan, buf, k, complete=stopped is None, stopped=stopped,
                              guids={}, wall=wall, loop_wall=loop_wall, warnings=0)
    else:  # the samples the bounds need and a short metadata (a sweep makes thousands)
        names = rec_sc.recorded_names()
        data = np.empty((k, len(names)))
        for i, name in enumerate(names):
            col, off = plan.column(name)
            data[:, i] = buf[1 + off:1 + off + k, col]
        res = Result(rec_sc, names, data, {
            "scenario": sc.name, "scenario_file": sc.source, "complete": stopped is None,
            "stopped": stopped, "samples": k, "samples_planned": N, "wall_time_s": wall,
            "real_time_factor": k * sc.step_size / loop_wall if loop_wall > 0 else None,
            "signals": names}, complete=stopped is None)
    res.metadata["engine"] = "fast"
    res.metadata["record"] = record
    if stopped is not None:
        e = KeyboardInterrupt(f"interrupted at t = {k * sc.step_size:.4g} s: {k} of {N} "
                              "samples recorded")
        e.result = res
        raise e
    return res


# closed_loop's buffer columns: those cosim.Plan gives the tracking scenarios, so that both run
# one compiled loop (the generated text is the same)
_CL = ("r", "r_next", "y", "u", "ym", "kc", "e", "w")


def closed_loop(plant_params, controller_params, r, r_next=None):
    """`simulate_closed_loop` of the core, compiled: a plant made by RBWPlant.from_parameters and
    a controller made by Controller.from_parameters from these flat FMU-name parameters, in the
    same sampled-data order (controller reads y[k], plant holds u[k]); returns the same dict of
    arrays r, y, u, w, e, ym, kc (row k = sample k). For tuning without scenario files."""
    r = np.ascontiguousarray(r, dtype=np.float64)
    n = len(r)
    rn = np.append(r[1:], r[-1]) if r_next is None else np.asarray(r_next, dtype=np.float64)
    try:
        pargs, pinit, seed = _model("PmpPlant", _key(plant_params or {}))
        cargs, cinit, _ = _model("PmpController", _key(controller_params or {}))
    except ValueError as e:
        raise ValueError(f"closed loop: {e}") from None
    args = [a.copy() if isinstance(a, np.ndarray) else a for a in cargs + pargs]
    args.append(_noise(seed, n + 2) if seed is not None else np.zeros(n + 2))
    col = {name: i for i, name in enumerate(_CL)}
    buf = np.zeros((n + 2, len(_CL)))
    buf[1:n + 1, col["r"]], buf[1:n + 1, col["r_next"]] = r, rn
    buf[1, col["y"]] = pinit["y"]
    # the controller reads y[k] (row k + 1 after the plant's state offset) and r, r[k+1]; the
    # plant reads u[k] written this step: Gauss-Seidel, controller first (simulate_closed_loop)
    reads = {"r": "r", "y": "y", "r_next": "r_next", "u": "u"}
    offs = {"y": 1}

    def read(var):
        return f"buf[k + 1, {col[reads[var]]}]"

    def write(var, expr):
        return [f"buf[k + {1 + offs.get(var, 0)}, {col[var]}] = {expr}"]

    lines = _lines("PmpController", 0, len(cargs), read, write) + \
        _lines("PmpPlant", len(cargs), len(pargs) + 1, read, write)
    loop = loopgen.compiled(loopgen.source([lines], len(args)))
    loop(buf, 0, n, *args)
    out = {name: buf[1:n + 1, col[name]].copy() for name in _CL[2:]}
    out["r"] = r
    return out
