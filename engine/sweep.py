"""Parameter sweeps and Monte Carlo studies of one scenario, fanned out on Dask (docs/scale.md).

A sweep is a list of runs of one scenario, each with its own overrides (`cosim.cli.apply_overrides`:
`fmu.variable` through `Scenario.with_parameters`, `reference.param` through `with_reference`):

- grid: `NAME=START:STOP:N`, N values from START to STOP inclusive (numpy.linspace); several grids
  span their Cartesian product, the first one varying slowest;
- Monte Carlo: N draws per grid point of `NAME=normal(MEAN,SD)` or `NAME=uniform(LO,HI)`.

Determinism: run i draws from `numpy.random.SeedSequence(seed, spawn_key=(i,))`, first its varied
values in the order given, then the sensor-noise seed of every FMU that has a `noise_seed`
parameter (unless the sweep sets it). Runs are planned on the client, so the table is the same
whatever the number of workers or the order they finish in (only the wall time differs).
"""
from __future__ import annotations

import contextlib
import functools
import gc
import itertools
import logging
import math
import re
import socket
import struct
import time
from dataclasses import dataclass, field

import numpy as np

from cosim.cli import apply_overrides
from cosim.errors import ScenarioError
from engine.engines import run_with
from fmus.pmp_model import MODE_NAMES
from fmus.pmp_model._check import shown  # numpy scalars as numbers in messages

METRICS = ("max_percent", "rms_um", "max_abs_um")
DEFAULT_METRICS = ("max_percent", "rms_um")
WORKER_WAIT = 60.0  # s: how long a sweep waits for the first worker of an existing cluster
CONNECT_WAIT = 10.0  # s: how long an address may take to answer as a Dask scheduler
_NUM = r"\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*"
_GRID = re.compile(r"^\s*([A-Za-z_][\w.\[\]]*)\s*=" + _NUM + ":" + _NUM + r":\s*(\d+)\s*$")
_VARY = re.compile(r"^\s*([A-Za-z_][\w.\[\]]*)\s*=\s*(normal|uniform)\s*\(" + _NUM + ","
                   + _NUM + r"\)\s*$")


@dataclass(frozen=True)
class Grid:
    name: str
    values: tuple


@dataclass(frozen=True)
class Vary:
    """One varied value: normal(mean, sd) or uniform(lo, hi) (numpy.random.Generator)."""
    name: str
    dist: str
    a: float
    b: float

    def draw(self, rng):
        return float(rng.normal(self.a, self.b) if self.dist == "normal"
                     else rng.uniform(self.a, self.b))


def parse_grid(text) -> Grid:
    """`NAME=START:STOP:N` -> Grid; ValueError names the option and what is accepted."""
    m = _GRID.match(text)
    if not m:
        raise ValueError(f"--grid {text!r}: expected NAME=START:STOP:N, e.g. plant.d=1.0:1.2:5")
    n = int(m.group(4))
    if n < 1:
        raise ValueError(f"--grid {text!r}: N must be >= 1")
    values = np.linspace(float(m.group(2)), float(m.group(3)), n)
    return Grid(m.group(1), tuple(float(v) for v in values))


def parse_vary(text) -> Vary:
    """`NAME=normal(MEAN,SD)` or `NAME=uniform(LO,HI)` -> Vary."""
    m = _VARY.match(text)
    if not m:
        raise ValueError(f"--vary {text!r}: expected NAME=normal(MEAN,SD) or NAME=uniform(LO,HI)")
    name, dist, a, b = m.group(1), m.group(2), float(m.group(3)), float(m.group(4))
    if dist == "normal" and not b >= 0:
        raise ValueError(f"--vary {text!r}: SD must be >= 0")
    if dist == "uniform" and not a <= b:
        raise ValueError(f"--vary {text!r}: LO must be <= HI")
    return Vary(name, dist, a, b)


def spread(sc, names, fraction):
    """uniform(nominal*(1-f), nominal*(1+f)) for each `fmu.variable`: the nominal value is the
    scenario's (or the FMU's start value), so no default is written twice."""
    out = []
    for name in names:
        fname, _, var = str(name).partition(".")
        try:
            f = sc.fmu(fname)
            nominal = f.parameters.get(var, f.model.variables[var].start)
        except KeyError:
            raise ValueError(f"{name!r}: not a variable of {sc.source} (accepted: "
                             "fmu.variable, e.g. plant.d)") from None
        if not isinstance(nominal, (int, float)) or isinstance(nominal, bool):
            raise ValueError(f"{name!r}: {nominal!r} in {sc.source} is not a number to spread")
        lo, hi = sorted((nominal * (1 - fraction), nominal * (1 + fraction)))
        out.append(Vary(name, "uniform", lo, hi))
    return tuple(out)


def noise_fmus(sc):
    """FMUs with a `noise_seed` parameter: their seed comes from each run's seed sequence."""
    return tuple(f.name for f in sc.fmus if "noise_seed" in f.model.variables
                 and f.model.variables["noise_seed"].causality == "parameter")


@dataclass(frozen=True)
class Run:
    index: int
    values: dict = field(default_factory=dict)


def plan(sc, grids=(), monte_carlo=0, vary=(), seed=0) -> list:
    """Every run of the sweep with its values, typed for the scenario and checked before any work
    starts (a ScenarioError names the bad name or value)."""
    if not (isinstance(monte_carlo, int) and monte_carlo >= 0):
        raise ValueError(f"--monte-carlo {monte_carlo!r}: the number of draws, a whole number >= 0")
    if vary and not monte_carlo:
        raise ValueError("--vary needs --monte-carlo N (the number of draws)")
    names = [g.name for g in grids] + [v.name for v in vary]
    for n in names:
        if names.count(n) > 1:
            raise ValueError(f"{n}: given more than once in --grid/--vary")
    seeded = [f for f in noise_fmus(sc) if f"{f}.noise_seed" not in names]
    points = list(itertools.product(itertools.product(*[g.values for g in grids]),
                                    range(max(1, monte_carlo))))
    drawn = _draws(len(points), vary, len(seeded), seed)
    integer = {n for n in names if _integer(sc, n)}  # the values _typed checks
    runs = []
    for index, (point, _) in enumerate(points):
        if drawn is None:
            rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(index,)))
            varied = [v.draw(rng) for v in vary]
            seeds = [int(rng.integers(0, 2**31 - 1)) for _ in seeded]
        else:
            varied, seeds = drawn[0][index], drawn[1][index]
        values = dict(zip((g.name for g in grids), point))
        values.update(zip((v.name for v in vary), varied))
        values = {k: _typed(sc, k, v) if k in integer else v for k, v in values.items()}
        values.update({f"{f}.noise_seed": s for f, s in zip(seeded, seeds)})
        runs.append(Run(index, values))
    if runs:
        apply_overrides(sc, runs[0].values)  # names and types: fail before any work
    return runs


# from this many runs on, plan draws in one compiled call (engine/noise.py: the same numbers as
# each run's Generator, at about 0.3 us a run instead of 40-60 us; numba's import costs ~0.5 s)
COMPILED_DRAWS = 5000


def _draws(n, vary, n_seeds, seed):
    """([[value of each Vary]], [[noise seed]]) of runs 0 .. n - 1, as each run's
    default_rng(SeedSequence(seed, spawn_key=(i,))) draws them (Vary.draw, then integers(0,
    2**31 - 1) per seed), or None: then plan draws them run by run (few runs, or a seed beyond
    the compiled SeedSequence's one word)."""
    if n < COMPILED_DRAWS or not (vary or n_seeds) or not 0 <= seed < 2**32 or n >= 2**32:
        return None
    from engine import noise  # why: numba loads only for a large plan
    values = np.empty((n, len(vary)))
    seeds = np.empty((n, n_seeds), dtype=np.int64)
    noise.sweep_draws(seed, 0, np.array([v.dist == "normal" for v in vary], dtype=np.int64),
                      np.array([v.a for v in vary], dtype=float),
                      np.array([v.b for v in vary], dtype=float), n_seeds, values, seeds)
    return values.tolist(), seeds.tolist()


def _integer(sc, key):
    """Whether `fmu.variable` is an Integer variable of the scenario (unknown names: no; the
    override check names them)."""
    if key.startswith("reference.") or "." not in key:
        return False
    fname, var = key.split(".", 1)
    try:
        v = sc.fmu(fname).model.variables.get(var)
    except KeyError:
        return False
    return v is not None and v.type == "Integer"


def _typed(sc, key, value):
    """Integer variables take whole grid values (controller.mode=0:5:6); others stay floats."""
    if not _integer(sc, key):
        return value
    if not float(value).is_integer():
        raise ScenarioError(sc.source, f"sweep {key}", f"{shown(value)}: {key.split('.', 1)[1]} is "
                            "Integer: the grid must give whole numbers")
    return int(value)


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
    rows, todo = {}, []
    for r in runs:
        try:
            todo.append((r, b.typed(r)))
        except ScenarioError:  # this run's row carries the message
            rows[r.index] = run_one(sc, r, "fast", metrics)
    try:
        b.check([v for _, v in todo])
    except batch.Unbatched:  # a constructor may refuse one of them: each says so in its row
        todo, rows = [], {**rows, **{r.index: run_one(sc, r, "fast", metrics) for r, _ in todo}}
    for part in batch.sub_batches(b, todo):
        try:
            got = batch.step(b, [r for r, _ in part], [v for _, v in part], metrics)
        except batch.Unbatched:
            got = [run_one(sc, r, "fast", metrics) for r, _ in part]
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


@contextlib.contextmanager
def client(workers=None, scheduler=None, worker_wait=WORKER_WAIT, say=None):
    """A Dask client: the given scheduler address, or a LocalCluster of `workers` processes (one
    thread each: numba and the FMUs hold the GIL; the nanny gives each one BLAS thread).

    Every wait on a remote end is bounded: the address must answer as a Dask scheduler within
    CONNECT_WAIT s (probe_scheduler; a plain HTTP server there used to hang the client for ever),
    and a cluster with no worker is said so (`say`) and given up after `worker_wait` s."""
    from dask.distributed import Client, LocalCluster  # why: dask loads only where sweeps run
    if scheduler:
        probe_scheduler(scheduler)
        with Client(scheduler, timeout=f"{CONNECT_WAIT:g}s") as c:
            if not c.scheduler_info().get("workers") and say is not None:
                say(f"the scheduler at {scheduler} has no worker yet; waiting up to "
                    f"{worker_wait:g} s for one (--worker-wait)")
            try:  # a cluster without workers would leave the sweep waiting for ever
                c.wait_for_workers(1, timeout=worker_wait)
            except TimeoutError:
                raise TimeoutError(f"no worker joined the scheduler at {scheduler} within "
                                   f"{worker_wait:g} s (start one: dask worker {scheduler})") from None
            yield c
        return
    import dask  # why: as above
    kw = {"n_workers": workers} if workers else {}
    # loopback only (issue 20.4): the scheduler, the workers and the scheduler's HTTP server
    # (health, metrics: dashboard_address, a free port) listen on 127.0.0.1, not the network;
    # no worker profiler: its stack sampling every 10 ms costs a fast sweep run a quarter of its
    # time (0.40 -> 0.30 ms), for a dashboard view this cluster does not serve
    with dask.config.set({"distributed.worker.profile.enabled": False}), \
            LocalCluster(threads_per_worker=1, processes=True, host="127.0.0.1",
                         dashboard_address="127.0.0.1:0",
                         worker_dashboard_address=None, silence_logs=logging.ERROR, **kw) as lc, \
            Client(lc) as c:
        yield c


def probe_scheduler(address, timeout=None):
    """Raise OSError (one line) unless `address` (tcp://HOST:PORT) answers as a Dask scheduler
    within `timeout` s: a scheduler speaks first, a message of a few frames (8 bytes of length,
    8 of frame count); something else (an HTTP server waits for a request, SSH sends a banner)
    would leave dask's handshake waiting for ever. Other schemes (tls://) go to dask as given."""
    timeout = CONNECT_WAIT if timeout is None else timeout
    scheme, _, rest = str(address).rpartition("://")
    if scheme not in ("", "tcp"):
        return
    host, _, port = rest.rpartition(":")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout) as sock:
            sock.settimeout(timeout)
            head = b""
            while len(head) < 16:
                got = sock.recv(16 - len(head))
                if not got:
                    break
                head += got
    except ValueError:
        raise OSError(f"--scheduler {address}: expected tcp://HOST:PORT") from None
    except socket.timeout:
        raise OSError(f"--scheduler {address}: no Dask scheduler answered within {timeout:g} s "
                      "(something listens there but says nothing: not a Dask scheduler?)") from None
    except OSError as e:
        raise OSError(f"--scheduler {address}: cannot connect ({e.strerror or e})") from None
    total, frames = struct.unpack("<QQ", head) if len(head) == 16 else (0, 0)
    if not (16 < total < 1 << 24 and 1 <= frames <= 64):
        raise OSError(f"--scheduler {address}: not a Dask scheduler (it answered "
                      f"{head[:16]!r}); start one with: dask scheduler")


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
    """(rows, reason) of Dask tasks ({future: its runs}, each returning a list of rows) as they
    complete; reason is None when every task came back. A task that fails as a whole gives
    lost(its runs, exception) instead. Ctrl-C cancels the rest and keeps the rows so far.
    `progress(done, total, failed)` is called as rows arrive."""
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
