"""Command line of the master: `run` one scenario, `check` every scenario's expectations.

Used by `pmp` (pmp/cli.py: add_run_parser / add_check_parser on its subparsers) and standalone:

    python -m cosim.cli run scenarios/x.toml --out runs --duration 0.5 --set controller.mode=3
    python -m cosim.cli check scenarios --json
"""
from __future__ import annotations

import argparse
import json as _json
import logging
import os
import sys
import tomllib
from pathlib import Path

from .errors import FMUError, ScenarioError
from .master import run as run_master
from .results import Shortfall
from .scenario import Scenario

DEFAULT_BUILD_DIR = Path("build") / "fmus"


def default_build_dir(given=None):
    """--build-dir, else $PMP_BUILD_DIR, else build/fmus if it exists."""
    if given:
        return Path(given)
    env = os.environ.get("PMP_BUILD_DIR")
    if env:
        return Path(env)
    return DEFAULT_BUILD_DIR if DEFAULT_BUILD_DIR.is_dir() else None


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


def run_scenario_cli(path, out_dir=None, duration=None, overrides=(), *, build_dir=None,
                     progress=None, formats=("csv", "mat")):
    """Load, override, run and (with out_dir) write one scenario; returns the Result."""
    sc = Scenario.load(path, build_dir=default_build_dir(build_dir))
    if duration is not None:
        sc = sc.with_duration(duration)
    sc = apply_overrides(sc, overrides)
    return run_master(sc, out_dir, progress=progress, formats=formats)


def add_run_parser(subparsers):
    p = subparsers.add_parser("run", help="run one scenario through the co-simulation master",
                              description="Run a scenario (TOML) and write its recording.")
    p.add_argument("scenario", help="scenario file (.toml)")
    p.add_argument("-o", "--out", default="runs", help="output folder (default: runs)")
    p.add_argument("--duration", type=float, help="override the duration (s)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a value: fmu.variable=value or reference.param=value "
                        "(repeatable)")
    p.add_argument("--build-dir", help="where relative FMU paths are looked up first "
                   "(default: $PMP_BUILD_DIR or build/fmus)")
    p.add_argument("--format", action="append", choices=["csv", "mat"],
                   help="result formats (default: csv and mat)")
    p.add_argument("--no-write", action="store_true", help="run and report, write nothing")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=handle_run)
    return p


def handle_run(args) -> int:
    try:
        res = run_scenario_cli(args.scenario, None if args.no_write else args.out,
                               args.duration, args.set, build_dir=args.build_dir,
                               progress=False if args.quiet else None,
                               formats=tuple(args.format or ("csv", "mat")))
    except ScenarioError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except FMUError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as e:
        print(f"interrupted: {e}", file=sys.stderr)
        return 130
    rt = res.metadata.get("real_time_factor")
    print(f"{res.scenario.name}: {res.n} samples, {res.n * res.scenario.step_size:g} s"
          + (f", {rt:.1f}x real time" if rt else ""))
    for x in res.scenario.expect:
        try:
            m = res.metrics(x.actual, x.desired, error=x.error, span=x.span,
                            skip=res.scenario.skip_seconds(x))
        except ValueError as e:  # e.g. a run shorter than the skipped first period
            m = f"not computed ({e})"
        print(f"  e = {x.label()}: {m}")
    if not args.no_write:
        print("  written: " + ", ".join(str(p) for p in res.paths.values()))
    return 0


# A TOML file with any of these top-level keys is a scenario (and must load); one with none of
# them (gains, identification results: tables of parameters) is not one and is skipped.
SCENARIO_KEYS = ("duration", "fmu", "connection", "reference", "expect", "record", "algorithm",
                 "step_size")


def _scenario_files(target: Path):
    """[(path, is_scenario)]: every .toml file under target (or target itself)."""
    files = []
    for p in ([target] if target.is_file() else sorted(target.rglob("*.toml"))):
        try:
            data = tomllib.loads(p.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
            files.append((p, True))  # cannot tell: let the loader report it as failing
            continue
        files.append((p, any(k in data for k in SCENARIO_KEYS)))
    return files


def check(directory, json=False, *, build_dir=None, stream=None, progress=False):
    """Run every scenario under `directory` (or the one file) that states [expect]; print a
    report (text, or JSON with json=True) and return the list of Shortfalls (empty: every
    expectation met). A .toml file with any SCENARIO_KEYS key is a scenario and must load (else
    a failing entry); one with none is skipped as "not a scenario". Nothing checked at all is a
    shortfall too."""
    stream = stream or sys.stdout
    target = Path(directory)
    bdir = default_build_dir(build_dir)
    shortfalls, report = [], []
    if not target.exists():
        shortfalls.append(Shortfall(str(target), "check", detail="no such file or folder"))
    for path, is_scenario in (_scenario_files(target) if target.exists() else []):
        if not is_scenario:
            report.append({"scenario": str(path), "ok": True, "skipped": "not a scenario",
                           "metrics": [], "shortfalls": []})
            continue
        entry = {"scenario": str(path), "ok": True, "metrics": [], "shortfalls": []}
        try:
            sc = Scenario.load(path, build_dir=bdir)
            if not sc.expect:
                entry["skipped"] = "no [expect]"
                report.append(entry)
                continue
            res = run_master(sc, progress=progress)
            for x in sc.expect:
                m = res.metrics(x.actual, x.desired, error=x.error, span=x.span,
                                skip=sc.skip_seconds(x))
                entry["metrics"].append({"e": x.label(), **m.as_dict()})
            found = res.check()
        except (ScenarioError, FMUError, ValueError, KeyError) as e:
            found = [Shortfall(str(path), "error", detail=str(e))]
        entry["shortfalls"] = [s.as_dict() for s in found]
        entry["ok"] = not found
        shortfalls.extend(found)
        report.append(entry)
    n_checked = sum(1 for e in report if "skipped" not in e)
    if target.exists() and not n_checked:  # nothing verified is not a pass
        shortfalls.append(Shortfall(str(target), "check", detail=(
            "no scenario with [expect] found" + (f" ({len(report)} file(s) skipped)"
                                                 if report else " (no .toml files)"))))
    if json:
        stream.write(_json.dumps({"ok": not shortfalls, "scenarios": report,
                                  "shortfalls": [s.as_dict() for s in shortfalls]}, indent=1))
        stream.write("\n")
    else:
        for entry in report:
            if "skipped" in entry:
                stream.write(f"skip  {entry['scenario']} ({entry['skipped']})\n")
                continue
            figures = "; ".join(f"MAX {m['max_percent']:.4g} % RMS {m['rms_um']:.4g} µm"
                                for m in entry["metrics"])
            stream.write(f"{'ok  ' if entry['ok'] else 'FAIL'}  {entry['scenario']}"
                         + (f"  {figures}" if figures else "") + "\n")
        for s in shortfalls:
            stream.write(f"shortfall: {s}\n")
        stream.write(f"{n_checked} scenario(s) checked, {len(shortfalls)} shortfall(s)\n")
    return shortfalls


def add_check_parser(subparsers):
    p = subparsers.add_parser("check", help="run every scenario's [expect] bounds",
                              description="Run each scenario that has [expect] and list every "
                                          "bound it misses; exit status 1 if any.")
    p.add_argument("directory", nargs="?", default="scenarios",
                   help="folder of scenarios (or one file); default: scenarios")
    p.add_argument("--json", action="store_true", help="report as JSON on stdout")
    p.add_argument("--build-dir", help="where relative FMU paths are looked up first")
    p.set_defaults(func=handle_check)
    return p


def handle_check(args) -> int:
    found = check(args.directory, args.json, build_dir=args.build_dir)
    return 1 if found else 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m cosim.cli",
                                     description="pmp-cosim co-simulation master")
    sub = parser.add_subparsers(dest="command", required=True)
    add_run_parser(sub)
    add_check_parser(sub)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
