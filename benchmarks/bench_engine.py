"""The fast engine against the FMU master and the core's Python loop, and a sweep on 1 and 2
Dask workers: ratios measured side by side in one run (docs/scale.md).

    .venv/bin/python benchmarks/bench_engine.py [--duration 2] [--loop-duration 10] [--repeat 3]
                                                [--runs 1000] [--skip-sweep] [--skip-cli]
                                                [--batch-runs 4000] [--mc-plants 100000]

0. The command line and sweeps (issue 19), each against the path it is measured by:
   - start-up: `pmp --version` and `pmp run --engine fast` on the 0.06 s scenario in fresh
     processes (warm caches: the FMUs built, the loop compiled), beside `import pmp.cli` alone;
   - results: `pmp run --engine fast` end to end on 200 s against 1 s (the difference is what the
     199 s cost), --no-write and --format mat, beside the loop's own factor (printed by pmp run);
   - sweeps: --batch-runs runs of 0.06 s one by one (engine.sweep.run_one) against batched
     (engine.batch, one compiled call a sub-batch) and against one fast run of the same steps;
     the batched runs' time beyond their compiled calls against those calls; the same rows;
   - the same runs' tasks in a Dask worker and in this process, in turns (CPU, page faults);
   - a --mc-plants Monte Carlo (`pmp sweep --monte-carlo N --workers 1`, 0 skips it).

1. One core, tracking/sine_100hz_ibw_mrac.toml with its duration replaced by --duration (so the
   timing is stable): steps/s and real-time factor of
   - the fast engine, every signal recorded (record="all") and metrics only (record="metrics"):
     the compiled loop alone (metadata real_time_factor) and the whole call (build + loop +
     recording);
   - the FMU master (cosim.run: its stepping loop, metadata real_time_factor, and the whole run);
   - simulate_closed_loop (the core's Python loop over the same plant and controller);
   and the compiled loop alone on --loop-duration (CPU ns a step, both record modes), in turns
   with the same loop over libm's expm1 (engine.jit.compiled(elementary=False)).
   CPU time of this process (time.process_time) as well as wall time: the machine may be shared.
2. A --runs sweep of the same scenario (Monte Carlo on plant.d, seed 1, the fast engine, metrics
   only) in this process without Dask, and on LocalClusters of 1 and of 2 workers (both started
   first and timed in turns, best of --repeat): wall time, the workers' CPU time and the
   speed-up (cluster start excluded; each cluster warms up on a few runs first, so numba's
   cached loop is loaded). It checks that all three give the same table. Beside them the
   machine's own ceiling: the runs in one plain process against two with half each (the machine
   is shared; when another job holds a core, no second worker can gain).
"""
from __future__ import annotations

import argparse
import math
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numba
import numpy as np

from cosim import Scenario, run, setfiles
from engine import batch, fast, jit, models
from engine import sweep as sw
from fmus.build import ensure_fmus
from fmus.pmp_model import Controller, RBWPlant, simulate_closed_loop
from fmus.pmp_model.files import StagedFiles

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "tracking" / "sine_100hz_ibw_mrac.toml"


def best(f, repeat):
    """(wall, cpu, loop real-time factor) of the fastest of `repeat` calls (each its own best)."""
    walls, cpus, loops = [], [], []
    for _ in range(repeat):
        w, c = time.perf_counter(), time.process_time()
        out = f()
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
        loops.append(out.metadata.get("real_time_factor") if hasattr(out, "metadata") else None)
    return min(walls), min(cpus), max(loops) if None not in loops else None


def core_loop(sc):
    """simulate_closed_loop on the scenario's plant and controller (their FMU parameters)."""
    c = Controller.from_parameters(**models.values(sc.fmu("controller")))
    p = RBWPlant.from_parameters(**models.values(sc.fmu("plant")))
    r = sc.reference.signal.sample(sc.n_steps + 1, sc.step_size, sc.duration)
    return simulate_closed_loop(p, c, r[:-1], r[1:])


def one_core(sc, repeat):
    sim, n = sc.duration, sc.n_steps
    rows = []
    fast.run(sc)  # compile (or load the cached loop) outside the timing
    for label, f in (("fast engine, all signals", lambda: fast.run(sc)),
                     ("fast engine, metrics only", lambda: fast.run(sc, record="metrics")),
                     ("FMU master (cosim.run)", lambda: run(sc, progress=False)),
                     ("simulate_closed_loop", lambda: core_loop(sc))):
        wall, cpu, loop_rt = best(f, repeat if "master" not in label else max(1, repeat // 2))
        rows.append((label, n / wall, sim / wall, sim / cpu, loop_rt))
    print(f"1. one core: {SCENARIO.relative_to(ROOT)}, {sim:g} s = {n} steps, best of {repeat}")
    print(f"   {'':28s} {'steps/s':>12s} {'RT (wall)':>10s} {'RT (cpu)':>10s} {'RT loop':>10s}")
    for label, sps, rt, rtc, lrt in rows:
        print(f"   {label:28s} {sps:12.4g} {rt:9.4g}x {rtc:9.4g}x "
              + (f"{lrt:9.4g}x" if lrt else f"{'':>10s}"))
    fmu, core = rows[2][2], rows[3][2]
    for label, _, rt, _, lrt in rows[:2]:
        print(f"   {label}: {rt / fmu:.4g}x the FMU master, {rt / core:.4g}x simulate_closed_loop "
              f"(whole call); loop alone {lrt:.4g}x real time")
        # the whole call's time = the loop's + the run's build and its Result (best calls)
        whole, loop = sim / rt * 1e3, sim / lrt * 1e3
        print(f"     whole call {whole:.3f} ms = loop {loop:.3f} ms + build and Result "
              f"{whole - loop:.3f} ms")


def libm_twin(loop):
    """The same generated loop over the kernels that keep libm's expm1
    (engine.jit.compiled(elementary=False)): what engine/elementary.py's expm1 gains."""
    lib = jit.compiled(elementary=False)
    kernels = {name: getattr(lib, name) for name in lib.names}
    return numba.njit(nogil=True, _nrt=False)(jit.rebuild(loop.dispatcher.py_func, kernels))


def loop_cost(sc, record, repeat):
    """CPU ns a step of the compiled loop alone (fast.build outside the timing) and of its libm
    twin, timed in turns, best of repeat."""
    loops = {"elementary": fast.build(sc, record)[0]}
    loops["libm"] = libm_twin(loops["elementary"])
    times = {name: [] for name in loops}
    for _ in range(repeat + 1):  # the first round loads the cached loop and compiles the twin
        for name, loop in loops.items():
            _, args, buf, _, _ = fast.build(sc, record)
            c, k = time.process_time(), 0
            while k < sc.n_steps:
                k = loop(buf, k, min(sc.n_steps, k + fast.loopgen.CHUNK), *args)
            times[name].append(time.process_time() - c)
    return {name: min(t[1:]) / sc.n_steps * 1e9 for name, t in times.items()}


def loop_costs(sc, repeat):
    print(f"   compiled loop alone on {sc.duration:g} s (CPU time, best of {repeat}, in turns with "
          "the same loop over libm's expm1):")
    for record in ("all", "metrics"):
        ns = loop_cost(sc, record, repeat)
        rt = {name: sc.step_size / v * 1e9 for name, v in ns.items()}
        print(f"   record={record:8s} {ns['elementary']:6.1f} ns a step = {rt['elementary']:6.0f}x "
              f"real time (libm's expm1: {ns['libm']:6.1f} ns = {rt['libm']:6.0f}x; "
              f"{ns['libm'] / ns['elementary']:.2f}x faster)")


def _table(rows):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


def _share(job):
    """A pool process's share of the runs (run_batch, no Dask)."""
    sc, runs = job
    sw.run_batch(sc, runs, "fast", sw.DEFAULT_METRICS)


def _ways(sc, plan, c1, c2, pool):
    """{label: (call, Dask client or None)}: the same runs in this process, on a LocalCluster of
    1 and of 2 workers, and in 1 and 2 plain processes (the machine's ceiling, no Dask)."""
    half = len(plan) // 2
    return {
        "in this process, no Dask": (lambda: sw.run_batch(sc, plan, "fast", sw.DEFAULT_METRICS),
                                     None),
        "LocalCluster, 1 worker": (lambda: sw.execute(c1, sc, plan, "fast")[0], c1),
        "LocalCluster, 2 workers": (lambda: sw.execute(c2, sc, plan, "fast")[0], c2),
        "1 plain process, all runs": (lambda: pool.map(_share, [(sc, plan)], chunksize=1), None),
        "2 plain processes, half each": (lambda: pool.map(
            _share, [(sc, plan[:half]), (sc, plan[half:])], chunksize=1), None),
    }


def _timed_in_turns(ways, repeat):
    """({label: [wall s]}, {label: [worker CPU s] of the best}): every way once a round, so the
    machine's other load falls on all alike; each table checked against the first."""
    times, cpus, ref = {k: [] for k in ways}, {}, None
    for _ in range(repeat):
        for label, (call, client) in ways.items():
            before = client.run(time.process_time) if client else {}
            t = time.perf_counter()
            rows = call()
            times[label].append(time.perf_counter() - t)
            if client and times[label][-1] == min(times[label]):
                after = client.run(time.process_time)
                cpus[label] = sorted(after[k] - before[k] for k in after)
            if label.startswith(("in this", "LocalCluster")):
                ref = rows if ref is None else ref
                assert not any(r["error"] for r in rows), rows[0]["error"]
                assert _table(rows) == _table(ref), "the table depends on the worker count"
    return times, cpus


def sweep_speedup(runs, repeat=5, warm=8):
    import multiprocessing  # why: the ceiling's plain processes only
    sc = Scenario.load(SCENARIO, build_dir=ensure_fmus(("PmpPlant", "PmpController")))
    plan = sw.plan(sc, (), runs, [sw.parse_vary("plant.d=normal(1.0988,0.02)")], seed=1)
    with sw.client(1) as c1, sw.client(2) as c2, \
            multiprocessing.get_context("spawn").Pool(2) as pool:
        sw.run_batch(sc, plan[:warm], "fast", sw.DEFAULT_METRICS)  # each loads numba's loop
        for c, w in ((c1, 1), (c2, 2)):
            sw.execute(c, sc, plan[:warm * w], "fast")
        pool.map(_share, [(sc, plan[:warm])] * 2, chunksize=1)
        times, cpus = _timed_in_turns(_ways(sc, plan, c1, c2, pool), repeat)
    print(f"2. a {runs}-run sweep of {SCENARIO.name} (fast engine, metrics only), best of "
          f"{repeat}, all ways timed in turns (load average {os.getloadavg()[0]:.1f})")
    for label, ts in times.items():
        t = min(ts)
        print(f"   {label:29s} {t:6.3f} s ({runs / t:6.0f} runs/s, {t / runs * 1e3:.3f} ms a run)"
              + (f"; worker CPU {' + '.join(f'{c:.3f}' for c in cpus[label])} s"
                 if label in cpus else ""))
    best = {k: min(v) for k, v in times.items()}
    med = {k: float(np.median(v)) for k, v in times.items()}
    d1, d2, p1, p2 = "LocalCluster, 1 worker", "LocalCluster, 2 workers", \
        "1 plain process, all runs", "2 plain processes, half each"
    print(f"   speed-up 1 -> 2 workers: {best[d1] / best[d2]:.2f}x (best against best; medians "
          f"{med[d1] / med[d2]:.2f}x); the same table in this process and on 1 and 2 workers")
    print(f"   the machine's ceiling, 1 -> 2 plain processes: {best[p1] / best[p2]:.2f}x "
          f"(medians {med[p1] / med[p2]:.2f}x)")


def _pmp(args, repeat=3):
    """(best wall s, stdout, best CPU s: user + system) of `pmp ARGS` in fresh processes."""
    import resource  # why: the children's CPU time (POSIX), only here
    exe = Path(sys.executable).with_name("pmp")
    best, out, cpu = math.inf, "", math.inf
    for _ in range(repeat):
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t = time.perf_counter()
        p = subprocess.run([str(exe), *map(str, args)], capture_output=True, text=True, check=True)
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        best, out = min(best, time.perf_counter() - t), p.stdout
        cpu = min(cpu, r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime)
    return best, out, cpu


def _import_s():
    """import pmp.cli alone (python -X importtime's total), s."""
    err = subprocess.run([sys.executable, "-X", "importtime", "-c", "import pmp.cli"],
                         capture_output=True, text=True, check=True).stderr
    return int(err.strip().splitlines()[-1].split("|")[1]) / 1e6


def startup(repeat):
    cmd = ["run", SCENARIO, "--engine", "fast", "--no-write", "-q"]
    version, _, version_cpu = _pmp(["--version"], repeat)
    run_s, out, run_cpu = _pmp(cmd, repeat)
    print(f"0a. start-up, fresh processes, best of {repeat} (target: 1 s each; load average "
          f"{os.getloadavg()[0]:.1f}; CPU: user + system)")
    print(f"   import pmp.cli                         {_import_s():6.3f} s")
    print(f"   pmp --version                          {version:6.3f} s  CPU "
          f"{version_cpu:6.3f} s")
    print(f"   pmp run --engine fast, 0.06 s, warm    {run_s:6.3f} s  CPU {run_cpu:6.3f} s   "
          f"({out.splitlines()[0]})")


def results(repeat):
    print(f"0b. pmp run --engine fast end to end, 200 s against 1 s, best of {repeat} (targets: "
          "1,500x --no-write, 1,000x --format mat)")
    with tempfile.TemporaryDirectory() as tmp:
        for label, extra in (("--no-write", ["--no-write"]),
                             ("--format mat", ["--format", "mat", "-o", tmp])):
            cmd = {d: ["run", SCENARIO, "--engine", "fast", "--duration", d, "-q", *extra]
                   for d in (1, 200)}
            w = {d: _pmp(cmd[d], repeat) for d in (1, 200)}
            cpu = w[200][2] - w[1][2]
            loop = re.search(r"loop ([\d.]+)x", w[200][1])
            print(f"   {label:13s} 1 s {w[1][0]:6.3f} s, 200 s {w[200][0]:6.3f} s: the 199 s at "
                  f"{199 / (w[200][0] - w[1][0]):6.0f}x real time, {199 / cpu:6.0f}x of CPU "
                  f"time (the 200 s loop alone {loop.group(1) if loop else '?'}x)")
    beside(repeat)


def beside(repeat):
    """What the second core takes on in a 200 s run, in this process, in turns: its inputs drawn
    beside the loop (engine/feed.py) against up front, and the .mat hashed beside its write
    (cosim.setfiles._Digesting) against in line; wall and CPU, best of repeat."""
    sc = Scenario.load(SCENARIO, build_dir=ensure_fmus(("PmpPlant", "PmpController")))
    sc = sc.with_duration(200.0)
    ways = {"beside": (fast.FEED_STEPS, setfiles.THREADED_HASH),
            "up front / in line": (math.inf, math.inf)}
    got = {way: [] for way in ways}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(repeat):
            for way, (feed_steps, threaded_hash) in ways.items():
                fast.FEED_STEPS, setfiles.THREADED_HASH = feed_steps, threaded_hash
                w, c = time.perf_counter(), time.process_time()
                res = fast.run(sc)
                w1, c1 = time.perf_counter(), time.process_time()
                with StagedFiles(tmp) as st:
                    setfiles._write_file("mat", res, st, "run.mat")
                got[way].append((w1 - w, c1 - c, time.perf_counter() - w1,
                                 time.process_time() - c1))
                del res
        fast.FEED_STEPS, setfiles.THREADED_HASH = ways["beside"]
    print(f"   a 200 s run in this process, best of {repeat} in turns (load average "
          f"{os.getloadavg()[0]:.1f}): fast.run, then its .mat (368 MB) written and hashed")
    for way, rows in got.items():
        run_w, run_c, mat_w, mat_c = (min(col) for col in zip(*rows))
        print(f"     inputs and hash {way:18s} fast.run {run_w:6.3f} s (CPU {run_c:6.3f} s), "
              f".mat {mat_w:6.3f} s (CPU {mat_c:6.3f} s)")


def _batched(sc, plan):
    """engine.sweep.batched's path, timed: (rows, s in all, s in the compiled calls, CPU s)."""
    t, c = time.perf_counter(), time.process_time()
    b = batch.Batch(sc, plan)
    b.label = sw.controller_label(sc)
    runs, columns, _ = b.columns(plan)
    b.check(columns)
    rows = []
    for part in batch.sub_batches(b, len(runs)):
        rows += batch.step(b, runs[part], {k: c[part] for k, c in columns.items()},
                           sw.DEFAULT_METRICS)
    return rows, time.perf_counter() - t, b.loop_wall, time.process_time() - c


def sweeps(runs, repeat):
    sc = Scenario.load(SCENARIO, build_dir=ensure_fmus(("PmpPlant", "PmpController")))
    plan = sw.plan(sc, (), runs, [sw.parse_vary("plant.d=normal(1.0988,0.02)")], seed=1)
    some = plan[:min(runs, 300)]
    _batched(sc, plan[:8])  # compile (or load) the batched loop outside the timing
    with sw.no_cyclic_gc():
        one = min(_timed(lambda: [sw.run_one(sc, r, "fast", sw.DEFAULT_METRICS) for r in some])
                  for _ in range(repeat))
        got = [_batched(sc, plan) for _ in range(repeat)]
        whole = sc.with_duration(runs * sc.duration)
        single = min(_timed(lambda: [fast.run(whole, record="metrics").metrics_for(x)
                                     for x in whole.expect]) for _ in range(repeat))
    rows, t, loop, cpu = min(got, key=lambda g: g[1])
    same = _table(rows[:len(some)]) == _table([sw.run_one(sc, r, "fast", sw.DEFAULT_METRICS)
                                                for r in some])
    print(f"0c. {runs} Monte Carlo runs of {sc.duration:g} s ({SCENARIO.name}, plant.d varied, "
          f"each its own noise), best of {repeat}, in this process (load average "
          f"{os.getloadavg()[0]:.1f}; the batched runs' CPU {cpu / runs * 1e6:.1f} us a run)")
    print(f"   one by one (run_one)     {one / len(some) * 1e6:8.1f} us a run")
    print(f"   batched (engine.batch)   {t / runs * 1e6:8.1f} us a run: "
          f"{one / len(some) / (t / runs):.1f}x faster; its compiled calls "
          f"{loop / runs * 1e6:.1f} us, the rest {(t - loop) / runs * 1e6:.1f} us = "
          f"{100 * (t - loop) / loop:.0f} % of them (target 10 %)")
    print(f"   one fast run of {whole.duration:g} s (the same steps, metrics only) {single:.3f} s: "
          f"the batched runs take {t / single:.2f}x it (target 1.5x); the same rows as one by "
          f"one: {same}")


def _task_cpu(sc, runs):
    """(CPU s of this thread, page faults) of run_task over these runs: a worker's task."""
    import resource  # why: POSIX only, here
    c, f = time.thread_time(), resource.getrusage(resource.RUSAGE_THREAD).ru_minflt
    sw.run_task(sc, sw.Task(runs), "fast", tuple(sw.DEFAULT_METRICS))
    return time.thread_time() - c, resource.getrusage(resource.RUSAGE_THREAD).ru_minflt - f


def worker_cpu(runs, rounds=2):
    """The same 2,000-run tasks in a Dask worker and in this process, in turns task by task."""
    sc = Scenario.load(SCENARIO, build_dir=ensure_fmus(("PmpPlant", "PmpController")))
    tasks = sw.batches(sw.plan(sc, (), runs, [sw.parse_vary("plant.d=normal(1.0988,0.02)")],
                               seed=1), 1)
    with sw.client(1) as c:
        base = c.scatter(sc, broadcast=True, hash=False)
        c.submit(_task_cpu, base, tasks[0][:10], pure=False).result()  # the loop loaded
        _task_cpu(sc, tasks[0][:10])
        here, there = [], []
        for _ in range(rounds):
            for t in tasks:
                here.append(_task_cpu(sc, t))
                there.append(c.submit(_task_cpu, base, t, pure=False).result())
    n = rounds * runs
    cpu = {k: (sum(x for x, _ in v) / n * 1e6, sum(f for _, f in v) / len(v))
           for k, v in (("here", here), ("there", there))}
    print(f"0e. {runs} of those runs in tasks of {len(tasks[0])}, in turns in one Dask worker and "
          f"in this process (load average {os.getloadavg()[0]:.1f}): the task's thread CPU "
          f"{cpu['there'][0]:.1f} us a run in the worker ({cpu['there'][1]:.0f} page faults a "
          f"task) against {cpu['here'][0]:.1f} us here ({cpu['here'][1]:.0f})")


def _timed(f):
    t = time.perf_counter()
    f()
    return time.perf_counter() - t


def monte_carlo(plants):
    with tempfile.TemporaryDirectory() as tmp:
        cmd = ["sweep", SCENARIO, "--monte-carlo", plants, "--vary",
               "plant.d=normal(1.0988,0.02)", "--workers", "1", "-q", "-o", tmp]
        wall, out, cpu = _pmp(cmd, 1)
    print(f"0d. pmp sweep --monte-carlo {plants} --workers 1 (the 100 Hz scenario, one core): "
          f"{wall:.1f} s end to end, CPU {cpu:.1f} s with its worker (target 15 s for "
          f"100,000; load average {os.getloadavg()[0]:.1f}): {out.splitlines()[0]}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=2.0, help="simulated seconds (default 2)")
    ap.add_argument("--loop-duration", type=float, default=10.0,
                    help="simulated seconds for the loop-alone cost (default 10)")
    ap.add_argument("--repeat", type=int, default=3, help="best of N (default 3)")
    ap.add_argument("--runs", type=int, default=1000, help="sweep size (default 1000)")
    ap.add_argument("--skip-sweep", action="store_true", help="only the one-core figures")
    ap.add_argument("--skip-cli", action="store_true", help="no part 0 (start-up, results, "
                    "batched sweeps)")
    ap.add_argument("--batch-runs", type=int, default=4000, help="batched sweep size (4000)")
    ap.add_argument("--mc-plants", type=int, default=100000,
                    help="plants of the pmp sweep Monte Carlo (default 100000; 0 skips it)")
    a = ap.parse_args(argv)
    sc = Scenario.load(SCENARIO, build_dir=ensure_fmus(("PmpPlant", "PmpController")))
    if not a.skip_cli:
        startup(a.repeat)
        results(a.repeat)
        sweeps(a.batch_runs, a.repeat)
        worker_cpu(min(a.batch_runs, 20000))
        if a.mc_plants:
            monte_carlo(a.mc_plants)
    one_core(sc.with_duration(a.duration), a.repeat)
    loop_costs(sc.with_duration(a.loop_duration), 2 * a.repeat)
    if not a.skip_sweep:
        sweep_speedup(a.runs, max(5, a.repeat))


if __name__ == "__main__":  # LocalCluster's worker processes re-import this module
    main()
