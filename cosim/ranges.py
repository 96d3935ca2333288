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
