"""Which engine runs a scenario: `fmu` (the co-simulation master, any FMUs) or `fast` (the
compiled closed loop of engine.fast, only for the project's own FMUs).

`run_with(scenario, "fast")` falls back to the master, with a one-line notice on stderr, when a
scenario holds an FMU that is not PmpPlant, PmpController or PmpDaq (engine.fast.supports says
which).
"""
from __future__ import annotations

import sys

from cosim import run as run_master

ENGINES = ("fast", "fmu")
_noticed = set()


def _notice(sc, why):
    key = (sc.source, why)
    if key not in _noticed:  # once per scenario and reason: a sweep would say it 1,000 times
        _noticed.add(key)
        print(f"[engine] {sc.name}: {why}; running it with --engine fmu", file=sys.stderr)


def run_with(sc, engine="fast", record="all", progress=False):
    """(Result, engine used) of one scenario; record="metrics" records only what [expect] needs
    (fast engine only)."""
    if engine not in ENGINES:
        raise ValueError(f"--engine {engine!r}: unknown (accepted: {', '.join(ENGINES)})")
    if engine == "fast":
        from engine import fast  # why: numba loads only when the fast engine runs
        why = fast.unsupported(sc)
        if why is None:
            return fast.run(sc, record=record), "fast"
        _notice(sc, why)
    return run_master(sc, progress=progress), "fmu"


def run_fast(sc, progress=None, **_):
    """`pmp run --engine fast`: the fast engine, or the master for other FMUs (one notice)."""
    return run_with(sc, "fast", progress=progress)[0]


# for cosim.cli.add_run_parser(subparsers, engines=RUN_ENGINES): fmu stays the default
RUN_ENGINES = {"fmu": run_master, "fast": run_fast}
