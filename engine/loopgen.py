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

import contextlib
import functools
import hashlib
import importlib.util
import os
import stat
import sys
from pathlib import Path

from . import native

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


# the modules the compiled kernels come from (engine/jit.py compiles the core's functions of the
# first six; tests/engine/test_jit.py checks that the list holds all of jit.KERNELS'): a loop
# compiled from them is stale when one of them changes
KERNEL_SOURCES = ("fmus.pmp_model.bouc_wen", "fmus.pmp_model.controllers", "fmus.pmp_model.creep",
                  "fmus.pmp_model.linear",
                  "fmus.pmp_model.plant", "fmus.pmp_model.prandtl_ishlinskii", "engine.elementary",
                  "engine.jit")


def sources_digest():
    """sha256 of KERNEL_SOURCES' files (each its module name, a NUL, its bytes; by name), read
    without importing them: finding a cached loop imports no numba."""
    h = hashlib.sha256()
    for name in sorted(KERNEL_SOURCES):
        with open(importlib.util.find_spec(name).origin, "rb") as fh:
            h.update(name.encode() + b"\0" + fh.read())
    return h.hexdigest()


@functools.lru_cache(maxsize=None)
def kernels_digest():
    """sources_digest, short, once a process."""
    return sources_digest()[:16]


class Cells:
    """The buffer cells of one step loop as locals, named while its lines are made (engine.fast's
    read and write): a cell written in the step is kept in a local as well, and a later read of
    it in the same step is that local; a column written at row 2 (a state offset: the plant's y)
    and read at row 1 is `carried`: its local holds row k + 1 from the last step's write (first
    from buf[k0 + 1, C], a line before the loop) until this step writes it. The buffer still
    gets every value; the chain from the plant's y to the controller's u then no longer waits for
    a store and a load of the same cell (measured: about 2 ns of 76 a step)."""

    def __init__(self, carried=()):
        self.carried = frozenset(carried)
        self.pre, self._names, self._written = [], {}, set()
        self._reads = []  # (row, col, written before in the step) of each buffer read made

    def read(self, row, col):
        """The expression of cell (k + row, col) at this point of the step."""
        name = self._names.get((row, col))
        if name is not None:
            return name
        if row == 1 and col in self.carried and (2, col) not in self._written:
            line = f"c{col} = buf[k0 + 1, {col}]"
            if line not in self.pre:
                self.pre.append(line)
                self._reads.append((1, col, False))  # before step k0 (row k0 + 1)
            return f"c{col}"
        self._reads.append((row, col, (row, col) in self._written))
        return f"buf[k + {row}, {col}]"

    def written(self):
        """The buffer columns the loop writes (every other one holds what it was filled with)."""
        return frozenset(col for _, col in self._written)

    def rereadable(self):
        """Whether a buffer the loop has stepped can be stepped again for another run as it is,
        without its first filling again: every cell the loop reads is one it never writes or one
        the run writes before that read (at an earlier step, or earlier in the same step), so a
        run reads nothing a previous one left (engine/batch.py reuses its runs' buffers)."""
        writes = {}
        for row, col in self._written:
            writes.setdefault(col, []).append(row)
        # cell (k + row, col) read at step k is written at step k + row - w, from step 0 on
        return not any(row > w or row == w and not before
                       for row, col, before in self._reads for w in writes.get(col, ()))

    def assigned(self, name):
        """A kernel call assigns `name`: cells held in it so far are no longer."""
        self._names = {cell: n for cell, n in self._names.items() if n != name}

    def write(self, row, col, expr):
        """The lines that store expr into cell (k + row, col), keeping it in a local."""
        carried = row == 2 and col in self.carried
        name = f"c{col}" if carried else expr if expr.isidentifier() else f"c{col}_{row}"
        self._written.add((row, col))
        if not carried:
            self._names[(row, col)] = name
        return ([] if name == expr else [f"{name} = {expr}"]) + [f"buf[k + {row}, {col}] = {name}"]


def source(steps, nargs, pre=()):
    """Module text of a loop over `steps` (one line list per FMU, see engine.fast; `pre`: the
    lines before the loop, Cells.pre) taking the buffer, k0, k1 and the kernels' arguments
    a0 .. a{nargs-1}."""
    return _source(tuple(line for step in steps for line in step), nargs, tuple(pre))


@functools.lru_cache(maxsize=256)  # a sweep builds the same text for every run (~0.1 ms each)
def _source(body, nargs, pre):
    args = ", ".join(f"a{i}" for i in range(nargs))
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


def batch_source(steps, nargs, roles, pre=()):
    """Module text of `batch(bufs, k1, b0 .. b{nargs-1})`: the loop of `source` over many runs of
    one topology in one compiled call (engine/batch.py). Run i steps bufs[i] (its own buffer, as
    one run's) from sample 0 to k1 with kernel argument j taken from b{j} by roles[j]:
    "shared" b{j} itself (the same for every run: a parameter tuple no run varies), "row" b{j}[i]
    (a state array or the noise, one row a run), or an int L, a tuple of L floats from the row
    b{j}[i] (a parameter tuple the runs vary). Each run is the very loop of `source`."""
    return _batch_source(tuple(line for step in steps for line in step), nargs, tuple(roles),
                         tuple(pre))


@functools.lru_cache(maxsize=64)
def _batch_source(body, nargs, roles, pre):
    bind = []
    for j, role in enumerate(roles):
        if role == "shared":
            bind.append(f"a{j} = b{j}")
        elif role == "row":
            bind.append(f"a{j} = b{j}[i]")
        else:
            bind.append(f"a{j} = (" + "".join(f"b{j}[i, {m}], " for m in range(int(role))) + ")")
    args = "".join(f", b{j}" for j in range(nargs))
    return ("# generated by engine/loopgen.py: one topology's step loop over a batch of runs\n"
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


def loop_key(text):
    """The key of a generated loop text: its kernels' digest and the text."""
    return hashlib.sha256((kernels_digest() + text).encode()).hexdigest()[:20]


def compiled(text):
    """The `loop` of a generated module text (numba's dispatcher), written to and imported from
    the cache folder."""
    key = loop_key(text)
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


def builds_here():
    """Whether this process builds a missing native library: not when numba is loaded already
    (its dispatcher costs nothing more here, a build seconds)."""
    return "numba" not in sys.modules


class Replay(Exception):
    """The native loop raised (a numba exception cannot cross its C call): run again on numba's
    dispatcher, which raises it where and as it did (Loop now uses the dispatcher)."""


class Loop:
    """loop(buf, k0, k1, *args) -> k1 of a generated text: the engine cache's native library for
    these argument kinds when there is one (engine/native.py: no numba in the process), else
    numba's dispatcher (`dispatcher`). A library missing is built where numba is not loaded yet
    (numba would load for this loop alone; a process that has it keeps its dispatcher)."""

    def __init__(self, text):
        self.text, self.key = text, loop_key(text)
        self._libraries = {}  # argument kinds -> native.Library, or None: the dispatcher

    @property
    def dispatcher(self):
        return compiled(self.text)

    def __call__(self, buf, k0, k1, *args):
        kinds = native.kinds(buf, args) if native.enabled() else None
        lib = self._libraries.get(kinds, False) if kinds is not None else None
        if lib is False:
            lib = self._libraries[kinds] = self._library(kinds)
        if lib is None:
            return self.dispatcher(buf, k0, k1, *args)
        k = lib(buf, k0, k1, *args)
        if k < 0:
            self._libraries[kinds] = None
            raise Replay(f"{self.key}: the native loop raised")
        return k

    def _library(self, kinds):
        path = cache_dir() / native.name(self.key, kinds)
        failed = path.with_name(path.name + native.FAILED)
        if not path.exists():
            if failed.exists() or not builds_here():
                return None
            try:
                native.build(self.dispatcher, kinds, path)
            except Exception as e:  # noqa: BLE001 - numba's then (which raises what is its own)
                if not isinstance(e, OSError):  # cc or numba refused it: not tried again
                    from fmus.pmp_model.files import write_text_atomic  # the one atomic write
                    with contextlib.suppress(OSError):
                        write_text_atomic(failed, f"{e}\n")
                return None
        try:
            return native.Library(path, kinds)
        except OSError:  # not loadable here after all: numba's
            return None
