"""The table rows of a stepped sub-batch of runs (engine/batch.py): each [expect]'s metrics over
the runs' buffers at once, and the rows built a column at a time, each the row of
engine.sweep.run_one to the bit (docs/scale.md, "Batched runs").

- max and min are exact in any order; the mean of e^2 is numpy's over each run's contiguous
  samples, which reduces them pairwise as it does for one run (tests/engine/test_batch.py);
- a row has run_one's keys in its order (index, the run's values, controller, engine, the
  metric columns, passed, shortfalls, error, wall_s) and its types (Python floats, ints, bools,
  str); a bound's shortfall is cosim.Shortfall's text.
"""
from __future__ import annotations

import itertools

import numba
import numpy as np

from cosim.results import Shortfall

from . import scratch


class Unfigured(Exception):
    """No figures for these runs here (engine.batch.Unbatched says why)."""


def figures(batch, bufs):
    """[(max_percent, rms_um, max_abs_um)] of each [expect], each an array over the runs, as
    Result.metrics_for gives them."""
    sc, plan, n = batch.sc, batch.lay.plan, batch.sc.n_steps

    def signal(name):
        col, off = plan.column(name)
        return bufs[:, 1 + off:1 + off + n, col]

    out = []
    for x in sc.expect:
        desired = x.desired
        if desired is None and sc.reference is not None and x.error is None:
            desired = sc.reference.name
        k0 = int(round(sc.skip_seconds(x) / sc.step_size))
        if n - k0 <= 0:
            raise Unfigured("nothing left after the skip")
        d = signal(x.error if x.error is not None else desired)[:, k0:]
        a = d if x.error is not None else signal(x.actual)[:, k0:]
        r = signal(x.span or desired or (sc.reference.name if sc.reference else None))[:, k0:]
        R = len(bufs)
        squares = scratch.array(("squares", x.index), d.shape)[0]
        span, mabs = np.empty(R), np.empty(R)
        _errors(d, a, x.error is None, r, squares, span, mabs)
        if not np.all(span > 0.0):
            raise Unfigured("a reference without span")
        rms = np.sqrt(np.mean(squares, axis=1))  # numpy's pairwise sum of each run's row
        out.append((100.0 * mabs / span, rms, mabs))
    return out


@numba.njit(cache=True, nogil=True)
def _errors(d, a, subtract, r, squares, span, mabs):
    """Of each run i: e = d[i] - a[i] (d[i] if not subtract), squares[i] = e * e, mabs[i] =
    max |e| and span[i] = max r[i] - min r[i], NaN if a NaN is among them (as numpy's max and
    min: exact in any order)."""
    for i in range(d.shape[0]):
        hi = lo = r[i, 0]
        nan = False
        for j in range(r.shape[1]):
            v = r[i, j]
            if v > hi:
                hi = v
            elif v < lo:
                lo = v
            nan |= v != v
        span[i] = np.nan if nan else hi - lo
        m = 0.0
        nan = False
        for j in range(d.shape[1]):
            e = d[i, j] - a[i, j] if subtract else d[i, j]
            squares[i, j] = e * e
            v = abs(e)
            if v > m:
                m = v
            nan |= e != e
        mabs[i] = np.nan if nan else m


def rows(batch, runs, figured, metrics, wall):
    """Each run's row, as run_one makes it: the metric columns in [expect]'s order, then the
    bounds missed (cosim.Shortfall's text, in [expect]'s order and each one's bounds')."""
    sc, R = batch.sc, len(runs)
    many = len(sc.expect) > 1
    names = ["index", *batch.keys, "controller", "engine"]
    columns = [[r.index for r in runs], *([r.values[k] for r in runs] for k in batch.keys),
               itertools.repeat(batch.label), itertools.repeat("fast")]
    missed = []  # (where, bound, values, label, the runs that miss it)
    for x, (mx, rms, mabs) in zip(sc.expect, figured):
        got = {"max_percent": mx, "rms_um": rms, "max_abs_um": mabs}
        for name in metrics:
            names.append(f"expect[{x.index}].{name}" if many else name)
            columns.append(got[name].tolist())
        where = f"expect[{x.index}]" if many else "expect"
        for key, bound in x.bounds().items():
            miss = ~(got[key] <= bound)  # NaN fails
            if miss.any():
                missed.append((f"{where}.{key}", bound, got[key].tolist(),
                               f"e = {x.label()}", miss))
    failed = np.zeros(R, dtype=bool)
    for *_, miss in missed:
        failed |= miss
    shortfalls = [""] * R
    for i in np.flatnonzero(failed).tolist():
        shortfalls[i] = "; ".join(str(Shortfall(sc.source, where, col[i], bound, label))
                                  for where, bound, col, label, miss in missed if miss[i])
    names += ["passed", "shortfalls", "error", "wall_s"]
    columns += [(~failed).tolist(), shortfalls, itertools.repeat(""), itertools.repeat(wall)]
    return [dict(zip(names, row)) for row in zip(*columns)]
