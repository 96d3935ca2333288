"""`identify` command: recordings in, TOML parameter file out (and a Table 1 validation).

    python -m identification.cli identify SINE.csv SWEEP.csv [-o params.toml]
        [--validate FILE...] [--json]

`add_identify_parser(subparsers)` registers the same command in another argparse program
(pmp/cli.py). The heavy imports (numba, scipy) happen only when the command runs.
"""
import argparse
import json
import math
import os
import sys


def add_identify_parser(subparsers):
    """Register `identify` on an argparse subparsers object; returns its parser."""
    p = subparsers.add_parser(
        "identify", help="identify BW, linear block, IBW and PI parameters from recordings",
        description="Identify the RBW model (BW by CMTPDE, linear block by RLS), the inverse BW "
                    "and PI weights from a 1 Hz identification sine and a 1..100 Hz swept sine "
                    "(CSV with header t,u,y or .mat; 10 kHz). Which file is which is told from "
                    "the input's frequency.")
    p.add_argument("data", nargs="+", metavar="DATA",
                   help="the two recordings: the 1 Hz sine and the swept sine (any order); a "
                        "scenario (.toml) is run through the master and its u, y recorded")
    p.add_argument("-o", "--output", default="params.toml",
                   help="parameter file to write (default: %(default)s)")
    p.add_argument("--validate", nargs="+", default=[], metavar="FILE",
                   help="validation recordings: BW-only and RBW errors (Table 1) and a PNG")
    p.add_argument("--plot", metavar="PNG",
                   help="validation figure (default: OUTPUT stem + '-validation.png')")
    p.add_argument("--json", action="store_true", help="print JSON instead of tables")
    p.add_argument("--column", action="append", default=[], metavar="SIGNAL=NAME",
                   help="column or variable name of t, u or y, e.g. --column y=disp_um")
    p.add_argument("--signals", metavar="u=FMU.VAR,y=FMU.VAR",
                   help="for a scenario (.toml) given as DATA: which recorded signals are u and y "
                        "(default: the FMU with outputs u and y, else the one with input u and "
                        "output y)")
    p.add_argument("--build-dir", help="where a scenario's FMUs are (default $PMP_BUILD_DIR, "
                                        "else build/fmus)")
    p.add_argument("--seed", type=int, default=0, help="CMTPDE seed (default: %(default)s)")
    p.add_argument("--popsize", type=int, default=20,
                   help="CMTPDE population size D, each of two (default: %(default)s)")
    p.add_argument("--maxiter", type=int, default=200,
                   help="CMTPDE generations Gmax (default: %(default)s)")
    p.set_defaults(func=run_identify)
    return p


def _signals(text):
    """'u=daq.u,y=daq.y' -> {"u": "daq.u", "y": "daq.y"}."""
    if not text:
        return None
    out = {}
    for item in text.split(","):
        sig, sep, name = item.partition("=")
        if not sep or sig.strip() not in ("u", "y") or "." not in name:
            raise ValueError(f"--signals {text!r}: expected u=FMU.VAR,y=FMU.VAR")
        out[sig.strip()] = name.strip()
    return out


def _columns(items):
    cols = {}
    for item in items:
        sig, sep, name = item.partition("=")
        if not sep or sig.strip() not in ("t", "u", "y") or not name.strip():
            raise ValueError(f"--column {item!r}: expected SIGNAL=NAME with SIGNAL t, u or y")
        cols[sig.strip()] = name.strip()
    return cols


def _strict(x):
    """NaN and inf (e.g. fn of a real-pole estimate) as null: strict JSON has neither."""
    if isinstance(x, dict):
        return {k: _strict(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_strict(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def run_identify(args, out=None):
    """Handler of `identify`; returns the exit code (0 ok, 2 bad input)."""
    out = out or sys.stdout
    try:
        # numba, scipy and the master load only when the command runs (`pmp --help` stays fast)
        from .data import classify, load_recording
        from .fit import RBWIdentification
        from .report import format_validation

        cols = _columns(args.column)
        signals = _signals(getattr(args, "signals", None))

        def load(path):
            # a scenario is run through the master (a DAQ FMU, the virtual platform or a rig
            # bridge); anything else is a recording file
            if str(path).endswith(".toml"):
                from cosim.cli import default_build_dir  # --build-dir, $PMP_BUILD_DIR, build/fmus
                from .record import record_scenario
                return record_scenario(
                    path, build_dir=default_build_dir(getattr(args, "build_dir", None)),
                    signals=signals)
            return load_recording(path, columns=cols)

        recs = [load(path) for path in args.data]
        # the validation recordings too, before the fit: a wrong path fails at once, writes nothing
        vrecs = [load(path) for path in args.validate]
        kinds = {}
        for rec in recs:
            kinds.setdefault(classify(rec), []).append(rec)
        if len(recs) != 2 or len(kinds.get("sine", [])) != 1 or len(kinds.get("sweep", [])) != 1:
            found = ", ".join(f"{r.source} ({classify(r)})" for r in recs)
            raise ValueError(f"identify needs one 1 Hz sine and one swept-sine recording; got {found}")
        model = RBWIdentification(rng=args.seed, popsize=args.popsize, maxiter=args.maxiter)
        model.fit(kinds["sine"][0], kinds["sweep"][0])
        model.write(args.output)
        rows, plot = [], None
        if vrecs:
            rows = model.validate(vrecs)
            plot = args.plot or os.path.splitext(args.output)[0] + "-validation.png"
            model.plot_validation(vrecs, plot)
    except (ValueError, OSError) as exc:
        print(f"identify: error: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:  # an FMU failed while recording through the master (FMUError)
        print(f"identify: error: {exc}", file=sys.stderr)
        return 1
    if args.json:
        doc = {"parameters": model.to_dict(), "validation": rows, "output": args.output,
               "plot": plot, "timings_s": model.timings_}
        json.dump(_strict(doc), out, indent=2)
        out.write("\n")
    else:
        out.write(model.summary() + "\n")
        out.write(f"\nwritten: {args.output}\n")
        if rows:
            out.write("\nvalidation (model output vs measured y, first period skipped)\n")
            out.write(format_validation(rows) + "\n")
            out.write(f"figure: {plot}\n")
    return 0


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m identification.cli")
    sub = parser.add_subparsers(dest="command", required=True)
    add_identify_parser(sub)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
