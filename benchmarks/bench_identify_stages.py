"""Identification on the hidden stage family: what a real stage has and the model may lack.

    .venv/bin/python benchmarks/bench_identify_stages.py [--stages 0,1,...] [--popsize 20]
        [--maxiter 200] [--rng 0] [--structure both|auto|rbw]

Each of the 10 stages of tests/identification/stages.py (an independent sub-stepped simulation:
amplifier and sensor poles, creep, asymmetry, delay, white and coloured noise, a 16-bit ADC) is
measured on the two standard excitations (the 3 s 1 Hz sine, the 5 s 1..100 Hz sweep) and
identified by `identification.identify` with the given settings (default: `pmp identify`'s),
before (`structure="rbw"`: the paper's class, RLS then output error) and after
(`structure="auto"`: structure selection, the default of `pmp identify`), side by side.
The identified model (RBWIdentification.predict, whatever structure it chose) then predicts
unseen 1, 10, 50, 100 Hz sines and triangles; the table gives each one's RMS error over the
stage's noise RMS (tests/identification/stage_runs.py; <= 2 is the acceptance for the stages
inside the extended class). A failed identify is a row 'failed: <its message>'.

Prints, does not assert. The figures of today's identification are in the issue's closing note.
"""
import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests/ is not installed
from identification import identify
from tests.identification import stage_runs
from tests.identification.excitations import VALIDATION, WAVES
from tests.identification.stages import RECIPES, draw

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


def run_stage(index, hyper):
    """(stage, seconds, ratios or None, note)."""
    stage = draw(index)
    sine, sweep = stage_runs.identification_pair(index)
    t0 = time.perf_counter()
    try:
        model = identify(sine, sweep, **hyper)
    except Exception as exc:  # a failed identification is a result of this benchmark
        return stage, time.perf_counter() - t0, None, "failed: " + one_line(exc)
    seconds = time.perf_counter() - t0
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
    return stage, seconds, ratios, note


def report(rows, title=""):
    print(f"\n== {title}RMS(prediction - measured) / noise RMS on unseen runs (first period "
          "skipped)")
    head = "".join(f"{w[:3] + str(f):>8}" for w, f in KEYS)
    print(f"{'stage':>5} {'class':<7} {'effects':<34}{'fit s':>7}{head}{'worst':>8}  note")
    for stage, seconds, ratios, note in rows:
        where = "inside" if stage.inside else "outside"
        cells = ("".join(f"{ratios[k]:8.2f}" for k in KEYS) + f"{max(ratios.values()):8.2f}"
                 if ratios else f"{'-':>8}" * (len(KEYS) + 1))
        print(f"{stage.index:5d} {where:<7} {effects(stage):<34}{seconds:7.1f}{cells}  {note}")
    noise = ", ".join(f"{s.index}: {1e3 * s.noise_white:.1f}"
                      + (f"+{1e3 * s.noise_coloured:.1f}c" if s.noise_coloured else "")
                      for s, *_ in rows)
    print(f"noise [nm] (white + coloured): {noise}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--stages", default=",".join(str(i) for i in range(len(RECIPES))),
                    help="comma-separated stage indices (default: all 10)")
    ap.add_argument("--popsize", type=int, default=20)
    ap.add_argument("--maxiter", type=int, default=200)
    ap.add_argument("--rng", type=int, default=0)
    ap.add_argument("--structure", choices=("both", "auto", "rbw"), default="both",
                    help="rbw: before (the paper's class); auto: after (structure selection)")
    args = ap.parse_args(argv)
    kinds = ("rbw", "auto") if args.structure == "both" else (args.structure,)
    tables = {k: [] for k in kinds}
    for index in (int(s) for s in args.stages.split(",")):
        for kind in kinds:
            hyper = dict(popsize=args.popsize, maxiter=args.maxiter, rng=args.rng, structure=kind)
            row = run_stage(index, hyper)
            tables[kind].append(row)
            stage, seconds, ratios, note = row
            worst = f"worst {max(ratios.values()):.2f} x noise" if ratios else note
            print(f"stage {index} ({effects(stage)}) [{kind}]: {seconds:.1f} s, {worst}",
                  flush=True)
    for kind, rows in tables.items():
        report(rows, {"rbw": "before (structure rbw): ", "auto": "after (structure auto): "}[kind])
    return 0


if __name__ == "__main__":
    sys.exit(main())
