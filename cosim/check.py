"""`check`: run every scenario's [expect] bounds, and verify every result set, under a folder.

A .toml file with any SCENARIO_KEYS key is a scenario and must load (else a failing entry); one
with none (gains, identification results: tables of parameters) is skipped as "not a scenario".
A .json file with a `files` manifest is a result set (cosim/resultset.py): its files must match,
and an incomplete set (a run stopped early) is a shortfall.
Nothing checked at all is a shortfall too. Reports: text lines with each bound, JSON, JUnit XML.
"""
from __future__ import annotations

import concurrent.futures
import fnmatch
import json as _json
import multiprocessing
import signal
import sys
import time
import tomllib
from pathlib import Path
from xml.etree import ElementTree as ET

from fmus.pmp_model.files import special_kind, write_text_atomic

from .errors import FMUError, ScenarioError
from .master import run as run_master
from .results import Result, Shortfall
from .resultset import OutputError
from .scenario import Scenario, default_build_dir

# A TOML file with any of these top-level keys is a scenario (and must load)
SCENARIO_KEYS = ("duration", "fmu", "connection", "reference", "expect", "record", "algorithm",
                 "step_size")
LABELS = {"max_percent": ("MAX", "%"), "rms_um": ("RMS", "µm"), "max_abs_um": ("max|e|", "µm")}


def _kind(p: Path):
    """'scenario', 'parameters' (a TOML file that is no scenario), 'set' (a result manifest, or a
    .json beside a data file of its name that does not parse: a truncated manifest), 'special'
    (not a regular file: never opened, a FIFO would block) or None (any other .json)."""
    if special_kind(p) is not None:
        return "special"
    if p.suffix == ".json":
        try:
            data = _json.loads(p.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, ValueError):
            beside = any(p.with_suffix(x).exists() for x in (".csv", ".mat"))
            return "set" if beside else None  # read_set says what is wrong with it
        return "set" if isinstance(data, dict) and "files" in data and "signals" in data else None
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return "scenario"  # cannot tell: let the loader report it as failing
    return "scenario" if any(k in data for k in SCENARIO_KEYS) else "parameters"


def _listed(manifest: Path):
    """The file names a result manifest lists (none if it does not parse)."""
    try:
        files = _json.loads(manifest.read_text(encoding="utf-8")).get("files", {})
        return {e["name"] for e in files.values() if isinstance(e, dict) and "name" in e}
    except (OSError, UnicodeDecodeError, ValueError, AttributeError, TypeError):
        return set()


def orphans(target: Path, sets):
    """Data files (.csv, .mat) that no manifest lists, in a folder that holds result sets, or
    beside a data file of the same name (a CSV and a MAT with no manifest: what a write killed
    before its manifest left). Recordings in a folder of scenarios are not orphans."""
    folders = {}
    for m in sets:
        folders.setdefault(m.parent, set()).update(_listed(m))
    out = []
    for p in sorted(q for ext in ("*.csv", "*.mat") for q in target.rglob(ext)):
        if p.name.startswith("."):
            continue
        pair = p.with_suffix(".mat" if p.suffix == ".csv" else ".csv").exists()
        if p.name not in folders.get(p.parent, ()) and (p.parent in folders or pair) \
                and not p.with_suffix(".json").exists():
            out.append(p)
    return out


def check_target(directory) -> Path:
    """The folder or file to check, as a Path; a missing one is bad input (ScenarioError), raised
    before any scenario is loaded or run, not a shortfall of the check."""
    target = Path(directory)
    if not target.exists():
        raise ScenarioError(target, "", "no such file or folder (expected a scenario file "
                            "(.toml), a result set (.json) or a folder of them)")
    return target


def files_to_check(target: Path, pattern=None):
    """[(path, kind)] under target (or target itself), filtered by an fnmatch pattern on the path
    relative to target, the file name or its stem; orphan data files are of kind 'orphan'."""
    if target.is_file() or special_kind(target) is not None:
        found = [target]
    else:
        found = sorted([*target.rglob("*.toml"), *target.rglob("*.json")])
    out = []
    for p in found:
        rel = p.relative_to(target).as_posix() if p != target else p.name
        if pattern and not any(fnmatch.fnmatchcase(x, pattern) for x in (rel, p.name, p.stem)):
            continue
        if p.is_dir():
            continue
        kind = _kind(p)
        if kind is not None:
            out.append((p, kind))
    if target.is_dir():
        for p in orphans(target, [p for p, kind in out if kind == "set"]):
            rel = p.relative_to(target).as_posix()
            if not pattern or any(fnmatch.fnmatchcase(x, pattern) for x in (rel, p.name, p.stem)):
                out.append((p, "orphan"))
    return out


def _check_set(path, entry):
    """A result set: its files match its manifest, it is complete, and its figures meet its
    scenario's [expect] bounds again (as Result.check() does after a run)."""
    try:
        res = Result.load(path)
    except OutputError as e:
        return [Shortfall(str(path), "result set", detail=str(e))]
    meta = res.metadata
    if meta.get("complete") is False:  # whole, but of a run that stopped early: not a pass
        return [Shortfall(str(path), "result set", detail=(
            f"incomplete ({meta.get('stopped')}): {meta.get('samples')} of "
            f"{meta.get('samples_planned')} samples recorded"))]
    if res.scenario is None:
        try:
            bounded = "expect" in tomllib.loads(meta.get("scenario_text") or "")
        except tomllib.TOMLDecodeError:
            bounded = True
        return [Shortfall(str(path), "result set", detail=(
            "its scenario could not be rebuilt from the manifest (its FMUs moved?): its "
            "[expect] bounds were not re-checked"))] if bounded else []
    for x in res.scenario.expect:
        try:
            m = res.metrics_for(x)
        except ValueError:
            continue  # res.check() names it
        entry["metrics"].append({"e": x.label(), **m.as_dict(), "bounds": x.bounds()})
    return [Shortfall(str(path), s.what, s.value, s.bound, s.detail) for s in res.check()]


def check_one(path, kind, build_dir=None, progress=False):
    """The report entry of one file: {"scenario", "ok", "metrics", "shortfalls", ...}."""
    entry = {"scenario": str(path), "ok": True, "metrics": [], "shortfalls": []}
    t0 = time.perf_counter()
    found = []
    if kind == "parameters":
        entry["skipped"] = "not a scenario"
    elif kind == "set":
        entry["kind"] = "result set"
        found = _check_set(path, entry)
    elif kind == "special":
        found = [Shortfall(str(path), "file", detail=(
            f"is {special_kind(path)}, not a regular file: not opened, not checked"))]
    elif kind == "orphan":
        found = [Shortfall(str(path), "result set", detail=(
            "a data file that no manifest lists (a write that failed or was killed before its "
            f"manifest; expected {path.with_suffix('.json').name})"))]
    else:
        try:
            sc = Scenario.load(path, build_dir=build_dir)
            if not sc.expect:
                entry["skipped"] = "no [expect]"
            else:
                res = run_master(sc, progress=progress)
                for x in sc.expect:
                    m = res.metrics_for(x)
                    entry["metrics"].append({"e": x.label(), **m.as_dict(),
                                             "bounds": x.bounds()})
                found = res.check()
        except (ScenarioError, FMUError, ValueError, KeyError) as e:
            found = [Shortfall(str(path), "error", detail=str(e))]
    entry["shortfalls"] = [s.as_dict() for s in found]
    entry["ok"] = not found
    entry["time_s"] = time.perf_counter() - t0
    return entry


def check(directory, json=False, *, build_dir=None, stream=None, progress=False, junit=None,
          pattern=None, workers=1):
    """Check every scenario (run its [expect]) and result set under `directory` (or the one
    file); print a report (text, or JSON with json=True), write JUnit XML to `junit` if given,
    and return the list of Shortfalls (empty: all met). `workers` > 1 runs scenarios in that many
    processes; the report keeps the files' order. A missing `directory` raises ScenarioError."""
    stream = stream or sys.stdout
    build_dir = default_build_dir(build_dir)
    target = check_target(directory)
    shortfalls, report = [], []
    files = files_to_check(target, pattern)
    jobs = [(p, kind, build_dir, progress) for p, kind in files]
    if workers > 1 and len(jobs) > 1:
        report = in_processes(check_one, jobs, workers)
    else:
        report = [check_one(*job) for job in jobs]
    for entry in report:
        shortfalls.extend(Shortfall(**s) for s in entry["shortfalls"])
    n_checked = sum(1 for e in report if "skipped" not in e)
    if not n_checked:  # nothing verified is not a pass
        what = f" matching {pattern!r}" if pattern else ""
        shortfalls.append(Shortfall(str(target), "check", detail=(
            f"no scenario with [expect] or result set{what} found"
            + (f" ({len(report)} file(s) skipped)" if report else " (no .toml files)"))))
    if junit:
        write_junit(junit, report, shortfalls)
    if json:
        stream.write(_json.dumps({"ok": not shortfalls, "scenarios": report,
                                  "shortfalls": [s.as_dict() for s in shortfalls]}, indent=1))
        stream.write("\n")
    else:
        write_text(stream, report, shortfalls, n_checked)
    return shortfalls


def in_processes(fn, jobs, workers):
    """[fn(*job)] in `workers` processes, in the jobs' order. A worker that dies (the OOM killer,
    a crash in an FMU) breaks the pool: the jobs it took down are run again, each in a process of
    its own, and one that kills its own process too is a failed entry naming it (lost_entry);
    the report is still made."""
    # spawn: a fresh interpreter per worker (no FMU library state copied by fork)
    ctx = multiprocessing.get_context("spawn")
    report = [None] * len(jobs)
    broken = _pool_run(fn, jobs, range(len(jobs)), workers, ctx, report)
    for i in broken:
        if _pool_run(fn, jobs, [i], 1, ctx, report):
            report[i] = lost_entry(jobs[i][0])
    return report


def _pool_run(fn, jobs, which, workers, ctx, report):
    """Run jobs[i] for i in `which` into report[i]; returns the i whose process pool broke."""
    broken = []
    with concurrent.futures.ProcessPoolExecutor(workers, mp_context=ctx) as pool:
        # the workers start (at the first submit) with Ctrl-C ignored, which exec keeps: it is
        # the parent's to handle, not a traceback from a worker's imports; a run in progress
        # still stops, by its own trap (cosim.master.SignalTrap)
        old = signal.signal(signal.SIGINT, signal.SIG_IGN)
        try:
            futures = {i: pool.submit(fn, *jobs[i]) for i in which}
        finally:
            signal.signal(signal.SIGINT, old)
        try:
            for i, f in futures.items():
                try:
                    report[i] = f.result()
                except concurrent.futures.process.BrokenProcessPool:
                    broken.append(i)
        except KeyboardInterrupt:  # Ctrl-C: the running runs stop too; start no more
            pool.shutdown(cancel_futures=True)
            raise
    return broken


def lost_entry(path):
    return {"scenario": str(path), "ok": False, "metrics": [], "time_s": 0.0,
            "shortfalls": [Shortfall(str(path), "error", detail=(
                "its worker process died while checking it (killed, e.g. by the OOM killer, or "
                "crashed), and again when run alone")).as_dict()]}


def figures(m):
    """`MAX 2.60 % <= 3.0, RMS 0.0771 µm <= 0.2`: each figure with its bound, if it has one."""
    parts = []
    for key, (label, unit) in LABELS.items():
        bound = m.get("bounds", {}).get(key)
        if bound is None and key == "max_abs_um":
            continue
        parts.append(f"{label} {m[key]:#.3g} {unit}" + (f" <= {bound}" if bound is not None
                                                          else ""))
    return ", ".join(parts)


def write_text(stream, report, shortfalls, n_checked):
    for entry in report:
        if "skipped" in entry:
            stream.write(f"skip  {entry['scenario']} ({entry['skipped']})\n")
            continue
        text = "; ".join(figures(m) for m in entry["metrics"])
        stream.write(f"{'ok  ' if entry['ok'] else 'FAIL'}  {entry['scenario']}"
                     + (f"  {text}" if text else "")
                     + ("  (result set matches its manifest)" if entry.get("kind") and entry["ok"]
                        else "") + "\n")
    for s in shortfalls:
        stream.write(f"shortfall: {s}\n")
    stream.write(f"{n_checked} scenario(s) checked, {len(shortfalls)} shortfall(s)\n")


def write_junit(path, report, shortfalls):
    """JUnit XML (the schema CI systems read): one testcase per file, failure = its shortfalls,
    skipped = not a scenario / no [expect]; a check-level shortfall is a testcase of its own."""
    suite = ET.Element("testsuite", name="pmp check")
    cases = []
    for entry in report:
        p = Path(entry["scenario"])
        case = ET.SubElement(suite, "testcase", classname=p.parent.as_posix().replace("/", "."),
                             name=p.name, time=f"{entry.get('time_s', 0.0):.3f}")
        if "skipped" in entry:
            ET.SubElement(case, "skipped", message=entry["skipped"])
        elif not entry["ok"]:
            text = "\n".join(str(Shortfall(**s)) for s in entry["shortfalls"])
            fail = ET.SubElement(case, "failure", message=text.splitlines()[0])
            fail.text = text
        else:
            ET.SubElement(case, "system-out").text = "; ".join(figures(m)
                                                               for m in entry["metrics"])
        cases.append(case)
    for s in shortfalls:
        if s.what == "check":
            case = ET.SubElement(suite, "testcase", classname="check", name=s.scenario)
            ET.SubElement(case, "failure", message=str(s))
            cases.append(case)
    suite.set("tests", str(len(cases)))
    suite.set("failures", str(sum(1 for c in cases if c.find("failure") is not None)))
    suite.set("skipped", str(sum(1 for c in cases if c.find("skipped") is not None)))
    suite.set("errors", "0")
    ET.indent(suite)
    write_text_atomic(path, ET.tostring(suite, encoding="unicode", xml_declaration=True) + "\n")
