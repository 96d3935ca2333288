"""A sweep's runs of one topology in one compiled call (docs/scale.md, "Batched runs").

A sweep run of 0.06 s is 30 us of loop; made one by one (the scenario copied with its values,
the plant and controller built by the core's constructors, a Result, numpy's metrics) it cost
2-3 ms. Here the runs of a task that differ only in FMU parameter values share all of that:

- the model objects are built once, for the scenario as given (engine.fast's layout, kernel
  arguments and filled buffer); each varied parameter is found, by building the model again
  with a probe value, to enter the kernel arguments as itself at some places of the parameter
  tuples (`d` is bw_p[0], `noise_std` is p[10], ...). A run's arguments are then the nominal
  ones with its values written there: the very arguments its constructor would give. A value
  that does not enter so (G's fn and zeta are discretised, a mode changes the loop) keeps the
  runs one by one (engine.sweep.run_one), as does any run this module cannot give.
- the constructors' checks still hold: every corner of the box of the task's values is built
  by the constructor and must give the same mapping (the checks are ranges and orderings, so a
  box whose corners pass holds no run they refuse); a task whose corners fail runs one by one,
  so each failing run is its row with the constructor's message.
- the runs step in one compiled call over their own buffers (engine.loopgen.batch_source: each
  run the loop of the single run), sub-batches of SUB_BYTES of buffer, filled once a task when
  no run rereads a cell the last one left (loopgen.Cells.rereadable); the values go a column at
  a time, each run's noise row is drawn by engine/noise.py and its y[0] is the compiled
  plant_measure's, all runs of a sub-batch in one call each;
- the metrics of each [expect] over the runs' buffers at once and the rows a column at a time
  (engine/batch_rows.py), a bound's shortfall cosim.Shortfall's text.

So a row is the same, to the bit, whatever the batching and the number of workers
(tests/engine/test_batch.py checks it against run_one).
"""
from __future__ import annotations

import itertools
import time

import numpy as np

from cosim.errors import ScenarioError
from cosim.spec import typed_value

from . import batch_args, batch_rows, fast, models, scratch

SUB_BYTES = 4 << 20  # buffer bytes stepped per compiled call (the runs' buffers stay in cache)
MAX_CORNERS = 16  # 2^4: at most four varied values per FMU are checked at the box's corners
BATCHED = ("PmpPlant", "PmpController")


class Unbatched(Exception):
    """These runs go one by one (the reason, for tests and the docs)."""


def _flat(args):
    """{(arg, index or None): value} of the parameter tuples and numbers of kernel arguments."""
    out = {}
    for j, a in enumerate(args):
        if isinstance(a, tuple):
            out.update({(j, m): v for m, v in enumerate(a)})
        elif not isinstance(a, np.ndarray):
            out[(j, None)] = a
    return out


def _same_arrays(a, b):
    return all(np.array_equal(x, y) for x, y in zip(a, b) if isinstance(x, np.ndarray))


def _model(kind, values):
    return models.model(kind, models.key(values))


class _Varied:
    """One FMU's varied parameters: where each enters its kernel arguments (probed)."""

    def __init__(self, spec, names, offset):
        self.spec, self.kind, self.names, self.offset = spec, spec.model.model_name, names, offset
        if self.kind not in BATCHED:
            raise Unbatched(f"{spec.name} is {self.kind}")
        self.values = models.values(spec)
        if any(n not in self.values or isinstance(self.values[n], list) for n in names):
            raise Unbatched(f"{spec.name}: an indexed or unknown parameter")
        self.args, self.initial, self.seed = _model(self.kind, self.values)
        self.flat = _flat(self.args)
        self.where = {n: self._probe(n) for n in names if n != "noise_seed"}

    def _probe(self, name):
        """The places where `name` enters the arguments as itself."""
        nominal = self.values[name]
        if isinstance(nominal, bool) or not isinstance(nominal, (int, float)):
            raise Unbatched(f"{self.spec.name}.{name} is not a number")
        probe = type(nominal)(nominal * (1 + 2.0 ** -10) if nominal else 2.0 ** -10)
        if isinstance(nominal, int):
            probe = nominal + 1
        try:
            got = _model(self.kind, {**self.values, name: probe})
        except ValueError:
            raise Unbatched(f"{self.spec.name}.{name}: the probe value is refused") from None
        flat = _flat(got[0])
        places = [p for p, v in flat.items() if v != self.flat[p]]
        if not self._matches(got, {p: float(probe) for p in places}, name == "noise_std"):
            raise Unbatched(f"{self.spec.name}.{name} does not enter the arguments as itself")
        return places

    def _matches(self, got, placed, seed_free=False):
        """got (a model) is the nominal one with these places set, and the same noise seed."""
        flat = _flat(got[0])
        want = {**self.flat, **placed}
        return (flat.keys() == want.keys() and all(flat[p] == want[p] and
                                                   type(flat[p]) is type(want[p]) for p in flat)
                and _same_arrays(got[0], self.args) and got[1] == self.initial
                and (seed_free or got[2] == self.seed))

    def check_corners(self, table):
        """Build the model at every corner of the box of `table` ({name: values}); each must pass
        the constructor's checks and enter as probed."""
        box = [sorted({min(table[n]), max(table[n])}) for n in self.names]
        corners = list(itertools.product(*box))
        if len(corners) > MAX_CORNERS:
            raise Unbatched(f"{self.spec.name}: more than {MAX_CORNERS} corners to check")
        for corner in corners:
            values = dict(zip(self.names, corner))
            try:
                got = _model(self.kind, {**self.values, **values})
            except (ValueError, TypeError):
                raise Unbatched(f"{self.spec.name}: a corner is refused") from None
            placed = {p: float(values[n]) for n in self.where for p in self.where[n]}
            if not self._matches(got, placed, seed_free=True):
                raise Unbatched(f"{self.spec.name}: a corner does not enter as probed")


class Batch:
    """What the runs of one task share: the layout, the nominal arguments and buffer, the
    probed places of the varied values, the batched loop."""

    def __init__(self, sc, runs):
        if not sc.expect:
            raise Unbatched("no [expect]")
        if fast.unsupported(sc) is not None:
            raise Unbatched("not the fast engine's")
        keys = list(runs[0].values)
        if any(list(r.values) != keys for r in runs):
            raise Unbatched("the runs vary different names")
        self.sc, self.keys = sc, keys
        self.lay, self.args, self.buf, _, fmus = fast._prepare(sc, "metrics")
        by_fmu, offset = {}, {}
        # each key's type where typed_value's checks reduce to it (a parameter, not a constant)
        self._kinds = {}
        for fm, n in zip(fmus, itertools.accumulate([len(fm.args) for fm in fmus], initial=0)):
            offset[fm.spec.name] = n
        for key in keys:
            fname, _, var = key.partition(".")
            spec = sc.fmu(fname)  # KeyError for an unknown FMU: run_one says it
            v = spec.model.variables.get(var)
            if v is None or v.causality != "parameter" or var == "mode":
                raise Unbatched(f"{key}: not a parameter the runs can share a loop over")
            by_fmu.setdefault(fname, []).append(var)
            self._kinds[key] = v.type if v.variability != "constant" else None
        self.varied = [_Varied(sc.fmu(f), names, offset[f]) for f, names in by_fmu.items()]
        self.fmus = fmus
        self.plant = next((fm for fm in fmus if fm.kind == "PmpPlant"), None)
        # the plant's noise row: its last kernel argument (engine.fast's _lines)
        self.noise_arg = None if self.plant is None else \
            offset[self.plant.spec.name] + len(self.plant.args) - 1
        self.label = None
        self.loop_wall = 0.0  # s in the compiled calls (benchmarks/bench_engine.py)
        self.token = object()  # whose the thread's run buffers last were (engine/scratch.py)
        self.arguments = None  # the loop and its arguments (engine/batch_args.py), at step
        self.figures = None  # what the metrics read (engine/batch_rows.py), at step

    def typed(self, run):
        """The run's values as Scenario.with_parameters types them (ScenarioError if refused):
        a float for a Real, an int for an Integer, as typed_value gives them; any other value
        (of another type, an Integer beyond 32 bits) goes through typed_value for its message."""
        sc, kinds, out = self.sc, self._kinds, {}
        for k, v in run.values.items():
            kind, t = kinds.get(k), type(v)
            if kind == "Real" and t is float:
                out[k] = v
            elif kind == "Real" and t is int or kind == "Integer" and t is int \
                    and -2**31 <= v < 2**31:
                out[k] = float(v) if kind == "Real" else v
            else:
                out[k] = typed_value(sc.source, f"override {k}", sc.fmu(k.split(".", 1)[0]).model,
                                     k.split(".", 1)[1], v)
        return out

    def columns(self, runs):
        """(runs typed, {key: their typed values, in order}, runs refused): typed() of each run,
        a column at a time where every value of a key is already its type (a float for a Real,
        an int within 32 bits for an Integer: what typed() would give back unchanged)."""
        cols = {k: [r.values[k] for r in runs] for k in self.keys}
        if all(self._as_typed(k, col) for k, col in cols.items()):
            return runs, cols, []
        kept, refused, values = [], [], []
        for r in runs:
            try:
                values.append(self.typed(r))
                kept.append(r)
            except ScenarioError:  # this run's row carries the message (run_one)
                refused.append(r)
        return kept, {k: [v[k] for v in values] for k in self.keys}, refused

    def _as_typed(self, key, col):
        kind, types = self._kinds.get(key), set(map(type, col))
        if kind == "Real":
            return types <= {float}
        return kind == "Integer" and types <= {int} and \
            (not col or -2**31 <= min(col) and max(col) < 2**31)

    def check(self, columns):
        """Every varied FMU's corners over these runs' values ({key: column})."""
        for vr in self.varied:
            table = {n: columns[f"{vr.spec.name}.{n}"] for n in vr.names}
            if not all(np.isfinite(np.array(col, dtype=float)).all() for col in table.values()):
                raise Unbatched(f"{vr.spec.name}: a value is not finite")
            vr.check_corners(table)


def step(batch, runs, columns, metrics):
    """The rows of these runs (columns: {key: their typed values}) from one compiled call a
    sub-batch. Raises Unbatched if they cannot be given so."""
    t0 = time.perf_counter()
    R = len(runs)
    if batch.arguments is None:
        batch.arguments = batch_args.Arguments(batch)
    out = batch.arguments(columns, R)
    lay, base = batch.lay, batch.buf
    # the thread's buffers of the last sub-batch (engine/scratch.py: a fresh 4 MB block cost a
    # Dask worker 2 ms of page faults a sub-batch), filled again only when another batch had
    # them or a run may read a cell the last one left (loopgen.Cells.rereadable: a copy of the
    # filled buffer a run cost 3 us of 55)
    bufs, ours = scratch.array("bufs", (R, base.shape[1], base.shape[0]), batch.token)
    bufs = bufs.transpose(0, 2, 1)  # each run's buffer column-major, as engine.fast's
    if not (ours and lay.rereadable):
        bufs[:] = base
    batch.arguments.set_initial_y(out, bufs)
    t1 = time.perf_counter()
    batch.arguments.loop(bufs, batch.sc.n_steps, *out)
    batch.loop_wall += time.perf_counter() - t1
    try:
        if batch.figures is None:
            batch.figures = batch_rows.Figures(batch)
        figures = batch.figures(bufs)
    except batch_rows.Unfigured as e:
        raise Unbatched(str(e)) from None
    return batch_rows.rows(batch, runs, figures, metrics, (time.perf_counter() - t0) / R)


def sub_batches(batch, n):
    """Slices of n runs in calls of at most SUB_BYTES of buffer."""
    size = max(1, SUB_BYTES // (8 * batch.buf.size))
    return [slice(i, i + size) for i in range(0, n, size)]
