"""Real-time factor of the master against a raw-ctypes floor, on one two-FMU closed loop.

    .venv/bin/python benchmarks/bench_master.py [--scenario S.toml | --fixtures |
                                                 --plant P.fmu --controller C.fmu]
                                                [--duration 2] [--repeat 5] [--breakdown]

Default: the scenario issue 3 names, "the 100 Hz IBW+MRAC scenario through both FMUs with full
recording": the repo's scenarios/tracking/sine_100hz_ibw_mrac.toml (controller mode 3 with its
frozen mu, the plant with its noise), FMUs from --build-dir, else
fmus.build.default_build_dir() (built there by ensure_fmus when missing), every input and output recorded (the file names no `record`), its duration replaced by
--duration (default 2 s, so the timing is stable; --duration 0 keeps the file's).

--libcosim: also the scenario exported as loop.ssp (`pmp export`), stepped by the master
(`pmp run loop.ssp`: Jacobi) and by DNV's libcosim (libcosimpy, simulate_until, no observer),
interleaved, step loops only (loading and initialisation outside both): µs a step side by side.

Master: `cosim.Master(sc).run()`, Gauss-Seidel at 10 kHz. Floor: the same fmi2 calls in the same
order with the same value counts, on the same FMUs (same ctypes prototypes, same parameters set
before initialization), against fixed preallocated arrays, with no recording, no status checks,
no time bookkeeping: what any Python master must pay. Ratio = master time / floor time.

--fixtures: the test fixtures (a first-order plant and a P controller, built into build/fixtures)
in a generated loop; --plant/--controller: two given FMUs, wired the same way: every controller
input named like a plant output is connected to it, and every plant input named like a controller
output; the reference (an 18 µm, 10 Hz sine around 18 µm) drives the controller's input
`--reference-input` (default r; an input r_next gets r[k+1]).
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from ctypes import addressof, c_double, c_int, c_uint
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # --fixtures imports the test tree, which is not installed

from cosim import Master, Scenario, ssp  # noqa: E402
from cosim.fmu import FmuInstance, read_model_info  # noqa: E402
from fmus.build import ensure_fmus  # noqa: E402
from pmp.export import loop_of, write  # noqa: E402


DEFAULT_SCENARIO = ROOT / "scenarios/tracking/sine_100hz_ibw_mrac.toml"


def fixture_fmus():
    # why here: the fixtures live in the test tree (a package); only --fixtures needs them
    from tests.cosim.fixtures.cosim_fixtures import build_fixture_fmus
    fx = build_fixture_fmus(ROOT / "build/fixtures", ["cosim_fx_plant", "cosim_fx_pcontrol"])
    return fx["cosim_fx_plant"], fx["cosim_fx_pcontrol"], "test fixtures"


def scenario_text(plant, ctrl, duration, ref_input):
    p, c = read_model_info(plant), read_model_info(ctrl)
    conns = [(f"plant.{o}", f"controller.{o}") for o in p.outputs if o in c.inputs]
    conns += [(f"controller.{o}", f"plant.{o}") for o in c.outputs if o in p.inputs]
    if not conns:
        raise SystemExit(f"no common names between {p.model_name} and {c.model_name}: "
                         "give --scenario")
    lines = [f"name = \"bench_master\"\nduration = {duration!r}\n",
             f"[[fmu]]\nname = \"controller\"\npath = {str(ctrl)!r}\n",
             f"[[fmu]]\nname = \"plant\"\npath = {str(plant)!r}\n"]
    lines += [f"[[connection]]\nfrom = \"{a}\"\nto = \"{b}\"\n" for a, b in conns]
    lines.append(f"[reference]\nkind = \"sine\"\namplitude = 18.0\nfrequency = 10.0\n"
                 f"to = \"controller.{ref_input}\"\n")
    return "\n".join(lines)


def floor_loop(sc, calls, instances):
    """Generate the master's per-step fmi2 call sequence as bare calls on fixed arrays."""
    env, keep, body = {"times": [k * sc.step_size for k in range(sc.n_steps)],
                       "h": sc.step_size}, [], []
    for j, fname, vrs in ((c.fmu, c.function, c.vrs) for c in calls):
        inst = instances[j]
        name = f"f{len(env)}"
        env[name] = inst.raw(fname)
        if fname == "fmi2DoStep":
            body.append(f"{name}({inst.component}, t, h, 1)")
            continue
        vr = (c_uint * len(vrs))(*vrs)
        val = (c_int * len(vrs))() if fname[-7:] in ("Integer", "Boolean") \
            else (c_double * len(vrs))()
        keep.extend([vr, val])
        body.append(f"{name}({inst.component}, {addressof(vr)}, {len(vrs)}, {addressof(val)})")
    src = ("def _factory(" + ", ".join(env) + "):\n    def _floor(n):\n"
           "        for k in range(n):\n            t = times[k]\n"
           + "".join(f"            {b}\n" for b in body) + "    return _floor\n")
    ns = {}
    exec(src, ns)
    return ns["_factory"](**env), keep


def _started(sc):
    instances = [FmuInstance(f.name, f.model) for f in sc.fmus]
    for inst, f in zip(instances, sc.fmus):
        if f.parameters:
            inst.set_values(f.parameters)
        inst.setup(0.0, sc.duration)
        inst.enter_initialization()
        inst.exit_initialization()
    return instances


def run_floor(sc, calls):
    instances = _started(sc)
    try:
        loop, keep = floor_loop(sc, calls, instances)
        t0 = time.perf_counter()
        loop(sc.n_steps)
        return time.perf_counter() - t0
    finally:
        for inst in instances:
            inst.free()


def breakdown(sc, calls, reps=5000):
    """Cost of each call of the step on its own (repeated at t = 0), in µs."""
    instances = _started(sc)
    out = []
    try:
        for j, fname, vrs in ((c.fmu, c.function, c.vrs) for c in calls):
            inst = instances[j]
            f = inst.raw(fname)
            if fname == "fmi2DoStep":
                args = (inst.component, 0.0, sc.step_size, 1)
            else:
                vr = (c_uint * len(vrs))(*vrs)
                val = (c_int * len(vrs))() if fname[-7:] in ("Integer", "Boolean") \
                    else (c_double * len(vrs))()
                args = (inst.component, addressof(vr), len(vrs), addressof(val))
            best = float("inf")
            for _ in range(3):
                t0 = time.perf_counter()
                for _ in range(reps):
                    f(*args)
                best = min(best, (time.perf_counter() - t0) / reps)
            out.append((inst.name, fname, len(vrs), 1e6 * best))
    finally:
        for inst in instances:
            inst.free()
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", type=Path, default=None,
                    help="scenario file (default: scenarios/tracking/sine_100hz_ibw_mrac.toml); "
                         "relative FMU paths resolve in --build-dir first")
    ap.add_argument("--build-dir", type=Path, default=None,
                    help="where the scenario's FMUs are (default: fmus.build.default_build_dir(), "
                         "the Pmp FMUs built there if missing)")
    ap.add_argument("--fixtures", action="store_true",
                    help="a generated loop on the test fixture FMUs instead of the scenario")
    ap.add_argument("--plant", type=Path, help="with --controller: a generated loop on these")
    ap.add_argument("--controller", type=Path)
    ap.add_argument("--reference-input", default="r")
    ap.add_argument("--duration", type=float, default=2.0,
                    help="simulated seconds per run (default 2; 0: the scenario's own)")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--breakdown", action="store_true", help="also time each call on its own")
    ap.add_argument("--libcosim", action="store_true",
                    help="also the master against libcosim on the scenario's loop.ssp")
    args = ap.parse_args(argv)
    if args.fixtures or (args.plant and args.controller):
        if args.fixtures:
            plant, ctrl, what = fixture_fmus()
        else:
            plant, ctrl, what = args.plant, args.controller, "given FMUs"
        sc = Scenario.from_text(scenario_text(plant, ctrl, args.duration or 2.0,
                                              args.reference_input), source="<bench>")
    else:
        path = args.scenario or DEFAULT_SCENARIO
        build = args.build_dir or ensure_fmus(("PmpPlant", "PmpController"))
        sc = Scenario.load(path, build_dir=build)
        what = f"{path.relative_to(ROOT) if path.is_relative_to(ROOT) else path}"
        if args.duration:
            sc = sc.with_duration(args.duration)
    sim = sc.duration
    m_times, f_times = [], []
    calls = 0
    for _ in range(args.repeat):  # interleaved, so load from other processes hits both alike
        t0 = time.perf_counter()
        master = Master(sc, progress=False)
        res = master.run()
        m_times.append((sim / res.metadata["real_time_factor"], time.perf_counter() - t0))
        calls = len(master.calls)
        f_times.append(run_floor(sc, master.calls))
    loop_best = min(t for t, _ in m_times)
    loop_med = statistics.median(t for t, _ in m_times)
    whole_best = min(w for _, w in m_times)
    f_best, f_med = min(f_times), statistics.median(f_times)
    n = sc.n_steps
    print(f"bench_master: {what}; {n} steps of {sc.step_size:g} s ({sim:g} s simulated), "
          f"{calls} fmi2 calls per step, {len(res.names)} signals recorded, "
          f"best/median of {args.repeat}")
    print(f"  master (step loop)   {sim / loop_best:6.2f}x real time  "
          f"(median {sim / loop_med:.2f}x)  {1e6 * loop_best / n:6.2f} µs/step")
    print(f"  master (whole run)   {sim / whole_best:6.2f}x real time  "
          "(incl. load, init, recording copy, teardown)")
    print(f"  raw ctypes floor     {sim / f_best:6.2f}x real time  (median {sim / f_med:.2f}x)  "
          f"{1e6 * f_best / n:6.2f} µs/step, {1e6 * f_best / n / calls:.2f} µs/call")
    print(f"  ratio master/floor   {loop_best / f_best:6.3f}  (median {loop_med / f_med:.3f}; "
          "target <= 1.25)")
    if args.breakdown:
        print("  each call alone (µs):")
        for inst, fname, n, us in breakdown(sc, master.calls):
            print(f"    {inst:12s} {fname:12s} {n:2d} values  {us:6.2f}")
    if args.libcosim:
        against_libcosim(sc, args.repeat)


def against_libcosim(sc, repeat):
    """The master and libcosim on the same loop.ssp, step loops only, interleaved."""
    # only --libcosim needs libcosimpy (a test dependency, loaded by the test tree's helper)
    from tests.pmp import libcosim_host as lc
    m, c = [], []
    with tempfile.TemporaryDirectory(prefix="bench_master_") as tmp:
        path = write(loop_of(sc, Path(tmp)), Path(tmp) / "loop.ssp")
        pkg = ssp.load(path)
        for _ in range(repeat):
            res = Master(pkg, progress=False).run()
            m.append(pkg.duration / res.metadata["real_time_factor"])
            ex = lc.execution(path, pkg.step_size)
            t0 = time.perf_counter()
            assert ex.simulate_until(lc.nanoseconds(pkg.duration))
            c.append(time.perf_counter() - t0)
            del ex  # frees its FMU instances before the next round
    n = pkg.n_steps
    print(f"  the same loop.ssp ({n} steps, Jacobi), step loop, best/median of {repeat}:")
    print(f"    pmp master         {1e6 * min(m) / n:7.1f} µs/step (median "
          f"{1e6 * statistics.median(m) / n:.1f})")
    print(f"    libcosim           {1e6 * min(c) / n:7.1f} µs/step (median "
          f"{1e6 * statistics.median(c) / n:.1f})")
    print(f"    ratio libcosim/master {min(c) / min(m):6.2f}")


if __name__ == "__main__":
    main()
