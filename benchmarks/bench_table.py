"""What writing a large sweep's table costs (issue 19.3: a 100,000-plant Monte Carlo in 15 s):
engine.table.write, column by column, against the row-by-row writer it replaced
(tests/engine/table_reference.py), side by side in one run, and the figures (pmp.sweep.figures).

    .venv/bin/python benchmarks/bench_table.py [--runs 100000] [--repeat 3]

The rows are those of `pmp sweep scenarios/tracking/sine_100hz_ibw_mrac.toml --monte-carlo RUNS
--vary 'plant.d=normal(1.0988,0.02)' --seed 1`, made in this process (engine.sweep.run_batch, 2,000
runs a call). Each way is timed in turns, best of --repeat, wall and CPU time (the machine may be
shared: the load average is printed beside). The row-by-row writer's time is its text, parquet and
summary (tests/engine/table_reference.files) plus writing them and reading three back for their
digests, as it did. The files of both must be the same bytes (checked).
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
from tests.engine import table_reference as ref  # noqa: E402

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
    return {n: table._digest(out / n) for n in ("runs.csv", "runs.parquet", "summary.csv")}


def timed(fn, *args):
    t, c = time.perf_counter(), time.process_time()
    fn(*args)
    return time.perf_counter() - t, time.process_time() - c


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=100000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    rows, cols = rows_of(args.runs)
    meta = {"scenario": str(SCENARIO), "seed": 1, "complete": True}
    from pmp.sweep import figures  # matplotlib's import outside the timings: its own line
    t = time.perf_counter()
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
            with StagedFiles(Path(tmp)) as st:
                best["figures"] = min(best.get("figures", (1e9, 0)), timed(
                    figures, st, f".{i}", rows, cols, ()))
        same = all((Path(tmp) / f"row{i}" / n).read_bytes()
                   == (Path(tmp) / f"col{i}" / n).read_bytes()
                   for i in range(args.repeat) for n in ref.files([], cols, meta))
    print(f"{args.runs} rows, best of {args.repeat} in turns (load average "
          f"{' '.join(f'{x:.1f}' for x in os.getloadavg())}):")
    for name, (wall, cpu) in best.items():
        print(f"  {name:28s} {wall:6.3f} s wall {cpu:6.3f} s CPU")
    print(f"  {'import matplotlib.pyplot':28s} {mpl:6.3f} s wall (once, before the figures)")
    ratio = best["row by row (before)"][1] / best["column-wise (table.write)"][1]
    print(f"  the column-wise writer: {ratio:.2f}x less CPU; the same bytes: {same}")


if __name__ == "__main__":
    main()
