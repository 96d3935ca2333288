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

from fmus.pmp_model.files import check_output_file


def add_identify_parser(subparsers):
    """Register `identify` on an argparse subparsers object; returns its parser."""
    p = subparsers.add_parser(
        "identify", help="identify BW, linear block, IBW and PI parameters from recordings",
        description="Identify the RBW model (BW by CMTPDE, linear block by RLS), the inverse BW "
                    "and PI weights from a 1 Hz identification sine and a 1..100 Hz swept sine "
                    "(CSV with header t,u,y or .mat; 10 kHz). Which file is which is told from "
                    "the input's frequency.")
    p.add_argument("data", nargs="+", metavar="DATA",
                   help="the recordings: the 1 Hz sine and the 1..100 Hz swept sine, and for a "
                        "stage of your own the wide chirp to 3 kHz (pmp pipeline --plant "
                        "records it; any order: told by the input); a scenario (.toml) is run "
                        "through the master and its u, y recorded")
    p.add_argument("-o", "--out", "--output", dest="output", default="params.toml",
                   metavar="FILE", help="parameter FILE to write, checked before the fit "
                                        "(default: %(default)s)")
    p.add_argument("--validate", nargs="+", default=[], metavar="FILE",
                   help="validation recordings: BW-only and RBW errors (Table 1) and a PNG")
    p.add_argument("--plot", metavar="PNG",
                   help="validation figure (default: OUTPUT stem + '-validation.png')")
    p.add_argument("--json", action="store_true", help="print JSON instead of tables")
    p.add_argument("--column", action="append", default=[], metavar="[FILE:]SIGNAL=NAME",
                   help="column or variable name of t, u or y, e.g. --column y=disp_um; with "
                        "FILE: (a DATA or --validate path, or its file name) for that file only, "
                        "e.g. --column sweep.csv:y=disp. A file of `pmp run` (.mat or .csv) is "
                        "read as it is: u, y of the one FMU that has both, else name them "
                        "(--column u=plant.u --column y=plant.y)")
    p.add_argument("-q", "--quiet", action="store_true",
                   help="no progress lines on stderr")
    p.add_argument("--signals", metavar="u=FMU.VAR,y=FMU.VAR",
                   help="for a scenario (.toml) given as DATA: which recorded signals are u and y "
                        "(default: the FMU with outputs u and y, else the one with input u and "
                        "output y)")
    p.add_argument("--build-dir", help="where a scenario's FMUs are (default $PMP_BUILD_DIR, "
                                        "else build/fmus)")
    p.add_argument("--structure", choices=("auto", "rbw"), default="auto",
                   help="auto: choose creep, asymmetry, order 2-4 and delay 0-3 by held-out output "
                        "error and report each candidate (docs/identification.md); rbw: the "
                        "paper's model class only (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="CMTPDE seed (default: %(default)s)")
    p.add_argument("--popsize", type=int, default=20,
                   help="CMTPDE population size D, each of two (default: %(default)s)")
    p.add_argument("--maxiter", type=int, default=200,
                   help="CMTPDE generations Gmax (default: %(default)s)")
    p.set_defaults(func=run_identify, prog=p.prog)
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
    """--column values -> {file or None: {signal: name}}; None holds the ones for every file."""
    cols = {}
    for item in items:
        left, sep, name = item.partition("=")
        where, colon, sig = left.rpartition(":")
        if not sep or sig.strip() not in ("t", "u", "y") or not name.strip():
            raise ValueError(f"--column {item!r}: expected [FILE:]SIGNAL=NAME with SIGNAL t, u "
                             "or y")
        cols.setdefault(where.strip() if colon else None, {})[sig.strip()] = name.strip()
    return cols


def _columns_for(cols, path):
    """The --column mapping for one file: the common one, then the file's own."""
    own = {}
    for where, mapping in cols.items():
        if where is not None and where in (str(path), os.path.basename(str(path))):
            own.update(mapping)
    return {**cols.get(None, {}), **own}


def _check_columns(cols, paths):
    for where in cols:
        if where is not None and not any(where in (str(p), os.path.basename(str(p)))
                                         for p in paths):
            raise ValueError(f"--column {where}:...: {where!r} is none of the files given "
                             f"({', '.join(map(str, paths))})")


def _strict(x):
    """NaN and inf (e.g. fn of a real-pole estimate) as null: strict JSON has neither."""
    if isinstance(x, dict):
        return {k: _strict(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_strict(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def _load_all(args):
    """(recordings, validation recordings): every file loaded and checked before any fit."""
    # numba, scipy and the master load only when the command runs (`pmp --help` stays fast)
    from .data import load_recording
    cols = _columns(args.column)
    _check_columns(cols, [*args.data, *args.validate])
    signals = _signals(getattr(args, "signals", None))

    def load(path):
        # a scenario is run through the master (a DAQ FMU, the virtual platform or a rig
        # bridge); anything else is a recording file
        if str(path).endswith(".toml"):
            from cosim.cli import default_build_dir  # the master only for scenarios
            from .record import record_scenario  # (as above)
            return record_scenario(
                path, build_dir=default_build_dir(getattr(args, "build_dir", None)),
                signals=signals)
        return load_recording(path, columns=_columns_for(cols, path))

    return [load(p) for p in args.data], [load(p) for p in args.validate]


def _fit(args, recs):
    from .data import classify  # (numba and scipy, as in _load_all)
    from .fit import RBWIdentification  # (as above)
    kinds = {}
    for rec in recs:
        kinds.setdefault(classify(rec), []).append(rec)
    if len(recs) == 2 and len(kinds.get("wide", [])) == 1:  # a sweep beyond 500 Hz, alone
        kinds.setdefault("sweep", []).extend(kinds.pop("wide"))
    if (len(recs) not in (2, 3) or [len(kinds.get(k, [])) for k in ("sine", "sweep")] != [1, 1]
            or len(kinds.get("wide", [])) != len(recs) - 2):
        found = ", ".join(f"{r.source} ({classify(r)})" for r in recs)
        raise ValueError("identify needs one 1 Hz sine and one swept-sine recording (and for "
                         f"a stage of your own, one wide chirp to kHz); got {found}")
    progress = None if args.quiet else (lambda text: print(f"identify: {text} ...",
                                                           file=sys.stderr, flush=True))
    model = RBWIdentification(rng=args.seed, popsize=args.popsize, maxiter=args.maxiter,
                              progress=progress, structure=getattr(args, "structure", "auto"))
    return model.fit(kinds["sine"][0], kinds["sweep"][0], *kinds.get("wide", []))


def run_identify(args, out=None):
    """Handler of `identify`; returns the exit code (0 ok, 2 bad input)."""
    out = out or sys.stdout
    try:
        from .report import format_validation  # (as in _load_all)
        check_output_file(args.output)
        plot = None
        if args.validate:
            plot = args.plot or os.path.splitext(args.output)[0] + "-validation.png"
            check_output_file(plot)
        recs, vrecs = _load_all(args)
        model = _fit(args, recs)
        model.write(args.output)
        rows = model.validate(vrecs) if vrecs else []
        if vrecs:
            model.plot_validation(vrecs, plot)
    except (ValueError, OSError) as exc:
        print(f"{getattr(args, 'prog', 'identify')}: error: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:  # an FMU failed while recording through the master (FMUError)
        print(f"{getattr(args, 'prog', 'identify')}: error: {exc}", file=sys.stderr)
        return 1
    if args.json:  # (the text summary lists the warnings itself)
        for note in model.warnings_:
            print(f"identify: warning: {note}", file=sys.stderr)
        doc = {"parameters": model.to_dict(), "validation": rows, "output": args.output,
               "plot": plot, "timings_s": model.timings_, "warnings": model.warnings_,
               "candidates": getattr(model, "candidates_", []),
               "adequacy": getattr(model, "adequacy_", None)}
        json.dump(_strict(doc), out, indent=2)
        out.write("\n")
        return 0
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
    try:
        return args.func(args)
    except KeyboardInterrupt:  # Ctrl-C: nothing was written (the file is written whole, at the end)
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
