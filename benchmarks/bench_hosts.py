"""The exported loop in every host: rows, equality to `pmp run`, µs a step, side by side in one run.

    .venv/bin/python benchmarks/bench_hosts.py [--scenario S.toml] [--duration 0.06]
                                               [--long 0.5] [--repeat 3] [--build-dir DIR]
                                               [--hosts master,libcosim-ssp,...]

Exports the scenario (default: scenarios/tracking/sine_100hz_ibw_mrac.toml) once as loop.ssp,
OspSystemStructure.xml and Loop.fmu (one reference FMU for all, sampled for --long s), then per
host x format:

- rows and the max |difference| from `pmp run` of the scenario in Jacobi order over --duration
  s: plant.y on its documented row, and the largest of the other outputs the host gives on theirs
  (docs/export.md, "Every host");
- µs a step: (wall of a --long s run - wall of a --duration s run) / the steps between, best of
  --repeat, so loading, initialisation and a process start cancel out of every host alike.

Hosts: master (`pmp run loop.ssp`, the master on the package, no files written),
fmpy-ssp (fmpy's simulate_ssp with the package's parameter set), libcosim-ssp, libcosim-osp,
libcosim-fmu (libcosimpy: its own stepping, no observer, for the time), fmusim-fmu (the C host,
a process per run, with `pmp doctor`'s environment), fmpy-fmu (simulate_fmu).
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the libcosim and fmusim helpers live in the test tree

from fmpy import simulate_fmu  # noqa: E402
from fmpy.ssp.simulation import simulate_ssp  # noqa: E402
from fmpy.ssp.ssd import read_ssd  # noqa: E402

from cosim import Master, Scenario, run, ssp  # noqa: E402
from fmus.build import ensure_fmus  # noqa: E402
from pmp.export import jacobi, loop_of, write  # noqa: E402
from tests.fmus import fmusim as host  # noqa: E402
from tests.pmp import libcosim_host as lc  # noqa: E402

DEFAULT_SCENARIO = ROOT / "scenarios/tracking/sine_100hz_ibw_mrac.toml"
HOSTS = ("master", "fmpy-ssp", "libcosim-ssp", "libcosim-osp", "libcosim-fmu", "fmusim-fmu",
         "fmpy-fmu")
FILES = {"ssp": "loop.ssp", "osp": "osp/OspSystemStructure.xml", "fmu": "Loop.fmu"}


# --- one run of each host: (its rows, {signal: array} on the master's rows, row k = sample k) --
def master_run(path, sc, duration):
    res = Master(ssp.load(path).with_duration(duration), progress=False).run()
    return res.n, res.signals


def fmpy_ssp_run(path, sc, duration):
    """simulate_ssp's row j holds the outputs after step j: the master's sample j + 1 for state
    outputs, sample j for feedthrough ones: shifted to the master's rows here (docs/export.md)."""
    pset = read_ssd(str(path)).system.parameterBindings[0].parameterValues[0]
    r = simulate_ssp(str(path), stop_time=duration, step_size=sc.step_size, parameter_set=pset)
    return len(r), {"plant.y": np.concatenate([[np.nan], r["plant.y"]]),
                    "controller.u": np.asarray(r["controller.u"])}


def libcosim_run(path, sc, duration):
    n = round(duration / sc.step_size)
    return n, _after_step_rows(lc.run(path, n, sc.step_size), sc)


def fmu_host_rows(cols, sc):
    """A host that records row 0 after initialisation and row j after j steps (fmusim, fmpy's
    simulate_fmu on the container): state outputs on the master's row, feedthrough one later."""
    return len(cols["time"]), _after_step_rows(
        {k: np.asarray(v)[1:] for k, v in cols.items() if k != "time"}, sc)


def _after_step_rows(out, sc):
    """Row j - 1 of `out` holds the outputs after j steps: state outputs -> master row j (a NaN
    row 0 put first), feedthrough outputs -> master row j - 1."""
    feed = {f"{f.name}.{o}": f.model.output_depends_on_inputs(o)
            for f in sc.fmus for o in f.model.dependencies}
    return {k: (v if feed.get(k) else np.concatenate([[np.nan], v])) for k, v in out.items()}


def fmusim_run(path, sc, duration):
    with tempfile.TemporaryDirectory() as tmp:
        code, cols, said = host.run(host.build(), path, Path(tmp) / "out.csv", duration,
                                    interval=sc.step_size)
    if code != 0:
        raise SystemExit(f"fmusim: exit {code}: {said[-300:]}")
    return fmu_host_rows(cols, sc)


def fmpy_fmu_run(path, sc, duration):
    r = simulate_fmu(str(path), stop_time=duration, output_interval=sc.step_size)
    return fmu_host_rows({n: r[n] for n in r.dtype.names}, sc)


RUNNERS = {"master": ("ssp", master_run), "fmpy-ssp": ("ssp", fmpy_ssp_run),
           "libcosim-ssp": ("ssp", libcosim_run), "libcosim-osp": ("osp", libcosim_run),
           "libcosim-fmu": ("fmu", libcosim_run), "fmusim-fmu": ("fmu", fmusim_run),
           "fmpy-fmu": ("fmu", fmpy_fmu_run)}


# --- timing ---------------------------------------------------------------------------------------
def libcosim_wall(path, sc, duration):
    """libcosim stepping on its own (simulate_until, no observer): what an OSP user pays."""
    t0 = time.perf_counter()
    ex = lc.execution(path, sc.step_size)
    assert ex.simulate_until(lc.nanoseconds(duration))
    return time.perf_counter() - t0


def wall(host, path, sc, duration):
    if host.startswith("libcosim"):
        return libcosim_wall(path, sc, duration)
    t0 = time.perf_counter()
    RUNNERS[host][1](path, sc, duration)
    return time.perf_counter() - t0


def differences(rows, res):
    """(max |d plant.y|, max |d| of the other outputs both record, rows compared)."""
    n = len(res.signals["plant.y"])
    d = {}
    for name, v in rows.items():
        m = res.signals.get(name)
        if m is None or name.startswith("reference_source."):
            continue
        k = min(n, len(v))
        ok = ~np.isnan(v[:k])
        d[name] = float(np.max(np.abs(v[:k][ok] - m[:k][ok])))
    others = [x for name, x in d.items() if name != "plant.y"]
    return d["plant.y"], max(others) if others else float("nan")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", type=Path, default=DEFAULT_SCENARIO)
    ap.add_argument("--build-dir", type=Path, default=None)
    ap.add_argument("--duration", type=float, default=0.06, help="the equality run (s)")
    ap.add_argument("--long", type=float, default=0.5, help="the second timing run (s)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--hosts", default=",".join(HOSTS))
    args = ap.parse_args(argv)
    hosts = [h for h in args.hosts.split(",") if h]
    build = args.build_dir or ensure_fmus(("PmpPlant", "PmpController"))
    sc = Scenario.load(args.scenario, build_dir=build).with_duration(args.duration)
    res = run(jacobi(sc))
    with tempfile.TemporaryDirectory(prefix="bench_hosts_") as tmp:
        tmp = Path(tmp)
        loop = loop_of(sc.with_duration(args.long), tmp)
        paths = {}
        for fmt, name in FILES.items():
            (tmp / name).parent.mkdir(exist_ok=True)
            paths[fmt] = write(loop, tmp / name)
        steps = round((args.long - args.duration) / sc.step_size)
        print(f"bench_hosts: {args.scenario.name}, equality over {sc.n_steps} steps against "
              f"pmp run (Jacobi); µs/step = (wall {args.long:g} s - wall {args.duration:g} s) "
              f"/ {steps} steps, best of {args.repeat}")
        print(f"  {'host':14s} {'format':6s} {'rows':>5s} {'plant.y':>9s} {'others':>9s} "
              f"{'µs/step':>8s}")
        for host in hosts:
            fmt, runner = RUNNERS[host]
            n_rows, rows = runner(paths[fmt], sc, args.duration)
            dy, do = differences(rows, res)
            best = min(wall(host, paths[fmt], sc, args.long) - wall(host, paths[fmt], sc,
                                                                     args.duration)
                       for _ in range(args.repeat))
            print(f"  {host:14s} {fmt:6s} {n_rows:5d} {dy:9.2g} {do:9.2g} "
                  f"{1e6 * best / steps:8.1f}")


if __name__ == "__main__":
    main()
