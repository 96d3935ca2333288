"""Memory checked before the work (docs/reliability.md): a run whose buffers would exceed the
memory limit is refused in one line before they are allocated, instead of growing until the
kernel's OOM killer ends the process (exit 137, no message) or numpy's ArrayMemoryError.

The limit: `--memory-limit SIZE` (pmp run / check), else $PMP_MEMORY_LIMIT, else half of this
machine's RAM. SIZE is bytes with an optional unit (`512M`, `8G`, `1.5GiB`) or a share of RAM
(`75%`)."""
from __future__ import annotations

import functools
import os
import re

ENV = "PMP_MEMORY_LIMIT"
DEFAULT_SHARE = 0.5  # of the machine's RAM: the rest for the OS, the FMUs' own state, the writer
_UNITS = {"": 1, "k": 1e3, "m": 1e6, "g": 1e9, "t": 1e12, "ki": 2**10, "mi": 2**20,
          "gi": 2**30, "ti": 2**40}
_SIZE = re.compile(r"^\s*(\d+(?:\.\d*)?|\.\d+)\s*(%|[kmgt]i?)?b?\s*$", re.IGNORECASE)


class MemoryLimitError(ValueError):
    """A run that would not fit the memory limit: one line naming it, the need and the limit."""


@functools.lru_cache(maxsize=1)
def ram_bytes():
    """The machine's physical memory."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 16 << 30  # unknown (not POSIX): a modest machine


def parse_size(text, what="--memory-limit"):
    """`8G`, `512MiB`, `1e9` (bytes), `75%` (of RAM) -> bytes; ValueError names `what`."""
    m = _SIZE.match(str(text))
    if not m:
        raise ValueError(f"{what} {text!r}: expected a size such as 8G, 512M, 1.5GiB or 75% "
                         "(of this machine's RAM)")
    number, unit = float(m.group(1)), (m.group(2) or "").lower()
    size = number / 100 * ram_bytes() if unit == "%" else number * _UNITS[unit]
    if not size > 0:
        raise ValueError(f"{what} {text!r}: must be > 0")
    return int(size)


def limit():
    """(bytes, where it comes from)."""
    given = os.environ.get(ENV)
    if given:
        return parse_size(given, f"${ENV}"), f"${ENV}={given}"
    return int(DEFAULT_SHARE * ram_bytes()), f"half of this machine's {_shown(ram_bytes())}"


def _shown(n):
    for unit, size in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{n} bytes"


def check(nbytes, what, where, advice="shorten the run (--duration) or record fewer signals"):
    """Raise MemoryLimitError unless `nbytes` (the work's buffers) fit the limit."""
    cap, source = limit()
    if nbytes > cap:
        raise MemoryLimitError(
            f"{where}: {what} needs {_shown(nbytes)}, more than the memory limit of "
            f"{_shown(cap)} ({source}); {advice}, or raise the limit (--memory-limit, "
            "$PMP_MEMORY_LIMIT)")


def check_run(n_steps, columns, where, copies=2):
    """A run's buffer of (n_steps + 2) rows of `columns` doubles, and the recording copied out
    of it (`copies` in all)."""
    check(copies * 8 * (n_steps + 2) * max(columns, 1),
          f"a run of {n_steps} steps x {columns} columns", where)


def check_scenario(sc):
    """Before anything samples a whole run (the range warnings sample the reference, the master
    and the fast engine allocate their buffers): the run of `sc` fits the limit."""
    from .plan import Plan  # why here: memory.py sits below the master's modules
    check_run(sc.n_steps + getattr(sc, "stop_time_row", 0), Plan(sc).ncols, sc.source)
