"""`pmp`: the command line, a thin layer over the Python API of each floor.

    pmp build [--out DIR]          the FMUs (default build/fmus/)
    pmp tune [--out FILE]          the fair tuning of every feedback controller (frozen as data)
    pmp run SCENARIO ...           one scenario through the master
    pmp check [DIR] [--json]       every scenario's expectations (for CI)
    pmp compare [--json]           the paper's tracking matrix, Tables 1-3 and figures
    pmp identify DATA ...          parameters from recorded data
    pmp pipeline                   record, identify, build the controllers, compare
"""
import argparse
import sys
from pathlib import Path


def _build(args):
    from fmus.build import build_all
    for name, path in build_all(args.out).items():
        print(f"{name}: {path}")
    return 0


def _tune(args):
    from pmp.tuning import tune_all, write_gains
    gains = tune_all()
    for mode, values in gains.items():
        print(f"{mode:9s} " + "  ".join(f"{k}={v:.6g}" for k, v in values.items()))
    print(f"written: {write_gains(gains, args.out)}")
    return 0


def _with_fmus(handler):
    """run/check/identify: build our FMUs first when they are missing or stale, in the build
    folder the command will look in (--build-dir, else $PMP_BUILD_DIR, else build/fmus)."""
    def wrapped(args):
        import os
        from pmp.paper import ensure_fmus
        given = getattr(args, "build_dir", None) or os.environ.get("PMP_BUILD_DIR")
        if not given:
            ensure_fmus(Path("build") / "fmus")
        elif not Path(given).exists():
            raise FileNotFoundError(f"--build-dir / PMP_BUILD_DIR {given}: no such folder "
                                    "(run `pmp build --out` there first)")
        return handler(args)
    return wrapped


def make_parser():
    parser = argparse.ArgumentParser(prog="pmp", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("build", help="build PmpPlant.fmu, PmpController.fmu, PmpDaq.fmu")
    p.add_argument("--out", default=str(Path("build") / "fmus"), help="output folder (default build/fmus)")
    p.set_defaults(func=_build)

    from pmp.tuning import GAINS_FILE
    p = sub.add_parser("tune", help="tune every feedback controller by the one documented procedure")
    p.add_argument("--out", default=str(GAINS_FILE), help=f"gains file (default {GAINS_FILE})")
    p.set_defaults(func=_tune)

    from cosim.cli import add_check_parser, add_run_parser
    for add in (add_run_parser, add_check_parser):
        p = add(sub)
        p.set_defaults(func=_with_fmus(p.get_default("func")))

    from pmp.paper import add_compare_parser, add_pipeline_parser
    add_compare_parser(sub)
    add_pipeline_parser(sub)

    from identification.cli import add_identify_parser
    p = add_identify_parser(sub)
    p.set_defaults(func=_with_fmus(p.get_default("func")))
    return parser


def main(argv=None):
    parser = make_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args) or 0
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except (ValueError, FileNotFoundError) as exc:
        print(f"pmp {args.command}: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
