"""`pmp`: the command line, a thin layer over the Python API of each floor.

    pmp build [-o DIR]             the FMUs (default: the build folder, see below)
    pmp tune [-o FILE]             the fair tuning of every feedback controller (frozen as data)
    pmp tune --parameters FILE     ... on an identified model
    pmp run SCENARIO [-o DIR] ...  one scenario through the master
    pmp check [DIR] [--json]       every scenario's expectations (for CI)
    pmp compare [-o DIR] [--json]  the paper's tracking matrix, Tables 1-3 and figures
    pmp identify DATA [-o FILE]    parameters from recorded data
    pmp pipeline [-o DIR]          record, identify, build the controllers, compare
    pmp pipeline --plant FMU | --bridge HOST:PORT | --recordings DIR    ... on a stage of yours
    pmp sweep SCENARIO [-o DIR]    grid and Monte Carlo runs of a scenario (Dask)
    pmp export SCENARIO -o FILE    the closed loop as one FMU or an SSP package
    pmp doctor | info FMU          the host environment; an FMU's variables
    pmp rig serve | describe       the rig as a DCP 1.0 slave

-o/--out is the output FOLDER of the commands that write a set of files (build, run, compare,
pipeline, sweep) and the output FILE of those that write one file (tune, identify, export).
FMUs are built, when missing or older than their sources, into $PMP_BUILD_DIR, else
~/.cache/pmp-cosim/fmus-<version>-<digest> (never the current folder); a command builds only
the FMUs it runs.
"""
import os

# Before numpy loads OpenBLAS, which reads it then: on the model's tiny matrices (the expm of G in
# every plant or controller construction) its thread pool only costs, 22 ms a call against 1 ms on
# a busy 2-core machine; `pmp compare` took 56 s instead of minutes, figures equal to the bit.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

# the imports below come after the line above on purpose
import argparse  # noqa: E402
import contextlib  # noqa: E402
import errno  # noqa: E402
import functools  # noqa: E402
import gc  # noqa: E402
import signal  # noqa: E402
import sys  # noqa: E402
import tomllib  # noqa: E402
from pathlib import Path  # noqa: E402

from cosim.cli import add_check_parser, add_run_parser  # noqa: E402
from cosim.errors import FMUError  # noqa: E402
from cosim.master import Interrupted  # noqa: E402
from cosim.ranges import HOOKS  # noqa: E402
from engine.engines import RUN_ENGINES  # noqa: E402
from fmus.build import (FMUS, build_all, default_build_dir, ensure_fmus,  # noqa: E402
                        package_version)
from fmus.pmp_model.files import WriteError, check_output_dir, check_output_file  # noqa: E402
from identification.cli import add_identify_parser  # noqa: E402
from pmp.paper import add_compare_parser  # noqa: E402
from pmp.doctor import add_doctor_parser  # noqa: E402
from pmp.export import add_export_parser, check_out as check_export_out  # noqa: E402
from pmp.info import add_info_parser  # noqa: E402
from pmp.pipeline import add_pipeline_parser  # noqa: E402
from pmp.stability import register as register_loop_check  # noqa: E402
from pmp.sweep import add_sweep_parser  # noqa: E402
from pmp.tuning import GAINS_FILE, gains_only, tune_all, write_gains  # noqa: E402
from rig.cli import add_rig_parser  # noqa: E402

register_loop_check(HOOKS)  # run/check warn before a run whose loop is unstable (issue 12.7)

BUILD_DIR_HELP = "$PMP_BUILD_DIR, else ~/.cache/pmp-cosim/fmus-<version>-<digest>"


def _build(args):
    baked = [f for f, v in (("--parameters", args.parameters), ("--gains", args.gains),
                            ("--mode", args.mode)) if v is not None]
    if baked and not args.out:  # every command takes its FMUs from the build folder
        raise ValueError(f"{baked[0]}: give the output folder (-o DIR): a stage's start values "
                         "in the build folder would change what every other command runs")
    out = check_output_dir(args.out or default_build_dir(), [f"{n}.fmu" for n in FMUS])
    for name, path in build_all(out, parameters=args.parameters, gains=args.gains,
                                mode=args.mode).items():
        print(f"{name}: {path}")
    return 0


def _tune(args):
    # a stage's gains never go over the default platform's frozen ones unasked
    out = check_output_file(args.out or ("gains.toml" if args.parameters else GAINS_FILE))
    if args.parameters:  # the identified model of a stage (docs/identification.md)
        from pmp.stage import tune_identified  # (identification loads numba: only when asked)
        gains = tune_identified(args.parameters)
    else:
        gains = tune_all()
    for mode, values in gains.items():
        shown = {**gains_only({mode: values})[mode],
                 **{f"tuning_{k}": v for k, v in values["tuning"].items()}}
        print(f"{mode:9s} " + "  ".join(f"{k}={v:.6g}" if isinstance(v, float) else f"{k}={v!r}"
                                        for k, v in shown.items()))
    print(f"written: {write_gains(gains, out)}")
    return 0


def fmus_named(paths):
    """The project FMUs (fmus.build.FMUS names) that the scenario files under `paths` (files or
    folders; only .toml files count) name in their [[fmu]] tables."""
    files = []
    for p in map(Path, paths):
        if p.is_dir():
            files += sorted(f for f in p.rglob("*.toml") if f.is_file())  # no FIFO: it blocks
        elif p.suffix == ".toml" and p.is_file():
            files.append(p)
    named = set()
    for f in files:
        try:
            data = tomllib.loads(f.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
            continue  # the scenario loader reports it, with its file and line
        entries = data.get("fmu", [])
        for entry in entries if isinstance(entries, list) else []:
            path = entry.get("path") if isinstance(entry, dict) else None
            if isinstance(path, str):
                named.add(Path(path).stem)
    return [n for n in FMUS if n in named]


def _with_fmus(handler, scenario_paths):
    """run/check/identify: build the project FMUs that their scenarios name (only those), when
    missing or stale, in the one build folder (--build-dir, else the default); the command then
    looks there."""
    def wrapped(args):
        needed = fmus_named(scenario_paths(args))
        build_dir = Path(args.build_dir) if args.build_dir else default_build_dir()
        if needed:
            ensure_fmus(needed, build_dir)
        args.build_dir = str(build_dir)
        return handler(args)
    return wrapped


def _one_scenario(args):
    """run/sweep/export take one scenario file: a folder is refused before any FMU is built."""
    if Path(args.scenario).is_dir():
        raise ValueError(f"{args.scenario}: is a folder; a scenario file is expected")
    return [args.scenario]


def _out_dir_first(args):
    """run/sweep: -o (a folder) checked before any FMU is built (the command checks its files)."""
    check_output_dir(args.out)
    return _one_scenario(args)


def _export_inputs(args):
    """export: -o is checked before any FMU is built, then its one scenario."""
    check_export_out(args.out)
    return _one_scenario(args)


SCENARIO_ARGS = {
    "run": _out_dir_first,
    "check": lambda a: [a.directory],
    "identify": lambda a: [p for p in [*a.data, *a.validate] if str(p).endswith(".toml")],
    "sweep": _out_dir_first,
    "export": _export_inputs,
}


def _on_rig(sc, address, **kw):
    """`pmp run --on-rig HOST:PORT`: the closed loop on the rig (docs/rig.md, "Target mode")."""
    from rig.onrig import run_on_rig  # why: the target profile loads only for --on-rig
    return run_on_rig(sc, address, **kw)


def make_parser():
    parser = argparse.ArgumentParser(prog="pmp", description=__doc__.split("\n\n")[0],
                                     epilog=__doc__.split("\n\n", 2)[2],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"pmp-cosim {package_version()}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("build", help="build the FMUs (" + ", ".join(FMUS) + ")",
                       description="Build the project's FMUs (pythonfmu) with complete model "
                                   "descriptions.")
    p.add_argument("-o", "--out", metavar="DIR", help=f"output folder (default: {BUILD_DIR_HELP})")
    p.add_argument("--parameters", metavar="FILE", help="bake a parameter file's [plant] and "
                   "[controller] tables into the FMUs' start values, e.g. the file of `pmp "
                   "identify` (needs -o)")
    p.add_argument("--gains", metavar="FILE", help="bake the tuned gains of a gains file (`pmp "
                   "tune -o FILE`) into PmpController.fmu (needs -o)")
    p.add_argument("--mode", metavar="NAME", help="the controller PmpController.fmu starts as, "
                   "with its gains from --gains (default: scenarios/gains.toml): "
                   "ibw_pid, ipi_pid, ibw_mrac, rdi_pid or rdi_mrac (needs -o)")
    p.set_defaults(func=_build)

    p = sub.add_parser("tune", help="tune every feedback controller by the one documented procedure",
                       description="Tune the feedback gains of every controller by pmp.tuning's "
                                   "procedure and write them as the frozen gains file.")
    p.add_argument("-o", "--out", metavar="FILE",
                   help="gains file to write (default: scenarios/gains.toml of this project; "
                        "with --parameters: gains.toml)")
    p.add_argument("--parameters", metavar="FILE",
                   help="tune on this identified model (the parameter file of `pmp identify` "
                        "or `pmp pipeline`) instead of the default platform")
    p.set_defaults(func=_tune)

    # --engine fmu|fast, --real-time, --on-rig HOST:PORT
    run_parser = functools.partial(add_run_parser, engines=RUN_ENGINES, on_rig=_on_rig)
    for add in (run_parser, add_check_parser, add_identify_parser, add_sweep_parser,
                add_export_parser):
        p = add(sub)
        p.set_defaults(func=_with_fmus(p.get_default("func"), SCENARIO_ARGS[p.prog.split()[-1]]))
    add_compare_parser(sub)
    add_pipeline_parser(sub)
    add_rig_parser(sub)  # pmp rig serve / describe (docs/rig.md)
    add_doctor_parser(sub)  # pmp doctor / info (docs/export.md)
    add_info_parser(sub)
    return parser


def _sigterm(signum, frame):
    """SIGTERM (a CI timeout, `kill`) ends every command as Ctrl-C does, by an exception, so that
    it says so and exits 143; a command with a trap of its own (a run, a sweep, the rig) sets it
    while it runs."""
    stop = Interrupted(signum)
    stop.args = (f"stopped by {stop.signame}",)
    raise stop


# an I/O failure during the work, not bad input: a full disk, a quota, a file-size limit, EIO
IO_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EIO}


def main(argv=None):
    parser = make_parser()
    args = parser.parse_args(argv)
    previous = None
    with contextlib.suppress(ValueError):  # ValueError: not the main thread (main() in a test)
        previous = signal.signal(signal.SIGTERM, _sigterm)
    try:
        return args.func(args) or 0
    except KeyboardInterrupt as exc:
        code, text = getattr(exc, "exit_code", 130), str(exc)
        if code == 143 and "SIGTERM" not in text:
            text = "stopped by SIGTERM" + (f" ({text})" if text else "")
        print(f"pmp {args.command}: {text or 'interrupted'}", file=sys.stderr)
        return code
    except OSError as exc:
        if exc.errno in IO_ERRNOS:  # named, with its own code (files.WriteError's)
            print(f"pmp {args.command}: error: {exc.filename or 'writing'}: {exc.strerror}",
                  file=sys.stderr)
            return WriteError.exit_code
        print(f"pmp {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:  # bad input, named in one line
        print(f"pmp {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except FMUError as exc:  # an FMU failed while running
        print(f"pmp {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except WriteError as exc:  # the work was done, a file of it could not be written
        print(f"pmp {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    finally:  # main() called in a process that goes on (a test, a script): its handler back
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def console():
    """The `pmp` executable: main(), and then the process ends. Its objects are frozen out of the
    cyclic collector first (gc.freeze): the interpreter's last collection walks every object a
    large command leaves behind (a 100,000-run sweep: about 1 s here) only to free memory that the
    process gives back as it exits. atexit handlers still run (temp files, logging)."""
    code = main()
    gc.freeze()
    return code


if __name__ == "__main__":
    sys.exit(console())
