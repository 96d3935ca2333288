"""Warnings before a run about values outside what the FMUs declare they accept.

The master knows no platform: the rules come from data. Here: each FMU variable's `min`/`max` in
its model description (FMI 2.0 sec. 2.2.7), checked against the scenario's parameter values and
against the span of the reference on every input it drives. Layers above add their own checks to
HOOKS (a callable `(scenario) -> [message, ...]`, e.g. a loop-stability check on a nominal model).
"""
from __future__ import annotations

import logging
import weakref

import numpy as np

log = logging.getLogger("cosim.ranges")

HOOKS: list = []


def range_warnings(sc) -> list[str]:
    """One line per value outside a declared range, then whatever HOOKS say."""
    out = []
    for f in sc.fmus:
        for var, value in f.parameters.items():
            v = f.model.variables.get(var)
            if v is None or isinstance(value, (bool, str)):
                continue
            if _outside(value, value, v):
                out.append(f"{sc.source}: {f.name}.{var} = {value:g} is outside the range "
                           f"{_range(v)} that {f.model.model_name} declares")
    if sc.reference is not None:
        out.extend(_reference_warnings(sc))
    out.extend(loop_warnings(sc))
    for hook in HOOKS:
        out.extend(hook(sc))
    return out


def _reference_warnings(sc):
    ref = sc.reference
    targets = [(t, False) for t in ref.targets] + [(t, True) for t in ref.ahead]
    declared = []
    for target, _ in targets:
        fname, var = target.split(".", 1)
        v = sc.fmu(fname).model.variables[var]
        if v.min is not None or v.max is not None:
            declared.append((target, v))
    if not declared:
        return []
    with np.errstate(over="ignore", invalid="ignore"):  # an overflow: the plan refuses it
        r = ref.signal.sample(sc.n_steps + 1, sc.step_size, sc.duration)
    lo, hi = float(np.nanmin(r)), float(np.nanmax(r))
    return [f"{sc.source}: reference {ref.name} spans {lo:g}..{hi:g}, outside the range "
            f"{_range(v)} of {target}" for target, v in declared if _outside(lo, hi, v)]


def loop_warnings(sc) -> list[str]:
    """One line per algebraic loop: feedthrough outputs (each computed from an input of the same
    step, ModelStructure dependencies and output_timing) connected round in a cycle. A master
    without an iteration breaks it by giving one input of the loop the value of the step before
    (a one-step delay): the run goes on, the line names the loop."""
    def depends(f, out, inp):
        deps = f.model.dependencies.get(out)
        return deps is None or inp in deps
    feed = {}  # feedthrough output -> the feedthrough outputs its connections feed in one step
    for c in sc.connections:
        fname, inp = c.target.split(".", 1)
        f = sc.fmu(fname)
        feed.setdefault(c.source, []).extend(
            f"{fname}.{v.name}" for v in f.model.variables.values()
            if v.causality == "output" and f.output_row_offset(v.name) == 0
            and depends(f, v.name, inp))
    src = {c.source for c in sc.connections}
    sfmu, sout = zip(*(s.split(".", 1) for s in src)) if src else ((), ())
    nodes = [n for n, f, o in zip(src, sfmu, sout) if sc.fmu(f).output_row_offset(o) == 0]
    out, seen = [], set()
    for start in sorted(nodes):
        cycle = _cycle(start, feed)
        if cycle and frozenset(cycle) not in seen:
            seen.add(frozenset(cycle))
            out.append(f"{sc.source}: algebraic loop {' -> '.join([*cycle, cycle[0]])}: each of "
                       "these outputs depends on its input within the same step (feedthrough), "
                       "so the master breaks the loop by reading one of them a step late (a "
                       "one-step delay); set output_timing = \"state\" on one of them if that "
                       "is what the model means, or remove the feedthrough")
    return out


def _cycle(start, feed):
    """The shortest cycle of outputs through `start` (breadth first), or None."""
    paths, visited = [[start]], {start}
    while paths:
        nxt = []
        for path in paths:
            for n in feed.get(path[-1], ()):
                if n == start:
                    return path
                if n not in visited:
                    visited.add(n)
                    nxt.append([*path, n])
        paths = nxt
    return None


def _outside(lo, hi, v):
    return (v.min is not None and lo < v.min) or (v.max is not None and hi > v.max)


def _range(v):
    lo = "-inf" if v.min is None else f"{v.min:g}"
    return f"{lo}..{'inf' if v.max is None else f'{v.max:g}'}"


_warned: set = set()
_last = (lambda: None, [])  # (weak reference to the scenario last asked about, its warnings)


def warn(sc):
    """Log every range warning (logger cosim.ranges) not logged before in this process (a sweep
    would repeat them); returns them. Computed once per scenario object: the CLI asks, then the
    master it runs asks about the same scenario (the hooks may simulate the loop)."""
    global _last
    ref, found = _last
    if ref() is not sc:
        found = range_warnings(sc)
        _last = (weakref.ref(sc), found)
    for w in found:
        if w not in _warned:
            _warned.add(w)
            log.warning("%s", w)
    return list(found)
