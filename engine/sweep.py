"""Parameter sweeps and Monte Carlo studies of one scenario, fanned out on Dask (docs/scale.md).

The runs and their values come from engine/sweep_plan.py (`plan`, `parse_grid`, `parse_vary`,
`spread`: re-exported here). This module runs them: a run's table row (`run_one`), a task's runs
(`run_batch`, fast runs batched by engine/batch.py; `warm`, a worker's first task), the Dask
client (engine/cluster.py's `client`, `probe_scheduler`, `Starting`: re-exported) and the
tasks' fan-out and collection (`batches`, `execute`, `collect`; `Task`, `Rows` cross the
scheduler as one pickle each). A failing run, or a task lost as a whole, is a row with its error;
the table is the same whatever the number of workers or the order they finish in.
"""
from __future__ import annotations

import contextlib
import functools
import gc
import math
import time

from cosim.cli import apply_overrides
from engine.cluster import (  # noqa: F401 - re-exported: engine.sweep is the sweep's API
    CONNECT_WAIT, WORKER_WAIT, Starting, client, probe_scheduler)
from engine.engines import run_with
from engine.sweep_plan import (  # noqa: F401 - re-exported: engine.sweep is the sweep's API
    COMPILED_DRAWS, Grid, Run, Vary, noise_fmus, parse_grid, parse_vary, plan, spread)
from fmus.pmp_model import MODE_NAMES

METRICS = ("max_percent", "rms_um", "max_abs_um")
DEFAULT_METRICS = ("max_percent", "rms_um")


def controller_label(sc):
    """The controller's name when an FMU has an Integer `mode` parameter (PmpController)."""
    for f in sc.fmus:
        v = f.model.variables.get("mode")
        if v is not None and v.causality == "parameter" and v.type == "Integer":
            return MODE_NAMES.get(int(f.parameters.get("mode", v.start)), str(v.start))
    return ""


def metric_columns(sc, metrics):
    """Column names: `rms_um` for one [expect], `expect[j].rms_um` for several."""
    if len(sc.expect) <= 1:
        return list(metrics)
    return [f"expect[{x.index}].{m}" for x in sc.expect for m in metrics]


def run_one(sc, run, engine, metrics):
    """One table row: values, controller, metrics, pass/fail, error, wall time. A failing run is
    a row with its error, never an exception."""
    t0 = time.perf_counter()
    row = _blank_row(sc, run, engine, metrics)
    try:
        variant = apply_overrides(sc, run.values)
        row["controller"] = controller_label(variant)
        res, row["engine"] = run_with(variant, engine, record="metrics")
        if not variant.expect:
            raise ValueError(f"{sc.source}: no [expect]: the sweep's metrics need one")
        # check() asks for the same figures of each [expect] again: computed once
        res.metrics = functools.lru_cache(maxsize=None)(res.metrics)
        for x in variant.expect:
            m = res.metrics_for(x)
            for name in metrics:
                key = name if len(variant.expect) <= 1 else f"expect[{x.index}].{name}"
                row[key] = float(getattr(m, name))
        found = res.check()
        del res.metrics  # the cache refers to res: no reference cycle left behind
        row["passed"] = not found
        row["shortfalls"] = "; ".join(str(s) for s in found)
    except Exception as e:  # noqa: BLE001 - any failure is the run's result, reported in its row
        row["error"] = _error_text(e)
    row["wall_s"] = time.perf_counter() - t0
    return row


def _blank_row(sc, run, engine, metrics):
    """A run's row before it runs: its values, no metrics (NaN), not passed, no error."""
    row = {"index": run.index, **run.values, "controller": "", "engine": engine}
    row.update({c: math.nan for c in metric_columns(sc, metrics)})
    row.update(passed=False, shortfalls="", error="")
    return row


def _error_text(e):
    return (f"{type(e).__name__}: {e}".splitlines() or [type(e).__name__])[0]


def lost_error(e):
    """The error of each run of a task that returned no rows (its worker died, its result did
    not unpickle): such runs are rows that failed, the sweep goes on."""
    return f"task lost: {_error_text(e)}"


def lost_rows(sc, runs, engine, metrics, e):
    """The rows of a task that returned none, each with lost_error(e)."""
    rows = [_blank_row(sc, r, engine, metrics) for r in runs]
    for row in rows:
        row.update(error=lost_error(e), wall_s=math.nan)
    return rows


@contextlib.contextmanager
def no_cyclic_gc():
    """Python's cyclic garbage collector off for a batch of runs (as it was afterwards): a fast
    run leaves no reference cycles (a failed one's exception may: collected after the batch), and
    each full collection walks every object of a process that holds numba, scipy and Dask, about
    50 ms every few hundred runs (a 1,000-run batch: 0.30 -> 0.26 ms a run). Reference counting
    still frees each run's objects."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


def engine_used(sc, engine):
    """The engine a sweep's runs use: "fast" is "fmu" for a scenario the fast engine does not run
    (engines.run_with falls back, with its notice)."""
    if engine == "fast":
        from engine import fast  # why: as in engines.run_with (numba loads only to run a loop)
        if fast.unsupported(sc) is not None:
            return "fmu"
    return engine


def run_batch(sc, runs, engine, metrics):
    """Several runs in one task (fewer scheduler round trips for millisecond runs); fast runs
    without the cyclic GC (the master's FMU instances may leave cycles to collect), those that
    differ in FMU parameters only in one compiled call a sub-batch (engine/batch.py)."""
    fast = engine_used(sc, engine) == "fast"
    with no_cyclic_gc() if fast else contextlib.nullcontext():
        if fast and runs:
            return batched(sc, runs, metrics)
        return [run_one(sc, r, engine, metrics) for r in runs]


def batched(sc, runs, metrics):
    """The rows of fast runs, batched where engine.batch can (else each by run_one: the same
    row, to the bit, either way)."""
    from engine import batch  # why: engine.batch imports engine.fast (numba) as run_with does
    try:
        b = batch.Batch(sc, runs)
        b.label = controller_label(sc)
    except Exception:  # noqa: BLE001 - not batchable (Unbatched) or refused: run_one says why
        return [run_one(sc, r, "fast", metrics) for r in runs]
    todo, columns, refused = b.columns(runs)
    rows = {r.index: run_one(sc, r, "fast", metrics) for r in refused}  # each with its message
    try:
        b.check(columns)
    except batch.Unbatched:  # a constructor may refuse one of them: each says so in its row
        rows.update((r.index, run_one(sc, r, "fast", metrics)) for r in todo)
        todo = []
    for part in batch.sub_batches(b, len(todo)):
        try:
            got = batch.step(b, todo[part], {k: c[part] for k, c in columns.items()}, metrics)
        except batch.Unbatched:
            got = [run_one(sc, r, "fast", metrics) for r in todo[part]]
        rows.update((row["index"], row) for row in got)
    return [rows[r.index] for r in runs]


class Task:
    """A task's runs, opaque to Dask: `submit` walks a list argument element by element for
    futures in it (1 s of the client's time for a 20,000-run sweep)."""
    __slots__ = ("runs",)

    def __init__(self, runs):
        self.runs = runs

    def __reduce__(self):
        return Task, (self.runs,)


class Rows:
    """A task's rows on their way back, one pickle (Dask serialised a list of row dicts element
    by element: 50 us a row of the worker's time)."""
    __slots__ = ("rows",)

    def __init__(self, rows):
        self.rows = rows

    def __reduce__(self):
        return Rows, (self.rows,)


def run_task(sc, task, engine, metrics):
    """run_batch of a Task (a worker's call), its rows as Rows."""
    return Rows(run_batch(sc, task.runs, engine, metrics))


def warm(sc, engine):
    """A worker's first task, sent while the client still plans (engine.cluster.Starting): one
    nominal run of a fast sweep through run_batch, so that numba and the batched loop are loaded
    (~0.7 s in a fresh worker) before the sweep's tasks come. Its row is dropped. A run of more
    than one compiled chunk (a long scenario) is not worth it: nothing is run."""
    from engine import loopgen  # why: as engine_used (numba loads only where fast runs do)
    if engine_used(sc, engine) == "fast" and sc.n_steps <= loopgen.CHUNK:
        run_batch(sc, [Run(-1, {})], "fast", DEFAULT_METRICS)


# runs a task at most, by engine: a batched fast run is about 0.05 ms (engine/batch.py) and a
# task's round trip through the scheduler a few, so fast tasks are large; an FMU run is 0.1-1 s,
# and a task in flight when Ctrl-C comes is lost, so those stay small
MAX_BATCH = {"fast": 2000, "fmu": 25}


def batches(runs, workers, engine="fast"):
    """The runs cut into tasks: about 4 per worker (so that they finish close together), at most
    MAX_BATCH[engine] runs each (the progress bar moves and an interruption loses little)."""
    size = max(1, min(MAX_BATCH.get(engine, 25), math.ceil(len(runs) / max(1, 4 * workers))))
    return [runs[i:i + size] for i in range(0, len(runs), size)]


def execute(client, sc, runs, engine="fast", metrics=DEFAULT_METRICS, progress=None):
    """Run every run on the client's cluster; returns (rows sorted by index, complete, reason).

    Ctrl-C (KeyboardInterrupt) stops it: the rows finished so far come back with complete False.
    A task that fails as a whole (its worker died) gives its runs as rows with the error.
    `progress(done, total, failed)` is called as rows arrive."""
    nworkers = max(1, len(client.scheduler_info().get("workers", {})))
    # hash=False: a key of its own per call; with the content hash, a second execute on the same
    # client scattered the same key while the first call's release of it was under way, and the
    # scheduler dropped the data under the new tasks ("lost dependencies")
    base = client.scatter(sc, broadcast=True, hash=False)
    used = engine_used(sc, engine)
    futures = {client.submit(run_task, base, Task(b), engine, tuple(metrics), pure=False): b
               for b in batches(runs, nworkers, used)}
    rows, reason = collect(client, futures, len(runs),
                           lambda batch, e: lost_rows(sc, batch, used, metrics, e), progress)
    rows.sort(key=lambda r: r["index"])
    return rows, reason is None, reason


def collect(client, futures, total, lost, progress=None):
    """(rows, reason) of Dask tasks ({future: its runs}, each returning a list of rows, or Rows:
    run_task's) as they complete; reason is None when every task came back. A task that fails
    as a whole gives lost(its runs, exception) instead. Ctrl-C cancels the rest and keeps the
    rows so far. `progress(done, total, failed)` is called as rows arrive."""
    from dask.distributed import as_completed  # why: dask is needed only where a sweep runs
    rows, failed, reason = [], 0, None
    try:
        for fut in as_completed(list(futures)):
            try:
                got = fut.result()
                got = got.rows if isinstance(got, Rows) else got
            except Exception as e:  # noqa: BLE001 - a lost task's runs are rows, not a crash
                got = lost(futures[fut], e)
            rows.extend(got)
            failed += sum(1 for r in got if r["error"])
            if progress is not None:
                progress(len(rows), total, failed)
    except KeyboardInterrupt as e:  # Ctrl-C, or SIGTERM (cosim.master.Interrupted names it)
        what = getattr(e, "signame", "SIGINT")
        reason = f"{'interrupted' if what == 'SIGINT' else what}: {len(rows)} of {total} runs finished"
        client.cancel(list(futures))
    return rows, reason
