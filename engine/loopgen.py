"""The compiled step loop of one scenario topology, generated as Python source and compiled by
numba (the master generates its per-step fmi2 calls the same way, cosim/master.py).

Each FMU of the scenario is one kernel call per step, in the scenario's order, with its inputs
read from and its outputs written to the run buffer at the rows and columns of `cosim.Plan`
(row 1 + k + offset holds sample k + offset), so the recording alignment is the master's by
construction:

    PmpPlant       w = plant_step(*args, u); y = plant_measure(z, s, p, noise[k + 1])
    PmpController  u, e, ym, kc = controller_step(*args, r, y, r_next)
    PmpDaq         no call: its outputs are the recording, written into the buffer before the loop

The kernels are the model core's own functions compiled by engine/jit.py. A generated module is
written once into the cache folder under a name made of its source and the kernels' digest, so
numba's on-disk cache (cache=True) is valid across processes (sweep workers compile once per
machine, not once per run) and is never reused after the core's equations change.
"""
from __future__ import annotations

import functools
import hashlib
import importlib.util
import os
import re
import stat
import sys
from pathlib import Path

CHUNK = 200_000  # steps per compiled call: Ctrl-C is seen between calls (about 10 ms)


class CacheError(ValueError):
    """An engine cache folder that others could write: one line naming it."""


def cache_dir():
    """$PMP_ENGINE_CACHE, else $XDG_CACHE_HOME/pmp-cosim/engine (default ~/.cache): made private
    (0700) if missing. The engine imports the loop modules it finds there and numba unpickles
    its index and compiled code from its __pycache__, so a folder that is not the user's own, or
    that group or others can write, is refused (CacheError): code planted there would run."""
    given = os.environ.get("PMP_ENGINE_CACHE")
    if given:
        path = Path(given)
    else:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        path = Path(base) / "pmp-cosim" / "engine"
    where = f"PMP_ENGINE_CACHE={given}: " if given else ""
    try:
        path.mkdir(mode=0o700, parents=True, exist_ok=True)
    except OSError as e:
        raise CacheError(f"{where}{path}: cannot make the engine cache ({e.strerror or e})") \
            from None
    for folder in (path, path / "__pycache__"):
        try:
            st = os.lstat(folder)
        except FileNotFoundError:
            continue
        if stat.S_ISLNK(st.st_mode) or st.st_uid != os.geteuid() or st.st_mode & 0o022:
            why = ("is a link" if stat.S_ISLNK(st.st_mode) else
                   f"belongs to uid {st.st_uid}" if st.st_uid != os.geteuid() else
                   f"is writable by {'group and others' if st.st_mode & 0o002 else 'its group'} "
                   f"(mode {stat.S_IMODE(st.st_mode):04o})")
            raise CacheError(
                f"{where}{folder}: the engine cache {why}; the engine runs code from it, so it "
                f"must be your own and private: chmod 700 it, or set PMP_ENGINE_CACHE to a "
                "folder of your own (docs/scale.md)")
    return path


@functools.lru_cache(maxsize=None)
def kernels_digest():
    """The digest of the sources numba compiles (engine.jit.sources_digest), once a process."""
    from engine import jit  # why: numba loads with the kernels, only when a loop is built
    return jit.sources_digest()[:16]


_STORE = re.compile(r"^buf\[k \+ (\d+), (\d+)\] = (.+)$")
_ASSIGN = re.compile(r"^([\w, ]+) = ")


def forwarded(body):
    """(lines before the loop, loop body) with every buffer cell written in the body kept in a
    local as well, and read from it: later in the same step (`buf[k + R, C] = x`, then x for
    buf[k + R, C]), and in the next step for a cell of the following row (written at row 2, read
    at row 1 before that write: the local is carried, starting from buf[k0 + 1, C]). The buffer
    still gets every value; the chain from the plant's y to the controller's u then no longer
    waits for a store and a load of the same cell (measured: about 2 ns of 76 a step)."""
    pre, out, local = [], [], {}
    stores = [(i, int(m.group(1)), int(m.group(2))) for i, line in enumerate(body)
              for m in [_STORE.match(line)] if m]
    for i, row, col in stores:
        reads = [j for j, line in enumerate(body) if f"buf[k + {row - 1}, {col}]" in line]
        if row == 2 and reads and max(reads) < i and all(r != 1 or c != col for _, r, c in stores):
            local[(1, col)] = f"c{col}"  # carried from the last step
            pre.append(f"c{col} = buf[k0 + 1, {col}]")
    for i, line in enumerate(body):
        m = _STORE.match(line)
        rhs = m.group(3) if m else line
        for (row, col), name in local.items():
            rhs = rhs.replace(f"buf[k + {row}, {col}]", name)
        if not m:
            out.append(rhs)
            assigned = _ASSIGN.match(rhs)
            if assigned:  # a name stored earlier is reassigned (a second FMU of the same kind)
                names = {n.strip() for n in assigned.group(1).split(",")}
                local = {cell: n for cell, n in local.items() if n not in names}
            continue
        row, col = int(m.group(1)), int(m.group(2))
        name = local.get((row - 1, col)) if row == 2 and (row - 1, col) in local else None
        if name is None:
            name = rhs if rhs.isidentifier() else f"c{col}_{row}"
        if name != rhs:
            out.append(f"{name} = {rhs}")
        out.append(f"buf[k + {row}, {col}] = {name}")
        if (row - 1, col) not in local or row != 2:
            local[(row, col)] = name
    return pre, out


def source(steps, nargs):
    """Module text of a loop over `steps` (one line list per FMU, see engine.fast) taking the
    buffer, k0, k1 and the kernels' arguments a0 .. a{nargs-1}."""
    return _source(tuple(line for step in steps for line in step), nargs)


@functools.lru_cache(maxsize=256)  # a sweep builds the same text for every run (~0.1 ms each)
def _source(lines, nargs):
    args = ", ".join(f"a{i}" for i in range(nargs))
    pre, body = forwarded(list(lines))
    return ("# generated by engine/loopgen.py: one scenario topology's step loop\n"
            "import numba\n"
            "from engine.jit import controller_step, plant_measure, plant_step\n\n\n"
            # _nrt=False: no reference counting of the array arguments (the loop allocates
            # nothing; the caller holds them): numba otherwise increfs and decrefs each array at
            # every inlined kernel call, atomically, per sample (sine_100hz_ibw_mrac: 145 -> 76 ns a step)
            "@numba.njit(cache=True, nogil=True, _nrt=False)\n"
            f"def loop(buf, k0, k1{', ' if args else ''}{args}):\n"
            + "".join(f"    {line}\n" for line in pre) +
            "    for k in range(k0, k1):\n"
            + "".join(f"        {line}\n" for line in body or ["pass"]) +
            "    return k1\n")


def batch_source(steps, nargs, roles):
    """Module text of `batch(bufs, k1, b0 .. b{nargs-1})`: the loop of `source` over many runs of
    one topology in one compiled call (engine/batch.py). Run i steps bufs[i] (its own buffer, as
    one run's) from sample 0 to k1 with kernel argument j taken from b{j} by roles[j]:
    "shared" b{j} itself (the same for every run: a parameter tuple no run varies), "row" b{j}[i]
    (a state array or the noise, one row a run), or an int L, a tuple of L floats from the row
    b{j}[i] (a parameter tuple the runs vary). Each run is the very loop of `source`."""
    return _batch_source(tuple(line for step in steps for line in step), nargs, tuple(roles))


@functools.lru_cache(maxsize=64)
def _batch_source(lines, nargs, roles):
    pre, body = forwarded(list(lines))
    bind = []
    for j, role in enumerate(roles):
        if role == "shared":
            bind.append(f"a{j} = b{j}")
        elif role == "row":
            bind.append(f"a{j} = b{j}[i]")
        else:
            bind.append(f"a{j} = (" + "".join(f"b{j}[i, {m}], " for m in range(int(role))) + ")")
    args = "".join(f", b{j}" for j in range(nargs))
    return ("# generated by engine/loopgen.py: one scenario topology's step loop over a batch of runs\n"
            "import numba\n"
            "from engine.jit import controller_step, plant_measure, plant_step\n\n\n"
            "@numba.njit(cache=True, nogil=True, _nrt=False)\n"
            f"def loop(bufs, k1{args}):\n"
            "    for i in range(bufs.shape[0]):\n"
            "        buf = bufs[i]\n"
            + "".join(f"        {line}\n" for line in bind) +
            "        k0 = 0\n"
            + "".join(f"        {line}\n" for line in pre) +
            "        for k in range(k0, k1):\n"
            + "".join(f"            {line}\n" for line in body or ["pass"]) +
            "    return bufs.shape[0]\n")


_loaded = {}


def compiled(text):
    """The `loop` of a generated module text, written to and imported from the cache folder."""
    key = hashlib.sha256((kernels_digest() + text).encode()).hexdigest()[:20]
    if key in _loaded:
        return _loaded[key]
    folder = cache_dir()  # refused before anything is read from it
    path = folder / f"loop_{key}.py"
    if not path.exists() or path.read_text() != text:
        from fmus.pmp_model.files import write_text_atomic  # the one atomic write
        write_text_atomic(path, text)
    name = f"_pmp_engine_loop_{key}"
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    _loaded[key] = mod.loop
    return mod.loop
