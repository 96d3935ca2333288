"""Command line of the master: `run` one scenario, `check` every scenario's expectations.

Used by `pmp` (pmp/cli.py: add_run_parser / add_check_parser on its subparsers) and standalone:

    python -m cosim.cli run scenarios/x.toml -o runs --duration 0.5 --set controller.mode=3
    python -m cosim.cli check scenarios --junit report.xml --workers 2

Exit status: 0 done; 1 an FMU failed mid-run or a bound was missed (run: with --check); 2 bad input (scenario, output
folder, a parameter an FMU rejects at initialisation: nothing was run or written); 74 a file
could not be written during the work (a full disk, a file-size limit: files.WriteError); 130 / 143
stopped by SIGINT / SIGTERM (the samples so far written, marked incomplete; check: no report).
"""
from __future__ import annotations

import argparse
import contextlib
import functools
import logging
import os
import sys
import time
import tomllib

from fmus.pmp_model.files import WriteError, check_output_file

from . import memory, ssp
from .check import check
from .errors import FMUError, ScenarioError
from .master import run as run_master
from .ranges import warn
from .results import Result
from .resultset import FORMATS, OutputError, check_names, run_into_set
from .scenario import Scenario, default_build_dir

__all__ = ["ENGINES", "add_run_parser", "add_check_parser", "apply_overrides", "check",
           "default_build_dir", "main", "parse_overrides", "run_scenario_cli"]

ENGINES = {"fmu": run_master}  # the default registry of `run --engine`


def parse_overrides(items):
    """["controller.mode=3", "reference.frequency=50"] -> {key: value}; values read as TOML
    (3 -> int, 3.0 -> float, true -> bool), anything else as a string."""
    if isinstance(items, dict):
        return dict(items)
    out = {}
    for item in items or ():
        if "=" not in item:
            raise ScenarioError("--set", item, "expected KEY=VALUE, e.g. controller.mode=3")
        key, text = item.split("=", 1)
        try:
            value = tomllib.loads(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = text
        out[key.strip()] = value
    return out


def apply_overrides(sc: Scenario, overrides) -> Scenario:
    """`reference.<param>` keys change the reference; `<fmu>.<variable>` keys set values."""
    overrides = parse_overrides(overrides)
    ref = {k.split(".", 1)[1]: v for k, v in overrides.items() if k.startswith("reference.")}
    fmu = {k: v for k, v in overrides.items() if not k.startswith("reference.")}
    if ref:
        sc = sc.with_reference(**ref)
    if fmu:
        sc = sc.with_parameters(fmu)
    return sc


def load_scenario(path, duration=None, overrides=(), build_dir=None) -> Scenario:
    if str(path).lower().endswith(".ssp"):  # an SSP 1.0 package: its own FMUs (cosim/ssp.py)
        sc = ssp.load(path)
    else:
        sc = Scenario.load(path, build_dir=default_build_dir(build_dir))
    if duration is not None:
        sc = sc.with_duration(duration)
    return apply_overrides(sc, overrides)


def run_scenario_cli(path, out_dir=None, duration=None, overrides=(), *, build_dir=None,
                     progress=None, formats=FORMATS, engine=None, **options):
    """Load, override, run (with `engine`, a callable(scenario, **kw) -> Result; default the
    master; `options` go to it, e.g. real_time=True) and, with out_dir, write one scenario;
    returns the Result. The output folder is checked and the set's lock taken before the run
    starts."""
    sc = load_scenario(path, duration, overrides, build_dir)
    engine = engine or run_master
    check_names(lambda: Result.empty(sc), sc.name, out_dir, formats)  # a .mat name: before any work
    memory.check_scenario(sc)  # before the range warnings sample its reference, any engine
    warn(sc)
    if out_dir is None:
        return engine(sc, progress=progress, **options)
    return run_into_set(lambda: engine(sc, progress=progress, **options), sc.name, out_dir, formats)


def add_run_parser(subparsers, engines=None, on_rig=None):
    """`run`; `engines` = {name: callable(scenario, **kw) -> Result} for --engine (default
    {"fmu": cosim.run}; kw is progress=...). The chosen engine only runs: the CLI writes.
    on_rig: callable(scenario, "HOST:PORT", **kw) -> Result for --on-rig (the closed loop on
    the rig, rig/onrig.py; the pmp command gives it)."""
    engines = dict(engines or ENGINES)
    default = "fmu" if "fmu" in engines else next(iter(engines))
    p = subparsers.add_parser("run", help="run one scenario and write its result set",
                              description="Run a scenario (TOML) and write its recording: "
                              "<out>/<name>.csv, .mat and the manifest .json.")
    p.add_argument("scenario", help="scenario file (.toml)")
    p.add_argument("-o", "--out", default="runs", metavar="DIR",
                   help="output FOLDER for the result set (default: runs)")
    p.add_argument("--duration", type=float, help="override the duration (s)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a value: fmu.variable=value or reference.param=value "
                        "(repeatable; the run gets a derived name)")
    p.add_argument("--engine", choices=list(engines), default=default,
                   help=f"what runs the scenario (default: {default})")
    p.add_argument("--build-dir", help="where relative FMU paths are looked up first "
                   "(default: $PMP_BUILD_DIR, else the FMU cache folder)")
    p.add_argument("--real-time", action="store_true", dest="real_time",
                   help="pace the master's steps to the wall clock (one step per step size) "
                        "and write the timing report into the manifest (docs/master.md)")
    if on_rig is not None:
        p.add_argument("--on-rig", metavar="HOST:PORT", dest="on_rig",
                       help="run the closed loop on the rig (pmp rig serve): controller and "
                            "reference configured over DCP, the rig's 10 kHz loop (docs/rig.md)")
    p.add_argument("--format", action="append", choices=list(FORMATS),
                   help="result formats (repeatable; default: csv and mat)")
    p.add_argument("--no-write", action="store_true", help="run and report, write nothing")
    p.add_argument("--memory-limit", metavar="SIZE", type=_memory_limit,
                   help="refuse a run whose buffers exceed SIZE (8G, 512M, 75%%; default "
                        "$PMP_MEMORY_LIMIT, else half of the RAM)")
    p.add_argument("--check", action="store_true",
                   help="exit 1 if a bound of the scenario's [expect] is missed (each shortfall "
                        "is printed either way)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress line")
    p.add_argument("--progress", action="store_true",
                   help="show the progress line even when stderr is not a terminal")
    p.set_defaults(func=handle_run, engines=engines, prog=p.prog, on_rig_run=on_rig)
    return p


def _engine_of(args):
    """(engine, options) of `run`: --on-rig, --real-time (the master), else --engine."""
    engines = getattr(args, "engines", None) or ENGINES
    name = getattr(args, "engine", None) or "fmu"
    on_rig, real_time = getattr(args, "on_rig", None), getattr(args, "real_time", False)
    if on_rig and (real_time or name != "fmu"):
        raise ScenarioError("--on-rig", on_rig, "the rig paces its own loop: give it without "
                            "--real-time and --engine")
    if on_rig:
        return (lambda sc, **kw: args.on_rig_run(sc, on_rig, **kw)), {}
    if real_time:
        if name != "fmu":
            raise ScenarioError("--real-time", "--engine " + name, "--real-time paces the "
                                "master's steps: use --engine fmu (the default)")
        return run_master, {"real_time": True}
    return engines[name], {}


def _memory_limit(text):
    """--memory-limit: checked as it is read (argparse's one line, exit 2), then handed to this
    process and its children (check --workers) as $PMP_MEMORY_LIMIT (cosim/memory.py)."""
    try:
        memory.parse_size(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return text


def _set_memory_limit(args):
    if getattr(args, "memory_limit", None):
        os.environ[memory.ENV] = args.memory_limit


def handle_run(args) -> int:
    started = time.perf_counter()
    _set_memory_limit(args)
    progress = False if args.quiet else (True if getattr(args, "progress", False) else None)
    try:
        engine, options = _engine_of(args)
        res = run_scenario_cli(args.scenario, None if args.no_write else args.out,
                               args.duration, args.set, build_dir=args.build_dir,
                               progress=progress, formats=tuple(args.format or FORMATS),
                               engine=engine, **options)
    except (ScenarioError, OutputError, memory.MemoryLimitError) as e:
        print(f"{args.prog}: error: {e}", file=sys.stderr)
        return 2
    except FMUError as e:
        print(f"{args.prog}: error: {e}", file=sys.stderr)
        return 2 if e.result is None else 1  # rejected before the first step: bad input
    except WriteError as e:  # the run was done, its files could not be written
        print(f"{args.prog}: error: {e}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt as e:
        print(f"{'stopped' if getattr(e, 'signum', 2) != 2 else 'interrupted'}: {e}",
              file=sys.stderr)
        return getattr(e, "exit_code", 130)
    missed = report(res, written=not args.no_write, wall=time.perf_counter() - started)
    return 1 if missed and getattr(args, "check", False) else 0


def report(res, written=True, wall=None):
    """The run's line: samples, simulated time, the real-time factor of the whole run (wall s:
    loading, running, recording and writing) and, beside it, that of the stepping loop alone."""
    sim = res.n * res.scenario.step_size
    loop = res.metadata.get("real_time_factor")
    whole = f", {sim / wall:.4g}x real time" if wall else ""
    beside = (f" (loop {loop:.1f}x)" if wall else f", {loop:.1f}x real time (loop)") if loop else ""
    print(f"{res.scenario.name}: {res.n} samples, {sim:g} s{whole}{beside}")
    timing = res.metadata.get("real_time")
    if timing:
        lat = timing["lateness_us"]
        print(f"  real time: {timing['late_samples']} of {timing['samples']} samples late, lateness "
              f"p50 {lat['p50']} / p99 {lat['p99']} / p999 {lat['p999']} / max {lat['max']} us")
    # check() below asks for the same figures: computed once (a 200 s run's take 0.1 s)
    res.metrics = functools.lru_cache(maxsize=None)(res.metrics)
    for x in res.scenario.expect:
        try:
            m = res.metrics_for(x)
        except ValueError as e:  # e.g. a run shorter than the skipped first period
            m = f"not computed ({e})"
        print(f"  e = {x.label()}: {m}")
    missed = res.check() if res.scenario.expect else []
    for s in missed:  # a run whose own bounds fail says so (exit 1 with --check)
        print(f"  shortfall: {s}")
    del res.metrics  # the cache refers to res: no reference cycle left behind
    if written:
        print("  written: " + ", ".join(str(p) for p in res.paths.values()))
    return missed


def add_check_parser(subparsers):
    p = subparsers.add_parser("check", help="run every scenario's [expect] bounds",
                              description="Run each scenario that has [expect], verify each "
                              "result set, and list every bound missed; exit status 1 if any.")
    p.add_argument("directory", nargs="?", default="scenarios",
                   help="folder of scenarios and result sets (or one file); default: scenarios")
    p.add_argument("--json", action="store_true", help="report as JSON on stdout")
    p.add_argument("--junit", metavar="FILE", help="also write the report as JUnit XML to FILE")
    p.add_argument("--filter", metavar="PATTERN", dest="pattern",
                   help="only files whose path (relative to the folder), name or stem matches "
                        "this fnmatch pattern, e.g. '*100hz*'")
    p.add_argument("--workers", type=int, default=1, metavar="N",
                   help="run scenarios in N processes (default: 1)")
    p.add_argument("--build-dir", help="where relative FMU paths are looked up first")
    p.add_argument("--memory-limit", metavar="SIZE", type=_memory_limit,
                   help="a scenario whose run buffers exceed SIZE fails (default "
                        "$PMP_MEMORY_LIMIT, else half of the RAM)")
    p.set_defaults(func=handle_check, prog=p.prog)
    return p


def handle_check(args) -> int:
    _set_memory_limit(args)
    if args.workers < 1:
        print(f"{args.prog}: error: --workers {args.workers}: expected 1 or more", file=sys.stderr)
        return 2
    if args.junit:
        try:
            check_output_file(args.junit)
        except ValueError as e:
            print(f"{args.prog}: error: --junit {e}", file=sys.stderr)
            return 2
    try:
        found = check(args.directory, args.json, build_dir=default_build_dir(args.build_dir),
                      junit=args.junit, pattern=args.pattern, workers=args.workers)
    except ScenarioError as e:  # the folder or file itself is missing: nothing was run
        print(f"{args.prog}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:  # Ctrl-C / SIGTERM during a scenario's run (nothing written)
        print(f"{args.prog}: {str(e) or 'interrupted'}; check stopped, no report written",
              file=sys.stderr)
        return getattr(e, "exit_code", 130)
    return 1 if found else 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m cosim.cli",
                                     description="pmp-cosim co-simulation master")
    sub = parser.add_subparsers(dest="command", required=True)
    add_run_parser(sub)
    add_check_parser(sub)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    with contextlib.suppress(BrokenPipeError):
        return args.func(args)
    return 1


if __name__ == "__main__":
    sys.exit(main())
