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
  run the loop of the single run), sub-batches of SUB_BYTES of buffer;
- the metrics of each [expect] are numpy's over the runs' rows at once (max and min are exact
  in any order; the mean of e^2 reduces each row's contiguous samples pairwise, as it does for
  one run), and a bound's shortfall is cosim.Shortfall's text.

So a row is the same, to the bit, whatever the batching and the number of workers
(tests/engine/test_batch.py checks it against run_one).
"""
from __future__ import annotations

import itertools
import math
import time

import numpy as np

from cosim.results import Shortfall
from cosim.spec import typed_value
from fmus.pmp_model.plant import NOISE_BLOCK, noise_block, noise_samples, plant_measure

from . import fast, loopgen, models, noise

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
        self.label = None
        self.loop_wall = 0.0  # s in the compiled calls (benchmarks/bench_engine.py)
        self.bufs = None  # the sub-batches' run buffers (step)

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

    def check(self, values):
        """Every varied FMU's corners over these runs' values ([{key: value}])."""
        for vr in self.varied:
            table = {n: [v[f"{vr.spec.name}.{n}"] for v in values] for n in vr.names}
            if any(isinstance(x, float) and not math.isfinite(x) for col in table.values()
                   for x in col):
                raise Unbatched(f"{vr.spec.name}: a value is not finite")
            vr.check_corners(table)


def _stacks(batch, values):
    """(roles, arguments) of the batched loop for these runs' values."""
    R, n = len(values), batch.sc.n_steps
    roles, out = [], []
    placed = {}  # (global arg, index) -> column of values
    for vr in batch.varied:
        for name, places in vr.where.items():
            col = np.array([v[f"{vr.spec.name}.{name}"] for v in values], dtype=float)
            for j, m in places:
                placed[(vr.offset + j, m)] = col
    # every state array, parameter tuple and float a run's own (varied or not), so that one
    # compiled loop serves a topology whatever a sweep varies; ints (the mode) are shared
    for j, a in enumerate(batch.args):
        if isinstance(a, np.ndarray):
            roles.append("row")
            out.append(np.repeat(a[None], R, axis=0))
        elif isinstance(a, tuple):
            roles.append(len(a))
            rows = np.repeat(np.array(a, dtype=float)[None], R, axis=0)
            for m in range(len(a)):
                if (j, m) in placed:
                    rows[:, m] = placed[(j, m)]
            out.append(rows)
        elif isinstance(a, float):
            roles.append("row")
            out.append(placed[(j, None)].copy() if (j, None) in placed else np.full(R, a))
        else:
            roles.append("shared")
            out.append(a)
    if batch.plant is not None:
        _noise(batch, values, out, n)
    return roles, out


def _noise(batch, values, out, n):
    """The plant's noise rows (its last kernel argument): each run's seed and noise_std, drawn as
    RBWPlant draws them (engine.models._plant: none when noise_std is 0)."""
    pl = batch.plant
    j = batch.fmus.index(pl)
    start = sum(len(fm.args) for fm in batch.fmus[:j])
    base = models.values(pl.spec)
    rows = out[start + len(pl.args) - 1]
    first = []  # runs whose noise is block 0's first n + 2 samples: drawn in one compiled call
    std_key, seed_key = f"{pl.spec.name}.noise_std", f"{pl.spec.name}.noise_seed"
    std0, seed0 = base.get("noise_std", 0.0), base.get("noise_seed", 0)
    for i, v in enumerate(values):
        std = v.get(std_key, std0)
        seed = int(v.get(seed_key, seed0))
        if not std > 0.0:
            rows[i] = 0.0
        elif n + 2 <= NOISE_BLOCK and 0 <= seed < 2**32:  # noise.py's seeds: one uint32 word
            first.append((i, seed))
        elif n + 2 <= NOISE_BLOCK:  # noise_samples' first block without its concatenation
            rows[i] = noise_block(seed, 0, n + 2)
        else:
            rows[i] = noise_samples(seed, 0, n + 2)
    if first:
        index = np.array([i for i, _ in first])
        drawn = np.empty((len(first), n + 2))
        noise.standard_normal_rows(np.array([s for _, s in first], dtype=np.int64), drawn)
        rows[index] = drawn


def _initial_y(batch, roles, out, bufs):
    """The plant's y[0] of each run (models.initial_y of its own arguments and noise)."""
    pl = batch.plant
    if pl is None:
        return
    start = sum(len(fm.args) for fm in batch.fmus[:batch.fmus.index(pl)])
    cells = batch.lay.cells[batch.fmus.index(pl)]
    row, col = next((r, c) for var, r, c in cells if var == "y")
    z, s = pl.args[4], pl.args[5]
    p = out[start + 6]
    first = out[start + len(pl.args) - 1][:, 0].tolist()  # each run's first noise sample
    for i, pi in enumerate(p.tolist()):
        bufs[i, row, col] = plant_measure(z, s, tuple(pi), first[i])


def _figures(batch, bufs):
    """[{expect index: (max_percent, rms_um, max_abs_um)}] of each run, as Result.metrics_for."""
    sc, plan, n = batch.sc, batch.lay.plan, batch.sc.n_steps

    def signal(name):
        col, off = plan.column(name)
        return bufs[:, 1 + off:1 + off + n, col]

    out = []
    for x in sc.expect:
        desired = x.desired
        if desired is None and sc.reference is not None and x.error is None:
            desired = sc.reference.name
        e = signal(x.error) if x.error is not None else signal(desired) - signal(x.actual)
        scale = signal(x.span or desired or (sc.reference.name if sc.reference else None))
        k0 = int(round(sc.skip_seconds(x) / sc.step_size))
        if n - k0 <= 0:
            raise Unbatched("nothing left after the skip")
        e, r = np.ascontiguousarray(e[:, k0:]), scale[:, k0:]
        span = np.max(r, axis=1) - np.min(r, axis=1)
        if not np.all(span > 0.0):
            raise Unbatched("a reference without span")
        mabs = np.max(np.abs(e), axis=1)
        rms = np.sqrt(np.mean(e * e, axis=1))
        out.append((100.0 * mabs / span, rms, mabs))
    return out


def _rows(batch, runs, values, figures, metrics, wall):
    """Each run's row, as run_one makes it: the metric columns in [expect]'s order, then the
    bounds missed (cosim.Shortfall's text)."""
    sc = batch.sc
    many = len(sc.expect) > 1
    columns, bounds = [], []  # (row key, values), (where, bound, key, values, label)
    for x, (mx, rms, mabs) in zip(sc.expect, figures):
        got = {"max_percent": mx.tolist(), "rms_um": rms.tolist(), "max_abs_um": mabs.tolist()}
        columns += [(f"expect[{x.index}].{name}" if many else name, got[name]) for name in metrics]
        where = f"expect[{x.index}]" if many else "expect"
        bounds += [(f"{where}.{key}", bound, got[key], f"e = {x.label()}")
                   for key, bound in x.bounds().items()]
    rows = []
    for i, run in enumerate(runs):
        row = {"index": run.index, **run.values, "controller": batch.label, "engine": "fast"}
        for key, col in columns:
            row[key] = col[i]
        found = [Shortfall(sc.source, where, col[i], bound, label)
                 for where, bound, col, label in bounds if not (col[i] <= bound)]  # NaN fails
        row.update(passed=not found, shortfalls="; ".join(str(s) for s in found), error="",
                   wall_s=wall)
        rows.append(row)
    return rows


def step(batch, runs, values, metrics):
    """The rows of these runs (values: each one's typed values) from one compiled call a
    sub-batch. Raises Unbatched if they cannot be given so."""
    t0 = time.perf_counter()
    roles, out = _stacks(batch, values)
    lay = batch.lay
    loop = loopgen.compiled(loopgen.batch_source(lay.steps, lay.nargs, roles, lay.pre))
    base = batch.buf
    # one allocation for all sub-batches of the task: a fresh 4 MB block each time cost its page
    # faults (in a Dask worker, 2 ms a sub-batch: a tenth of its runs' time)
    if batch.bufs is None or batch.bufs.shape[0] < len(runs):
        batch.bufs = np.empty((len(runs), base.shape[1], base.shape[0])).transpose(0, 2, 1)
    bufs = batch.bufs[:len(runs)]
    bufs[:] = base
    _initial_y(batch, roles, out, bufs)
    t1 = time.perf_counter()
    loop(bufs, batch.sc.n_steps, *out)
    batch.loop_wall += time.perf_counter() - t1
    figures = _figures(batch, bufs)
    return _rows(batch, runs, values, figures, metrics, (time.perf_counter() - t0) / len(runs))


def sub_batches(batch, runs):
    """The runs cut into calls of at most SUB_BYTES of buffer."""
    size = max(1, SUB_BYTES // (8 * batch.buf.size))
    return [runs[i:i + size] for i in range(0, len(runs), size)]
