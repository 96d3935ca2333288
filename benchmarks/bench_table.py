"""What writing a large sweep's table costs (issue 19.3: a 100,000-plant Monte Carlo in 15 s):
engine.table.write, column by column, against the row-by-row writer it replaced
(tests/engine/table_reference.py), and the figures (pmp.sweep.figures) from the table's columns
against the row-by-row figures (tests/pmp/test_sweep_figures.py), side by side in one run.

    .venv/bin/python benchmarks/bench_table.py [--runs 100000] [--repeat 3] [--grid-draws 100]

The rows are those of `pmp sweep scenarios/tracking/sine_100hz_ibw_mrac.toml --monte-carlo RUNS
--vary 'plant.d=normal(1.0988,0.02)' --seed 1`, made in this process (engine.sweep.run_batch, 2,000
runs a call). Each way is timed in turns, best of --repeat, wall and CPU time (the machine may be
shared: the load average is printed beside). The row-by-row writer's time is its text, parquet and
summary (tests/engine/table_reference.files) plus writing them and reading three back for their
digests, as it did. The files of both must be the same bytes (checked). The figures: the
histograms of those rows, and a 5 x 5 grid sweep's histograms and heat maps with --grid-draws runs
a point (made-up rows, tests/pmp/test_sweep_figures.py; 0 skips it), the same PNGs (checked).
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cosim import Scenario  # noqa: E402
from engine import sweep as sw  # noqa: E402
from engine import table  # noqa: E402
from fmus.build import ensure_fmus  # noqa: E402
from fmus.pmp_model.files import StagedFiles  # noqa: E402
from pmp.sweep import figures  # noqa: E402
from tests.engine import table_reference as ref  # noqa: E402
from tests.pmp import test_sweep_figures as figs  # noqa: E402

SCENARIO = ROOT / "scenarios" / "tracking" / "sine_100hz_ibw_mrac.toml"


def rows_of(runs):
    sc = Scenario.load(SCENARIO, build_dir=ensure_fmus(("PmpPlant", "PmpController")))
    plan = sw.plan(sc, (), runs, [sw.parse_vary("plant.d=normal(1.0988,0.02)")], seed=1)
    rows = []
    for i in range(0, runs, 2000):
        rows += sw.run_batch(sc, plan[i:i + 2000], "fast", sw.DEFAULT_METRICS)
    return rows, sw.metric_columns(sc, sw.DEFAULT_METRICS)


def old_write(out, rows, cols, meta):
    files = ref.files(rows, cols, meta)
    for name, data in files.items():
        (out / name).write_bytes(data)
    return {n: table.digest(out / n) for n in ("runs.csv", "runs.parquet", "summary.csv")}


def timed(fn, *args):
    t, c = time.perf_counter(), time.process_time()
    fn(*args)
    return time.perf_counter() - t, time.process_time() - c


def figures_in_turns(rows, cols, grids, repeat, tmp):
    """{way: best (wall, CPU)} of the new and the row-by-row figures, and whether the PNGs match."""
    best, pngs = {}, {}
    for i in range(repeat):
        for name, fn in (("before", figs.figures_row_by_row), ("after", figures)):
            out = Path(tempfile.mkdtemp(dir=tmp))
            with StagedFiles(out) as st:
                t, c = time.perf_counter(), time.process_time()
                written = fn(st, "", rows, cols, grids)
                best[name] = min(best.get(name, (1e9, 0)),
                                 (time.perf_counter() - t, time.process_time() - c))
                pngs[name] = {k: st.path(n).read_bytes() for k, n in written.items()}
    return best, pngs["before"] == pngs["after"]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=100000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--grid-draws", type=int, default=100)
    args = ap.parse_args(argv)
    rows, cols = rows_of(args.runs)
    meta = {"scenario": str(SCENARIO), "seed": 1, "complete": True}
    t = time.perf_counter()  # matplotlib's import outside the timings: its own line
    __import__("matplotlib.pyplot")
    mpl = time.perf_counter() - t
    best = {}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeat):
            for name, fn in (("row by row (before)", old_write), ("column-wise (table.write)",
                                                                  table.write)):
                out = Path(tmp) / f"{name[:3]}{i}"
                out.mkdir()
                best[name] = min(best.get(name, (1e9, 0)), timed(fn, out, rows, cols, meta))
        same = all((Path(tmp) / f"row{i}" / n).read_bytes()
                   == (Path(tmp) / f"col{i}" / n).read_bytes()
                   for i in range(args.repeat) for n in ref.files([], cols, meta))
        fig = {"histograms": figures_in_turns(rows, cols, (), args.repeat, tmp)}
        if args.grid_draws:
            grids = [sw.parse_grid("plant.d=1.0:1.2:5"), sw.parse_grid("controller.mu=2:10:5")]
            grid_rows = figs._grid_rows(grids, args.grid_draws)
            fig[f"grid of {len(grid_rows)} rows"] = figures_in_turns(grid_rows, cols, grids,
                                                                     args.repeat, tmp)
    print(f"{args.runs} rows, best of {args.repeat} in turns (load average "
          f"{' '.join(f'{x:.1f}' for x in os.getloadavg())}):")
    for name, (wall, cpu) in best.items():
        print(f"  {name:28s} {wall:6.3f} s wall {cpu:6.3f} s CPU")
    print(f"  {'import matplotlib.pyplot':28s} {mpl:6.3f} s wall (once, before the figures)")
    ratio = best["row by row (before)"][1] / best["column-wise (table.write)"][1]
    print(f"  the column-wise writer: {ratio:.2f}x less CPU; the same bytes: {same}")
    for name, (best, same_png) in fig.items():
        print(f"  figures, {name}: {best['before'][0]:.3f} -> {best['after'][0]:.3f} s wall, "
              f"{best['before'][1]:.3f} -> {best['after'][1]:.3f} s CPU; the same PNGs: {same_png}")


if __name__ == "__main__":
    main()
