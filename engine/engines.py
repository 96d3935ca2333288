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


def run_with(sc, engine="fast", **kw):
    """(Result, engine used) of one scenario."""
    if engine not in ENGINES:
        raise ValueError(f"--engine {engine!r}: unknown (accepted: {', '.join(ENGINES)})")
    if engine == "fast":
        from engine import fast  # why: numba compiles on first import; fmu runs need none of it
        why = fast.unsupported(sc)
        if why is None:
            return fast.run(sc, **kw), "fast"
        _notice(sc, why)
    kw.pop("record", None)
    return run_master(sc, progress=kw.get("progress", False)), "fmu"
