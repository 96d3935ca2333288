"""Identification on the hidden stage family: what a real stage has and the model may lack.

    .venv/bin/python benchmarks/bench_identify_stages.py [--stages 0,1,...] [--popsize 20]
        [--maxiter 200] [--rng 0] [--structure both|all|wide|auto|rbw]

(benchmarks/bench_identify.py runs this first.) Each of the 10 stages of
tests/identification/stages.py (an independent sub-stepped simulation: amplifier and sensor
poles, creep, asymmetry, delay, white and coloured noise, a 16-bit ADC) is measured on the
excitations and identified by `identification.identify` with the given settings (default:
`pmp identify`'s), side by side:
- rbw, before: the paper's class (RLS then output error) on the two standard excitations (the
  3 s 1 Hz sine, the 5 s 1..100 Hz sweep);
- auto: structure selection (the default of `pmp identify`) on the same two;
- wide, after: structure selection on the three that `pmp pipeline --plant` records on a stage
  of your own (pmp/experiments.py STAGE_EXCITATIONS: the two and the wide chirp to 3 kHz).
`both` is rbw and wide; `all` the three. Each fit's CPU seconds (OpenBLAS on one thread, as
`pmp` runs) and the load average are printed beside its wall time; the candidates table of the
first stage's last fit follows the tables.
The identified model (RBWIdentification.predict, whatever structure it chose) then predicts
unseen 1, 10, 50, 100 Hz sines and triangles; the table gives each one's RMS error over the
stage's noise RMS (tests/identification/stage_runs.py; <= 2 is the acceptance for the stages
inside the extended class). A failed identify is a row 'failed: <its message>'.

Prints, does not assert. The figures of today's identification are in the issue's closing note.
"""
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: as pmp/cli.py, and why

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests/ is not installed
from identification import identify  # noqa: E402
from tests.identification import stage_runs  # noqa: E402
from tests.identification.excitations import VALIDATION, WAVES  # noqa: E402
from tests.identification.stages import RECIPES, draw  # noqa: E402

SHORT = {"amplifier pole": "amp", "sensor pole": "sens", "delay": "dly",
         "fractional delay": "fdly", "creep (exponential)": "crX", "creep (logarithmic)": "crL",
         "quadratic": "quad", "asymmetric hysteresis": "asym", "cubic": "cub",
         "coloured noise": "col"}
KEYS = [(w, f) for w in WAVES for f in VALIDATION]


def effects(stage):
    return "+".join(SHORT[e] for e in stage.effects if e in SHORT)


def one_line(exc):
    text = " ".join(str(exc).split())
    return (text if isinstance(exc, str) else f"{type(exc).__name__}: {text}")[:160]


KINDS = {"rbw": ("rbw", False), "auto": ("auto", False), "wide": ("auto", True)}
TITLES = {"rbw": "before (structure rbw, sine + sweep): ",
          "auto": "structure auto, sine + sweep: ",
          "wide": "after (structure auto, sine + sweep + wide chirp): "}


def run_stage(index, hyper, wide=False):
    """(stage, (wall s, cpu s), ratios or None, note, model or None)."""
    stage = draw(index)
    recs = stage_runs.identification_records(index, wide)
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        model = identify(*recs, **hyper)
    except Exception as exc:  # a failed identification is a result of this benchmark
        seconds = (time.perf_counter() - t0, time.process_time() - c0)
        return stage, seconds, None, "failed: " + one_line(exc), None
    seconds = (time.perf_counter() - t0, time.process_time() - c0)
    ratios = stage_runs.prediction_ratios(index, lambda u: stage_runs.model_output(model, u))
    warnings = getattr(model, "warnings_", [])
    fn, zeta = getattr(model, "fn_", float("nan")), getattr(model, "zeta_", float("nan"))
    note = f"fn {fn:.0f} Hz zeta {zeta:.3f}"
    if getattr(model, "structure_", None) is not None:
        a = model.adequacy_
        note = (f"{model.structure_.label}; residual {a['ratio']:.2f}x the noise "
                f"({1e3 * a['noise_um']:.1f} nm from the data); " + note)
    if warnings:
        note += f"; {len(warnings)} warning(s): " + one_line(warnings[0])[:80]
    return stage, seconds, ratios, note, model


def candidates(index, model):
    """The candidates table of one fit (as `pmp identify` prints it) and its linear stage's."""
    print(f"\n== candidates of stage {index} ({effects(draw(index))}), held-out = the last 20 % "
          "of each record")
    print(f"{'candidate':<46}{'params':>7}{'fit nm':>9}{'held nm':>9}  bounds")
    for c in model.candidates_:
        mark = "*" if c["structure"] == model.structure_.label else " "
        print(f"{mark}{c['structure']:<45}{c['n_parameters']:7d}"
              f"{1e3 * c['estimation_rms_um']:9.2f}{1e3 * c['held_out_rms_um']:9.2f}  "
              + (", ".join(c["at_bound"]) or "-"))
    print("linear stage (G alone on the linear record): " + ", ".join(
        f"order {2 + r['poles']} delay {r['delay']}: {1e3 * r['held_out_rms_um']:.1f}"
        for r in model.linear_candidates_) + " nm held-out")


def report(rows, title=""):
    print(f"\n== {title}RMS(prediction - measured) / noise RMS on unseen runs (first period "
          "skipped)")
    head = "".join(f"{w[:3] + str(f):>8}" for w, f in KEYS)
    print(f"{'stage':>5} {'class':<7} {'effects':<34}{'wall s':>7}{'cpu s':>6}{head}{'worst':>8}"
          "  note")
    for stage, (wall, cpu), ratios, note, _ in rows:
        where = "inside" if stage.inside else "outside"
        cells = ("".join(f"{ratios[k]:8.2f}" for k in KEYS) + f"{max(ratios.values()):8.2f}"
                 if ratios else f"{'-':>8}" * (len(KEYS) + 1))
        print(f"{stage.index:5d} {where:<7} {effects(stage):<34}{wall:7.1f}{cpu:6.1f}{cells}  "
              f"{note}")
    noise = ", ".join(f"{s.index}: {1e3 * s.noise_white:.1f}"
                      + (f"+{1e3 * s.noise_coloured:.1f}c" if s.noise_coloured else "")
                      for s, *_ in rows)
    print(f"noise [nm] (white + coloured): {noise}")


def add_arguments(ap):
    ap.add_argument("--stages", default=",".join(str(i) for i in range(len(RECIPES))),
                    help="comma-separated stage indices (default: all 10)")
    ap.add_argument("--popsize", type=int, default=20)
    ap.add_argument("--maxiter", type=int, default=200)
    ap.add_argument("--rng", type=int, default=0)
    ap.add_argument("--structure", choices=("both", "all", *KINDS), default="both",
                    help="rbw: before (the paper's class); wide: after (structure selection on "
                         "the three excitations); auto: structure selection on the two; both: "
                         "rbw and wide; all: the three")


def run(args):
    kinds = {"both": ("rbw", "wide"), "all": tuple(KINDS)}.get(args.structure, (args.structure,))
    tables = {k: [] for k in kinds}
    for index in (int(s) for s in args.stages.split(",")):
        for kind in kinds:
            structure, wide = KINDS[kind]
            hyper = dict(popsize=args.popsize, maxiter=args.maxiter, rng=args.rng,
                         structure=structure)
            row = run_stage(index, hyper, wide)
            tables[kind].append(row)
            stage, (wall, cpu), ratios, note, _ = row
            worst = f"worst {max(ratios.values()):.2f} x noise" if ratios else note
            print(f"stage {index} ({effects(stage)}) [{kind}]: {wall:.1f} s wall, {cpu:.1f} s "
                  f"CPU, load {os.getloadavg()[0]:.1f}, {worst}", flush=True)
    for kind, rows in tables.items():
        report(rows, TITLES[kind])
    last = tables[kinds[-1]][0]
    if last[4] is not None and getattr(last[4], "candidates_", None):
        candidates(last[0].index, last[4])
    return tables


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_arguments(ap)
    run(ap.parse_args(argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
