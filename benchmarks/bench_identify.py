"""Identification benchmarks: the hidden stage family before and after (issue 16), `pmp identify`'s
time on the two standard files, and hidden platforms before and after the output-error
refinement (issue 8).

    .venv/bin/python benchmarks/bench_identify.py [--stages 0,1,...] [--structure both|all|...]
        [--skip-family] [--skip-cli] [--skip-60s] [--platforms 0] [--seed0 1] [--popsize 20]
        [--maxiter 200] [--skip-fmu]

1. The family (benchmarks/bench_identify_stages.py, run from here with its options): each of the
   10 stages of tests/identification/stages.py identified before (the paper's class on the two
   standard excitations) and after (structure selection on the three excitations `pmp pipeline
   --plant` records), and the unseen 1-100 Hz sines and triangles predicted, in units of the
   stage's noise; the candidates table of the first stage.
2. `pmp identify` (structure auto, the default) on the two standard files of the default
   platform (`pmp pipeline`'s recordings: the virtual rig with 10 nm noise), as a user runs it:
   wall clock, CPU seconds of the process, load average.
3. A 60 s recording of the sine (and the 5 s sweep) of a hidden platform through `pmp identify`.
4. `--platforms N` (default 0) platforms drawn by tests/identification/platform.py (fn 500-1500
   Hz, zeta 0.3-0.8, Bouc-Wen inside the search bounds), simulated independently of the model
   core (the continuous model, finely sub-stepped, 5 nm noise, 16-bit ADC); identified from the
   two standard excitations without (`refine=False`) and with the refinement. Prints
   per-parameter relative errors, G's phase error at 100 Hz, and the validation table: RMS of
   the model's prediction against unseen 1, 10, 50, 100 Hz sine and triangle runs, in units of
   the noise RMS (the acceptance asks <= 2). The predictions are PmpPlant.fmu's with the
   identified [plant] table through the master, unless --skip-fmu (then the model core's
   RBWPlant, which the FMU runs).

Prints, does not assert. The default BW fit's time (moved here from the tests) is printed first.
"""
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy, as pmp/cli.py (and why there)

import argparse  # noqa: E402
import resource  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests/ is not installed
sys.path.insert(0, str(Path(__file__).resolve().parent))  # the family's benchmark beside this

import numpy as np  # noqa: E402

import bench_identify_stages  # noqa: E402
from cosim.references import Sine, Triangle  # noqa: E402
from fmus.pmp_model import RBWPlant  # noqa: E402
from fmus.pmp_model.bouc_wen import BoucWen  # noqa: E402
from fmus.pmp_model.linear import DT, LinearBlock  # noqa: E402
from fmus.pmp_model.recording import Recording, write_csv  # noqa: E402
from identification.fit import fit_bouc_wen, identify  # noqa: E402
from pmp.experiments import IDENT_SINE  # noqa: E402
from tests.identification.excitations import ident_sine, ident_sweep  # noqa: E402
from tests.identification.platform import NOISE_UM, draw, measure, plant_scenario, simulate  # noqa: E402

NAMES = ("d", "alpha", "beta", "gamma", "fn", "zeta")
VALIDATION = {1: 2.0, 10: 0.3, 50: 0.1, 100: 0.05}
BUILD = {"dir": None}  # the FMU folder, once built


def bw_fit_time():
    u = IDENT_SINE.sample(30000, DT)
    y = LinearBlock.second_order(1500.0, 0.7).simulate(BoucWen().simulate(u))
    fit_bouc_wen(u[:100], y[:100], maxiter=1, popsize=4)  # compile or load the numba cache
    t0 = time.perf_counter()
    res = fit_bouc_wen(u, y)
    seconds = time.perf_counter() - t0
    print(f"default BW fit: {res.nfev} evaluations of {res.samples} samples in {seconds:.2f} s "
          f"({res.nfev * res.samples / seconds:.3g} model steps/s)")


def recordings(platform, sine_seconds=3.0):
    excitations = (("sine", ident_sine(sine_seconds)), ("sweep", ident_sweep(5.0)))
    return [Recording(t, u, measure(simulate(platform, u), 100 + i), source=name)
            for i, (name, (t, u)) in enumerate(excitations)]


def predict_core(values, u):
    return RBWPlant.from_parameters(**values).simulate(u)[0]


def predict_fmu(model, u, work):
    """PmpPlant.fmu with the identified [plant] table, driven by u as a CSV reference."""
    from cosim import Scenario, run  # the master only when the FMU path is measured
    params = model.write(Path(work) / "params.toml")
    traj = Path(work) / "u.csv"
    np.savetxt(traj, np.column_stack([np.arange(len(u)) * DT, u]), delimiter=",",
               header="t,r", comments="")
    sc = Path(work) / "v.toml"
    sc.write_text(plant_scenario(len(u) * DT, params, "PmpPlant.fmu", reference=f'''
kind = "csv"
file = "{traj}"
extrapolate = "hold"'''))
    res = run(Scenario.load(sc, build_dir=BUILD["dir"]), progress=False)
    return np.asarray(res.signals["plant.y"])[:len(u)]


def validation(platform, model, use_fmu, work):
    """{(wave, f): RMS of prediction - measured over the noise RMS}, first period skipped."""
    values = {**model.bw_, "fn": model.fn_, "zeta": model.zeta_}
    out = {}
    for wave, cls in (("sine", Sine), ("triangle", Triangle)):
        for f, seconds in VALIDATION.items():
            u = cls(amplitude=18.0, frequency=f).sample(int(round(seconds / DT)), DT)
            truth = simulate(platform, u)
            measured = measure(truth, 1000 + f)
            pred = predict_fmu(model, u, work) if use_fmu else predict_core(values, u)
            k = int(round(1.0 / f / DT))
            noise = np.sqrt(np.mean((measured - truth)[k:] ** 2))
            out[(wave, f)] = np.sqrt(np.mean((pred - measured)[k:] ** 2)) / noise
    return out


def platforms(args):
    if not args.skip_fmu:
        from fmus.build import ensure_fmus  # (as in predict_fmu)
        BUILD["dir"] = ensure_fmus(["PmpPlant"])
    rows = {False: [], True: []}
    for seed in range(args.seed0, args.seed0 + args.platforms):
        p = draw(seed)
        recs = recordings(p)
        for refine in (False, True):
            t0 = time.perf_counter()
            m = identify(*recs, rng=0, popsize=args.popsize, maxiter=args.maxiter, refine=refine)
            seconds = time.perf_counter() - t0
            got = {**m.bw_, "fn": m.fn_, "zeta": m.zeta_}
            err = {k: 100.0 * (got[k] / getattr(p, k) - 1.0) for k in NAMES}
            err["phase100"] = m.fit_["phase_deg_100hz"] - p.phase_deg(100.0)
            with tempfile.TemporaryDirectory() as work:
                val = validation(p, m, not args.skip_fmu, work)
            rows[refine].append((seed, p, err, val, seconds))
            print(f"platform {seed} ({'after' if refine else 'before'}): fn {p.fn:.0f} Hz "
                  f"zeta {p.zeta:.3f}; worst parameter {max(abs(err[k]) for k in NAMES):.3f} %, "
                  f"phase@100 {err['phase100']:+.4f} deg, worst validation "
                  f"{max(val.values()):.2f} x noise, {seconds:.1f} s", flush=True)
    for refine in (False, True):
        report(rows[refine], "after (output-error refinement)" if refine else
               "before (CMTPDE/RLS only)")


def report(rows, title):
    print(f"\n== {title}: relative errors [%], phase error at 100 Hz [deg]")
    print("seed " + "".join(f"{k:>9}" for k in NAMES) + f"{'phase100':>10}{'time s':>8}")
    for seed, _, err, _, seconds in rows:
        print(f"{seed:4d} " + "".join(f"{err[k]:+9.3f}" for k in NAMES)
              + f"{err['phase100']:+10.5f}{seconds:8.1f}")
    worst = {k: max(abs(r[2][k]) for r in rows) for k in (*NAMES, "phase100")}
    print("max  " + "".join(f"{worst[k]:9.3f}" for k in NAMES) + f"{worst['phase100']:10.5f}")
    keys = list(rows[0][3])
    print(f"-- validation: RMS(prediction - measured) / noise RMS ({NOISE_UM * 1e3:g} nm + ADC)")
    print("seed " + "".join(f"{w[:3] + str(f) + 'Hz':>9}" for w, f in keys))
    for seed, _, _, val, _ in rows:
        print(f"{seed:4d} " + "".join(f"{val[k]:9.2f}" for k in keys))
    print("max  " + "".join(f"{max(r[3][k] for r in rows):9.2f}" for k in keys))


def timed_identify(paths, label):
    """`pmp identify PATHS` in a child process: wall clock, its CPU seconds, the load average."""
    with tempfile.TemporaryDirectory() as d:
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "pmp.cli", "identify", *map(str, paths),
                               "-o", str(Path(d) / "p.toml"), "-q"], capture_output=True,
                              text=True)
        seconds = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    status = "ok" if proc.returncode == 0 else f"FAILED: {proc.stderr.strip()[-300:]}"
    print(f"pmp identify, {label}: {seconds:.1f} s wall clock, {cpu:.1f} s CPU, load average "
          + " ".join(f"{x:.1f}" for x in os.getloadavg()) + f" ({status})", flush=True)


def standard_files_time():
    """The default platform's two standard recordings, as `pmp pipeline` records them."""
    from fmus.build import ensure_fmus  # (the FMUs only when this part runs)
    from pmp.experiments import FMUS  # (as above)
    from pmp.pipeline import record  # (as above)
    with tempfile.TemporaryDirectory() as d:
        paths = record(d, ensure_fmus(FMUS), {})
        timed_identify(paths, "the default platform's two standard files (3 s sine, 5 s sweep)")


def cli_time(sine_seconds, label):
    p = draw(0)
    with tempfile.TemporaryDirectory() as d:
        paths = []
        for rec in recordings(p, sine_seconds):
            path = Path(d) / f"{rec.source}.csv"
            write_csv(path, rec.t, rec.u, rec.y)
            paths.append(str(path))
        timed_identify(paths, label)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    bench_identify_stages.add_arguments(ap)
    ap.add_argument("--skip-family", action="store_true")
    ap.add_argument("--platforms", type=int, default=0)
    ap.add_argument("--seed0", type=int, default=1)
    ap.add_argument("--skip-cli", action="store_true")
    ap.add_argument("--skip-60s", action="store_true")
    ap.add_argument("--skip-fmu", action="store_true")
    args = ap.parse_args(argv)
    bw_fit_time()
    if not args.skip_cli:
        standard_files_time()
    if not args.skip_60s:
        cli_time(60.0, "a hidden platform's 60 s sine and 5 s sweep")
    if not args.skip_family:
        bench_identify_stages.run(args)
    if args.platforms:
        platforms(args)


if __name__ == "__main__":
    main()
