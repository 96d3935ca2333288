"""`pmp sweep SCENARIO`: a parameter grid and/or a Monte Carlo study of one scenario on Dask.

    pmp sweep scenarios/tracking/sine_100hz_ibw_mrac.toml --grid controller.mu=1:20:5 \\
        --grid plant.d=1.0:1.2:5 -o sweep/
    pmp sweep SCENARIO --monte-carlo 1000 --vary plant.d=normal(1.0988,0.05) --seed 7 \\
        --workers 2 -o mc/
    pmp sweep SCENARIO ... --scheduler tcp://10.0.0.5:8786     (an existing cluster, docs/scale.md)

Writes into -o DIR: runs.csv and runs.parquet (one row per run: the values, the controller, the
metrics of each [expect], passed, shortfalls, error, wall_s), summary.csv/.json (quantiles per
metric and controller), hist_<metric>.png (a histogram per controller) and, for a 2-D grid,
heatmap_<metric>.png, all one unit (engine/table.py). Ctrl-C or SIGTERM keeps the rows so far as
runs.incomplete.* with its figures *.incomplete.png (exit 130 / 143).
"""
from __future__ import annotations

import contextlib
import json
import math
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np

from cosim import Scenario
from cosim.cli import default_build_dir
from cosim.errors import ScenarioError
from cosim.master import Interrupted
from engine import montecarlo
from engine import sweep as sw
from engine import table
from fmus.pmp_model import MODE_LABELS as LABELS
from cosim.resultset import OutputError, SetLock
from fmus.pmp_model.files import StagedFiles, WriteError, check_output_dir


def add_sweep_parser(subparsers):
    p = subparsers.add_parser("sweep", help="a parameter grid / Monte Carlo study of one scenario "
                              "on Dask", description=__doc__.split("\n\n")[0])
    p.add_argument("scenario", help="scenario file (.toml) with an [expect]")
    p.add_argument("--grid", action="append", default=[], metavar="NAME=START:STOP:N",
                   help="N values from START to STOP (repeatable: the Cartesian product)")
    p.add_argument("--monte-carlo", type=int, default=0, metavar="N",
                   help="N random draws (per grid point) of the --vary values")
    p.add_argument("--vary", action="append", default=[], metavar="NAME=DIST",
                   help="NAME=normal(MEAN,SD) or NAME=uniform(LO,HI) (repeatable)")
    p.add_argument("--seed", type=int, default=0, help="the sweep's seed (default 0)")
    p.add_argument("--engine", choices=("fast", "fmu"), default="fast",
                   help="fast: the compiled closed loop (default); fmu: the co-simulation master")
    p.add_argument("--metric", action="append", choices=sw.METRICS, metavar="NAME",
                   help=f"metric of each [expect]: {', '.join(sw.METRICS)} (default "
                        f"{' and '.join(sw.DEFAULT_METRICS)})")
    p.add_argument("-o", "--out", default="sweep", help="output FOLDER (default sweep/)")
    p.add_argument("--workers", type=int, metavar="N", help="N local worker processes")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="an existing Dask scheduler (dask scheduler / dask worker)")
    p.add_argument("--worker-wait", type=float, default=sw.WORKER_WAIT, metavar="S",
                   help="with --scheduler: how long to wait for a first worker before giving up "
                        f"(default {sw.WORKER_WAIT:g} s)")
    p.add_argument("--build-dir", help="where relative FMU paths are looked up first")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=handle_sweep)
    return p


class Bar:
    """A progress line on stderr (a TTY only, unless forced)."""

    def __init__(self, enabled=None, stream=None):
        self.stream = stream or sys.stderr
        self.enabled = bool(self.stream.isatty()) if enabled is None else enabled
        self.t0 = time.perf_counter()
        self.last = 0.0

    def __call__(self, done, total, failed):
        now = time.perf_counter()
        if not self.enabled or (now - self.last < 0.25 and done < total):
            return
        self.last = now
        frac = done / total if total else 1.0
        bar = "#" * int(24 * frac) + "-" * (24 - int(24 * frac))
        eta = (now - self.t0) * (1 - frac) / frac if frac > 0 else 0.0
        self.stream.write(f"\r[sweep] [{bar}] {done}/{total} runs, {failed} failed, "
                          f"ETA {eta:.0f} s ")
        self.stream.flush()
        if done >= total:
            self.stream.write("\n")


@contextlib.contextmanager
def _sigterm_as_interrupt():
    """SIGTERM ends the sweep like Ctrl-C: rows so far are kept, marked incomplete (exit 143)."""
    def handler(signum, frame):
        raise Interrupted(signum)
    try:
        old = signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread
        old = None
    try:
        yield
    finally:
        if old is not None:
            signal.signal(signal.SIGTERM, old)


def sweep(scenario, grids=(), monte_carlo=0, vary=(), seed=0, engine="fast", metrics=None,
          out_dir="sweep", workers=None, scheduler=None, build_dir=None, progress=None,
          stream=sys.stdout, worker_wait=sw.WORKER_WAIT):
    """Plan, run and write a sweep; returns (rows, meta, paths)."""
    grids = [g if isinstance(g, sw.Grid) else sw.parse_grid(g) for g in grids]
    vary = [v if isinstance(v, sw.Vary) else sw.parse_vary(v) for v in vary]
    sc = Scenario.load(scenario, build_dir=default_build_dir(build_dir))
    metrics = tuple(metrics or sw.DEFAULT_METRICS)
    if not sc.expect:
        raise ValueError(f"{scenario}: no [expect]: a sweep reports the metrics of its [expect]")
    if workers is not None and workers < 1:
        raise ValueError(f"--workers {workers}: must be >= 1")
    if not worker_wait > 0:
        raise ValueError(f"--worker-wait {worker_wait}: seconds > 0")
    check_output_dir(out_dir, ("runs.csv", "runs.parquet", "summary.csv", "summary.json"))
    # names and values checked before anything starts: a grid's plan is drawn here whole; of a
    # Monte Carlo's, first the first draw's (the same checks: plan types every grid value and
    # overrides run 0), the rest while the cluster starts
    drawn = not (isinstance(monte_carlo, int) and monte_carlo > 1)
    runs = sw.plan(sc, grids, monte_carlo if drawn else 1, vary, seed)
    cols = sw.metric_columns(sc, metrics)
    out = Path(out_dir)
    # the cluster starts, and its worker loads the loop, while the whole plan is drawn (100,000
    # runs: 1.4 s) and while the table is written (its shutdown, 0.5 s)
    starting = sw.Starting(workers, scheduler, worker_wait, say=_say, warm=(sw.warm, sc, engine))
    with _sigterm_as_interrupt(), starting as st:
        runs = runs if drawn else sw.plan(sc, grids, monte_carlo, vary, seed)
        meta = {"scenario": str(scenario), "seed": seed, "engine": engine,
                "runs_planned": len(runs), "grid": {g.name: list(g.values) for g in grids},
                "monte_carlo": monte_carlo, "metrics": cols,
                "vary": {v.name: f"{v.dist}({v.a!r},{v.b!r})" for v in vary}}
        t0 = time.perf_counter()
        out.mkdir(parents=True, exist_ok=True)
        with SetLock(out, "sweep"):  # one sweep at a time in a folder
            table.remove_temps(out)
            try:
                client = st.client()
                # the figures' import while the workers run (this process mostly waits on them)
                threading.Thread(target=_pyplot, name="pmp-pyplot", daemon=True).start()
                meta["workers"] = len(client.scheduler_info().get("workers", {}))
                rows, complete, reason = sw.execute(
                    client, sc, runs, engine, metrics,
                    progress if callable(progress) else Bar(progress))
            except KeyboardInterrupt as e:  # during cluster start-up
                rows, complete = locals().get("rows", []), False
                reason = "interrupted" if getattr(e, "signame", "SIGINT") == "SIGINT" else e.signame
            meta.update(complete=complete, stopped=reason, runs=len(rows),
                        failed=sum(1 for r in rows if r["error"]),
                        passed=sum(1 for r in rows if r["passed"]), wall_s=time.perf_counter() - t0)
            paths = table.write(out, rows, cols, meta,
                                extra=lambda st_, tag: figures(st_, tag, rows, cols, grids))
    _report(rows, meta, cols, paths, stream)
    return rows, meta, paths


def _say(text):
    print(f"[sweep] {text}", file=sys.stderr, flush=True)


def _report(rows, meta, cols, paths, stream):
    state = "complete" if meta["complete"] else f"INCOMPLETE ({meta['stopped']})"
    print(f"{meta['runs']} of {meta['runs_planned']} runs ({state}) on {meta.get('workers', 0)} "
          f"worker(s) in {meta['wall_s']:.1f} s: {meta['passed']} passed, {meta['failed']} "
          "failed", file=stream)
    # the summary just written (summary.json: NaN as null), not computed again
    for s in json.loads(paths["summary_json"].read_text(encoding="utf-8"))["summary"]:
        s = {k: math.nan if v is None else v for k, v in s.items()}
        if s["controller"] == "all":
            print(f"  {s['metric']:>24s}: median {s['q50']:.4g}  5-95 % {s['q05']:.4g} .. "
                  f"{s['q95']:.4g}  max {s['max']:.4g}", file=stream)
    errors = [r for r in rows if r["error"]]
    if errors:
        print(f"  first error (run {errors[0]['index']}): {errors[0]['error']}", file=stream)
    print("written: " + ", ".join(str(p) for p in paths.values()), file=stream)


def _pyplot():
    """matplotlib's pyplot on its headless backend (figures' import: 0.4-0.8 s)."""
    import matplotlib  # why: figures only (and a headless backend before pyplot loads)
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # why: after the backend is chosen
    return plt


def figures(staged, tag, rows, cols, grids):
    """hist_<metric>[.incomplete].png (one panel per controller) and, for a 2-D grid,
    heatmap_<metric>[.incomplete].png (the mean over the draws at each grid point), staged with
    the table (engine.table.write: one unit); returns {key: file name}. The data as columns
    (engine.table.Column): masks, not a pass over the rows per panel or grid point."""
    plt = _pyplot()
    written = {}
    ok = ~np.fromiter(map(bool, table.values(rows, "error")), bool, len(rows))
    controller = np.fromiter(table.values(rows, "controller"), object, len(rows))
    labels = sorted(set(controller[ok])) or [""]
    panels = [(label, ok & (controller == label)) for label in labels]
    heat = _grid_masks(rows, ok, grids) if len(grids) == 2 else None
    for metric in cols:
        select = _floats(table.values(rows, metric))
        fig, axes = plt.subplots(1, len(labels), figsize=(3.6 * len(labels) + 1, 3.2),
                                 squeeze=False)
        for ax, (label, at) in zip(axes[0], panels):
            x = select(at)
            ax.hist(x[np.isfinite(x)], bins=min(40, max(5, len(x) // 10)), color="tab:blue")
            ax.set_title(label or "runs", fontsize=9)
            ax.set_xlabel(metric)
        axes[0][0].set_ylabel("runs")
        written[f"hist_{metric}"] = _stage(fig, staged, f"hist_{_safe(metric)}{tag}.png", plt)
        if heat:
            gx, gy = grids
            fig, ax = plt.subplots(figsize=(5.5, 4.2))
            im = ax.pcolormesh(gx.values, gy.values, _grid_means(select(ok), *heat),
                               shading="nearest")
            fig.colorbar(im, ax=ax, label=metric)
            ax.set_xlabel(gx.name)
            ax.set_ylabel(gy.name)
            written[f"heatmap_{metric}"] = _stage(fig, staged, f"heatmap_{_safe(metric)}{tag}.png",
                                                  plt)
    return written


def _floats(values):
    """select(mask): np.array(the values where mask is true, dtype=float): engine.table.Column's
    select (the whole column converted once where it holds floats only)."""
    return table.Column(values).select


def _grid_masks(rows, ok, grids):
    """For each value of each of the two grids, which runs without an error were at it
    (np.isclose: a grid value's float may not be the drawn one to the bit)."""
    return tuple([np.isclose(at, v) for v in g.values]
                 for g in grids for at in [_floats(table.values(rows, g.name))(ok)])


def _grid_means(x, at_x, at_y):
    """z[i, j]: the mean of x over the runs at the grid point (x value j, y value i), NaN where
    there is none."""
    z = np.full((len(at_y), len(at_x)), np.nan)
    for i, my in enumerate(at_y):
        for j, mx in enumerate(at_x):
            vals = x[mx & my]
            z[i, j] = np.mean(vals) if len(vals) else np.nan
    return z


def _safe(name):
    return "".join(c if c.isalnum() or c in "_-" else "_" for c in name)


def _stage(fig, staged, name, plt):
    fig.tight_layout()
    try:
        with staged.open(name) as fh:
            fig.savefig(fh, format="png", dpi=100)
    finally:
        plt.close(fig)
    return name


def handle_sweep(args):
    try:
        rows, meta, _ = sweep(args.scenario, args.grid, args.monte_carlo, args.vary, args.seed,
                              args.engine, args.metric, args.out, args.workers, args.scheduler,
                              args.build_dir, progress=False if args.quiet else None,
                              worker_wait=args.worker_wait)
    except (ScenarioError, OutputError, ValueError, FileNotFoundError) as e:
        print(f"pmp sweep: error: {e}", file=sys.stderr)
        return 2
    except WriteError as e:  # the runs were done, their table could not be written
        print(f"pmp sweep: error: {e}", file=sys.stderr)
        return e.exit_code
    except OSError as e:  # e.g. no scheduler at --scheduler, or no worker there in time
        where = "" if str(e).startswith("--scheduler") else f"{args.scheduler or 'local cluster'}: "
        print(f"pmp sweep: error: {where}{e}", file=sys.stderr)
        return 2
    return 0 if meta["complete"] else (143 if str(meta["stopped"]).startswith("SIGTERM") else 130)


# ---- the Monte Carlo robustness study of `pmp compare` (engine/montecarlo.py) -----------------
MC_STUDY = Path(__file__).resolve().parents[1] / "scenarios" / "robustness" / "monte_carlo.toml"
MC_NAMES = ("monte_carlo.csv", "fig16_monte_carlo.png")


class MonteCarlo:
    """The study's rows (plant, controller, frequency, RMS, MAX, error) and its summary."""

    def __init__(self, build_dir=None, study=MC_STUDY, workers=None):
        self.rows, self.study = montecarlo.run_study(study, build_dir, workers)
        self.summary = montecarlo.summary(self.rows, self.study)

    def table_text(self):
        s = self.study
        out = [f"Beyond the paper: Monte Carlo over {s['plants']} plants (+-{100 * s['spread']:g} % "
               f"on {', '.join(v.split('.')[-1] for v in s['vary'])}; {1000 * s['noise_std']:g} nm "
               "noise) -- RMS error (um): median [5 %, 95 %] max"]
        for f in s["frequencies"]:
            out.append(f"{f:>3} Hz sine")
            for r in (x for x in self.summary if x["frequency_hz"] == f):
                out.append(f"  {LABELS.get(r['controller'], r['controller']):10s} "
                           f"{r['median']:.4f} [{r['q05']:.4f}, {r['q95']:.4f}] {r['max']:.4f}"
                           + (f"  ({r['failed']} failed)" if r["failed"] else ""))
        return "\n".join(out) + "\n"

    def as_dict(self):
        return {"study": str(self.study["path"]), "plants": self.study["plants"],
                "summary": self.summary}

    def write(self, out_dir, staged=None):
        """monte_carlo.csv (one row per plant, controller and frequency) and the figure; staged
        into `staged` (files.StagedFiles, names returned) when given, else written at once."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        with contextlib.nullcontext(staged) if staged else StagedFiles(out) as st:
            with st.open(MC_NAMES[0], "w", encoding="utf-8", newline="") as fh:
                fh.write(table.csv_text(self.rows, list(self.rows[0]) if self.rows
                                        else ["plant"]))
            self.figure(st, MC_NAMES[1])
            if staged:
                return list(MC_NAMES)
            st.commit(list(MC_NAMES))
        return [out / n for n in MC_NAMES]

    def figure(self, staged, name):
        """Box plots of each controller's RMS error per frequency (whiskers 5-95 %)."""
        import matplotlib  # why: figures only (and a headless backend before pyplot loads)
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt  # why: after the backend is chosen
        s = self.study
        fig, axes = plt.subplots(1, len(s["frequencies"]), figsize=(5.2 * len(s["frequencies"]), 4))
        for ax, f in zip(np.atleast_1d(axes), s["frequencies"]):
            data = [[r["rms_um"] for r in self.rows if r["controller"] == c
                     and r["frequency_hz"] == f and not r["error"]] for c in s["controllers"]]
            ax.boxplot(data, whis=(5, 95), showfliers=False)
            ax.set_xticks(range(1, len(data) + 1),
                          [LABELS.get(c, c) for c in s["controllers"]], rotation=30, fontsize=8)
            ax.set_yscale("log")
            ax.set_ylabel("RMS error [µm]")
            ax.set_title(f"{f} Hz sine, {s['plants']} plants", fontsize=9)
        fig.suptitle(f"Robustness: RMS error over plants within ±{100 * s['spread']:g} % of "
                     "nominal")  # the study's own spread (scenarios/robustness/monte_carlo.toml)
        return _stage(fig, staged, name, plt)
