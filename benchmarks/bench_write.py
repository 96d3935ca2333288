"""What writing a result set costs beside the run (issue 12.4).

    .venv/bin/python benchmarks/bench_write.py [--scenario S.toml] [--duration 4] [--repeat 5]

Runs the scenario once (default: the 100 Hz IBW+MRAC tracking scenario, 4 s simulated, every input
and output recorded), then writes its result set into a temp folder with each format choice,
best of --repeat, side by side with the writers used before (np.savetxt "%.12g" CSV, compressed
savemat). Prints each cost and its ratio to the run's wall time (load, init, loop, teardown; best of 3).
Target: csv + mat <= 10 % of the run.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.io import savemat

from cosim import Scenario, run
from cosim.resultset import jsonable, write_set
from fmus.build import ensure_fmus

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ROOT / "scenarios" / "tracking" / "sine_100hz_ibw_mrac.toml"


def old_writer(res, out, formats):
    """The writers before issue 12.4, for the side-by-side figure (no manifest, no lock)."""
    stem = out / res.scenario.name
    if "csv" in formats:
        with open(f"{stem}.csv", "wb") as f:
            np.savetxt(f, np.column_stack([res.t, res.data]), delimiter=",",
                       header=",".join(["t"] + res.names), comments="", fmt="%.12g")
    if "mat" in formats:
        with open(f"{stem}.mat", "wb") as f:
            savemat(f, {"t": res.t.reshape(-1, 1), "data": res.data,
                        "names": np.array(res.names, dtype=object).reshape(-1, 1)},
                    do_compression=True)
    Path(f"{stem}.json").write_text(json.dumps(jsonable(res.metadata), indent=1))


def best(fn, repeat):
    times = []
    for _ in range(repeat):
        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            fn(Path(d))
            times.append(time.perf_counter() - t0)
    return min(times)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", type=Path, default=DEFAULT)
    ap.add_argument("--build-dir", type=Path, help="FMU folder (default: built if missing)")
    ap.add_argument("--duration", type=float, default=4.0, help="simulated s (default 4)")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args(argv)
    build = args.build_dir or ensure_fmus(("PmpPlant", "PmpController"))
    sc = Scenario.load(args.scenario, build_dir=build).with_duration(args.duration)
    walls = []
    for _ in range(3):  # the run's wall time: best of 3, like the writes' best of --repeat
        t0 = time.perf_counter()
        res = run(sc, progress=False)
        walls.append(time.perf_counter() - t0)
    run_wall = min(walls)
    print(f"bench_write: {sc.name}, {res.n} samples x {len(res.names)} signals "
          f"({args.duration:g} s simulated); run {run_wall:.3f} s wall (best of 3); writes best of "
          f"{args.repeat}")
    print(f"  {'formats':<10} {'now (s)':>9} {'% of run':>9}   {'before (s)':>10} {'% of run':>9}")
    for formats in ((), ("mat",), ("csv",), ("csv", "mat")):
        now = best(lambda d: write_set(res, d, formats), args.repeat)
        before = best(lambda d: old_writer(res, d, formats), args.repeat)
        label = "+".join(formats) or "json only"
        print(f"  {label:<10} {now:9.4f} {100 * now / run_wall:8.1f} %   {before:10.4f} "
              f"{100 * before / run_wall:8.1f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main())
