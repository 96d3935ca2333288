"""The paper's 10 kHz closed loop in real time on this machine, against its floor (docs/rig.md,
"Real time"): no timed test, figures.

    .venv/bin/python benchmarks/bench_realtime.py [--seconds 60] [--cpu 1] [--rt-priority 0]
                                                  [--no-load | --load-only] [--build-dir DIR]

Each path runs --seconds at 10 kHz, first on a quiet other core, then with a CPU-bound process
pinned to the other core (`while True: pass`), side by side in one run:

- floor (before, after): engine.realtime.bare_loop, a compiled loop that only waits for its
  deadlines, in this process pinned to --cpu, at --rt-priority, gc off, memory locked;
- target: `pmp run rig/sine_10hz_ibw_mrac.toml --on-rig` against `pmp rig serve --backend sim`
  with the loop pinned to --cpu at --rt-priority (controller + backend in the rig's loop);
- master --real-time: the same scenario through the master paced to the wall clock (this
  process pinned to --cpu at --rt-priority), PmpBridge.fmu in op_mode "srt" against `pmp rig
  serve` (whose own SRT clock is not pinned).

Printed for each: late samples (started more than one period after the deadline), lateness
p50/p99/p999/max and the u->y latency (a sample's start to its y in hand: target, the rig's
controller + apply; master, the controller FMU's step + the bridge's, which waits for the rig's
next y). The lateness of every path is measured the same way (cosim.realtime).
"""
import argparse
import contextlib
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # a script: the repository's packages without installing

from cosim import Scenario, run  # noqa: E402
from cosim.realtime import realtime_process, timing_report  # noqa: E402
from engine.realtime import bare_loop  # noqa: E402
from fmus.build import ensure_fmus  # noqa: E402
from rig.onrig import RigRunError, run_on_rig  # noqa: E402

SCENARIO = ROOT / "scenarios" / "rig" / "sine_10hz_ibw_mrac.toml"


def free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def rig(tmp, *extra):
    port = free_port()
    err = Path(tmp) / f"rig-{port}.err"
    with open(err, "w") as fh:
        proc = subprocess.Popen([sys.executable, "-m", "rig.cli", "rig", "serve", "--port", str(port),
                                 "--log-dir", str(Path(tmp) / f"logs-{port}"), "--duration", "900",
                                 "--late-burst", "1000000000", *extra],
                                cwd=ROOT, stderr=fh, stdout=subprocess.DEVNULL)
    try:
        t0 = time.monotonic()
        while "serving" not in err.read_text():
            if proc.poll() is not None or time.monotonic() - t0 > 30:
                raise SystemExit(f"rig server did not start: {err.read_text()}")
            time.sleep(0.05)
        yield port
    finally:
        proc.terminate()
        proc.wait(20)


@contextlib.contextmanager
def cpu_load(cpu):
    """A CPU-bound process pinned to `cpu` (None: no load)."""
    if cpu is None:
        yield
        return
    proc = subprocess.Popen([sys.executable, "-c", f"import os; os.sched_setaffinity(0, {{{cpu}}})\n"
                             "while True: pass"])
    try:
        time.sleep(0.5)
        yield
    finally:
        proc.kill()
        proc.wait()


@contextlib.contextmanager
def pinned(cpu):  # noqa: D401 (the collecting master of the target path)
    old = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {cpu})
    try:
        yield
    finally:
        os.sched_setaffinity(0, old)


def floor(n, cpu, rt_priority):
    with realtime_process(cpu, rt_priority):
        return timing_report(bare_loop(n), 100_000)


def target(sc, tmp, cpu, rt_priority, other):
    with rig(tmp, "--cpu", str(cpu), "--rt-priority", str(rt_priority)) as port:
        with pinned(other):  # the collecting master off the loop's core
            try:
                return run_on_rig(sc, f"127.0.0.1:{port}").metadata["real_time"]
            except RigRunError as e:  # the samples so far, and why
                print(f"  (target run ended early: {e})")
                return e.result.metadata["real_time"]


def master(sc, tmp, cpu, rt_priority):
    with rig(tmp) as port:
        bridged = sc.with_parameters({"plant.port": port, "plant.op_mode": "srt"})
        with realtime_process(cpu, rt_priority):  # the master's process as the target's loop
            return run(bridged, progress=False, real_time=True).metadata["real_time"]


def row(label, rt):
    if not rt["samples"]:
        return f"{label:32s} no samples"
    lat, busy = rt["lateness_us"], rt.get("busy_us")
    pct = 100.0 * rt["late_samples"] / max(1, rt["samples"])
    uy = f"{busy['p50']:8.1f} {busy['p99']:8.1f} {busy['max']:9.1f}" if busy else f"{'-':>8} {'-':>8} {'-':>9}"
    return (f"{label:32s} {rt['late_samples']:7d} {pct:6.2f} {lat['p50']:8.1f} {lat['p99']:9.1f} "
            f"{lat['p999']:9.1f} {lat['max']:9.1f} {rt['late_burst_max']:6d}   {uy}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="each path's run (default 60 s)")
    ap.add_argument("--cpu", type=int, default=1, help="the loops' CPU (default 1)")
    ap.add_argument("--rt-priority", type=int, default=0, help="SCHED_FIFO priority (default 0: off)")
    ap.add_argument("--no-load", action="store_true", help="only without the CPU-bound process")
    ap.add_argument("--load-only", action="store_true", help="only with the CPU-bound process")
    ap.add_argument("--build-dir", default=None)
    args = ap.parse_args(argv)
    other = next((c for c in sorted(os.sched_getaffinity(0)) if c != args.cpu), args.cpu)
    build_dir = ensure_fmus(["PmpController", "PmpBridge"], args.build_dir)
    sc = Scenario.load(SCENARIO, build_dir=build_dir).with_duration(args.seconds)
    n = sc.n_steps
    loads = [None, other] if not (args.no_load or args.load_only) else ([None] if args.no_load else [other])
    print(f"{n} samples at 10 kHz per path; loop on CPU {args.cpu}, SCHED_FIFO {args.rt_priority or 'off'}; "
          f"load average {os.getloadavg()[0]:.1f}")
    print(f"{'path':32s} {'late':>7s} {'%':>6s} {'p50 us':>8s} {'p99 us':>9s} {'p999 us':>9s} {'max us':>9s} "
          f"{'burst':>6s}   {'u->y p50':>8s} {'p99':>8s} {'max':>9s}")
    with tempfile.TemporaryDirectory() as tmp:
        for load in loads:
            tag = "no load" if load is None else f"CPU-bound on CPU {load}"
            with cpu_load(load):
                print(row(f"floor before ({tag})", floor(n, args.cpu, args.rt_priority)), flush=True)
                print(row(f"target ({tag})", target(sc, tmp, args.cpu, args.rt_priority, other)), flush=True)
                print(row(f"master --real-time ({tag})", master(sc, tmp, args.cpu, args.rt_priority)),
                      flush=True)
                print(row(f"floor after ({tag})", floor(n, args.cpu, args.rt_priority)), flush=True)


if __name__ == "__main__":
    main()
