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

import functools
import itertools

import numba
import numpy as np

from cosim.results import Shortfall

from . import scratch


class Unfigured(Exception):
    """No figures for these runs here (engine.batch.Unbatched says why)."""


class Figures:
    """What the figures of a batch's [expect]s read, found once: each one's columns (desired,
    actual or the error; the span's) and skip. The span of a column the loop never writes (the
    reference) is every run's: numpy's max - min of the filled buffer's samples, once."""

    def __init__(self, batch):
        sc, plan, self.n = batch.sc, batch.lay.plan, batch.sc.n_steps
        # (index, error column, actual column or None, span column, k0, fixed span or None)
        self.expects = []
        for x in sc.expect:
            desired = x.desired
            if desired is None and sc.reference is not None and x.error is None:
                desired = sc.reference.name
            k0 = int(round(sc.skip_seconds(x) / sc.step_size))
            if self.n - k0 <= 0:
                raise Unfigured("nothing left after the skip")
            d = plan.column(x.error if x.error is not None else desired)
            a = None if x.error is not None else plan.column(x.actual)
            r = plan.column(x.span or desired or (sc.reference.name if sc.reference else None))
            span = None
            if r[0] not in batch.lay.written:
                col, off = r
                samples = batch.buf[1 + off + k0:1 + off + self.n, col]
                span = np.max(samples) - np.min(samples)
            self.expects.append((x.index, d, a, r, k0, span))

    def __call__(self, bufs):
        """[(max_percent, rms_um, max_abs_um)] of each [expect], each an array over the runs,
        as Result.metrics_for gives them."""
        n, R, out = self.n, len(bufs), []
        for index, (dc, do), a, (rc, ro), k0, fixed in self.expects:
            d = bufs[:, 1 + do + k0:1 + do + n, dc]
            squares = scratch.array(("squares", index), d.shape)[0]
            span, mabs = np.empty(R), np.empty(R)
            if fixed is not None:
                span[:] = fixed
            r = d if fixed is not None else bufs[:, 1 + ro + k0:1 + ro + n, rc]
            _errors(d, d if a is None else bufs[:, 1 + a[1] + k0:1 + a[1] + n, a[0]],
                    a is not None, r, fixed is None, squares, span, mabs)
            if not np.all(span > 0.0):
                raise Unfigured("a reference without span")
            rms = np.sqrt(np.mean(squares, axis=1))  # numpy's pairwise sum of each run's row
            out.append((100.0 * mabs / span, rms, mabs))
        return out


@numba.njit(cache=True, nogil=True)
def _errors(d, a, subtract, r, spans, squares, span, mabs):
    """Of each run i: e = d[i] - a[i] (d[i] if not subtract), squares[i] = e * e, mabs[i] =
    max |e| and (if spans) span[i] = max r[i] - min r[i], NaN if a NaN is among them (as
    numpy's max and min: exact in any order)."""
    for i in range(d.shape[0]):
        if spans:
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
    return list(map(_row_maker(tuple(names)), *columns))


@functools.lru_cache(maxsize=64)
def _row_maker(names):
    """The function of a row's values (in the order of `names`) that makes its dict: a dict
    display with the names as constant keys, made and sized at once (0.8 us a sweep row of
    11 keys against 1.7 us for dict(zip(names, values)))."""
    if not all(type(n) is str for n in names):
        return lambda *values: dict(zip(names, values))
    params = ", ".join(f"v{i}" for i in range(len(names)))
    items = ", ".join(f"{n!r}: v{i}" for i, n in enumerate(names))  # repr: a string literal
    return eval(f"lambda {params}: {{{items}}}", {})  # noqa: S307 - the text is made here
