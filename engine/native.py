"""A compiled step loop as a shared library of the engine cache, called through ctypes: a process
whose loop is cached imports no numba (docs/scale.md, "Start-up").

numba's own cache keeps a loop's machine code, but loading it imports numba (0.3-0.5 s) and
refreshes its typing and target registries (0.3-0.5 s more, scipy.linalg among them). Here the
same compiled code is kept as a plain shared object instead:

- the entry is a `numba.cfunc` over the generated loop (engine/loopgen.py), C arguments only: the
  buffer and each state array as a pointer and a length (viewed again as the very array types
  numba gave the loop: `carray`/`farray`), a parameter tuple as a pointer to its floats (rebuilt
  as the same tuple), floats and ints as themselves;
- its final LLVM module (the loop's optimised IR, linked in) is emitted as position-independent
  object code for this host's CPU and linked by the system's C compiler (`$CC`, else `cc`) with
  a named C entry, `pmp_loop`;
- a numba exception cannot cross a C call: the entry catches it and returns -1; the caller
  (engine.fast) then runs the whole run again on numba's dispatcher, which raises it as before.
  The cfunc's own error path (never taken, since the entry catches everything) refers to numba's
  helpers that only a numba process has; they are defined in the library as functions that abort.

The IR is numba's, unchanged, with no fast-math, so the samples equal the dispatcher's to the bit
(tests/engine/test_native.py). The library's name is made of the loop's key, the argument kinds,
this host's CPU (its /proc/cpuinfo model and flags), Python's, numba's and llvmlite's versions.
It is built in a process that would load numba only for this loop anyway (engine.loopgen.Loop);
without a C compiler, or off Linux, the loop stays numba's. PMP_ENGINE_NATIVE=0 turns it off.
"""
from __future__ import annotations

import ctypes
import functools
import hashlib
import importlib.util
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ENV = "PMP_ENGINE_NATIVE"
FAILED = ".failed"  # beside a library that could not be built: the reason; never retried


def enabled():
    """Whether loops may run as native libraries here (checked at every call: cheap)."""
    return _enabled(os.environ.get(ENV, "1"), os.environ.get("CC"))


@functools.lru_cache(maxsize=8)
def _enabled(flag, cc):
    return flag != "0" and host() is not None and compiler() is not None


def compiler():
    return _compiler(os.environ.get("CC") or "cc")


@functools.lru_cache(maxsize=8)
def _compiler(cc):
    return shutil.which(cc)


def _version_of(package):
    """A package's version from its _version.py text, without importing it (numba, llvmlite)."""
    spec = importlib.util.find_spec(package)
    if spec is None or not spec.submodule_search_locations:
        return None
    try:
        text = (Path(spec.submodule_search_locations[0]) / "_version.py").read_text()
    except OSError:
        return None
    # numba's versioneer writes "version": "0.68.1", llvmlite's version_version = '0.50.0'
    m = re.search(r"""["']?version(?:_version)?["']?\s*[:=]\s*["']([^"']+)["']""", text)
    return m.group(1) if m else None


@functools.lru_cache(maxsize=None)
def host():
    """What the machine code depends on: the CPU (model and flags of /proc/cpuinfo), the machine,
    Python's, numba's and llvmlite's versions, the C compiler; None where it is unknown."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            first = f.read().split("\n\n", 1)[0]
    except OSError:
        return None
    cpu = [line for line in first.splitlines() if line.startswith(("model name", "flags"))]
    versions = (_version_of("numba"), _version_of("llvmlite"))
    if not cpu or None in versions:
        return None
    return "\n".join([platform.machine(), sys.version, *versions, str(compiler()), *cpu])


def kinds(buf, args):
    """The C form of a loop call's arguments, or None if one is not of a form the entry takes:
    the buffer's layout ("C" or "F": numba's C when both), then per argument "a" (a float64
    contiguous 1-D array), L (a tuple of L floats), "f" (a float), "i" (an int)."""
    if not (isinstance(buf, np.ndarray) and buf.dtype == np.float64 and buf.ndim == 2):
        return None
    layout = "C" if buf.flags.c_contiguous else "F" if buf.flags.f_contiguous else None
    if layout is None:
        return None
    out = [layout]
    for a in args:
        if isinstance(a, np.ndarray):
            if a.dtype != np.float64 or a.ndim != 1 or not a.flags.c_contiguous:
                return None
            out.append("a")
        elif isinstance(a, tuple):
            if not all(type(x) is float for x in a):
                return None
            out.append(len(a))
        elif type(a) is float:
            out.append("f")
        elif type(a) is int and -2**63 <= a < 2**63:
            out.append("i")
        else:
            return None
    return tuple(out)


def name(loop_key, kinds_):
    """The library's file name for this loop and these argument kinds on this host."""
    h = hashlib.sha256(f"{loop_key}\n{kinds_!r}\n{host()}".encode()).hexdigest()[:24]
    return f"native_{h}.so"


_C = {"f": "double", "i": "int64_t"}  # a scalar argument's C type


def _params(kinds_):
    """[(C type, name)] of the entry's parameters after (bufp, nr, nc, k0, k1)."""
    out = []
    for j, k in enumerate(kinds_[1:]):
        if k == "a":
            out += [("double *", f"p{j}"), ("int64_t", f"n{j}")]
        elif k in ("f", "i"):
            out.append((_C[k], f"a{j}"))
        else:
            out.append(("double *", f"p{j}"))
    return [("double *", "bufp"), ("int64_t", "nr"), ("int64_t", "nc"), ("int64_t", "k0"),
            ("int64_t", "k1"), *out]


def entry_source(kinds_):
    """The cfunc entry's text over `loop` (the generated loop's numba dispatcher)."""
    numba_t = {"double *": "types.CPointer(types.float64)", "int64_t": "types.int64",
               "double": "types.float64"}
    params = _params(kinds_)
    body = [f"buf = numba.{'farray' if kinds_[0] == 'F' else 'carray'}(bufp, (nr, nc))"]
    for j, k in enumerate(kinds_[1:]):
        if k == "a":
            body.append(f"a{j} = numba.carray(p{j}, (n{j},))")
        elif isinstance(k, int):
            body.append(f"a{j} = (" + "".join(f"p{j}[{m}], " for m in range(k)) + ")")
    call = ", ".join(f"a{j}" for j in range(len(kinds_) - 1))
    return ("@cfunc(types.int64(" + ", ".join(numba_t[t] for t, _ in params) + "))\n"
            f"def entry({', '.join(n for _, n in params)}):\n"
            "    try:\n"
            + "".join(f"        {line}\n" for line in body) +
            f"        return loop(buf, k0, k1{', ' if call else ''}{call})\n"
            "    except Exception:  # cannot cross the C call: the caller runs it again on numba\n"
            "        return -1\n")


def _wrapper_c(symbol, kinds_, missing):
    """C text: `pmp_loop` calling the cfunc's symbol, and the never-called helpers aborting."""
    params = _params(kinds_)
    proto = ", ".join(t for t, _ in params)
    lines = ["#include <stdint.h>", "#include <stdio.h>", "#include <stdlib.h>",
             f'extern int64_t pmp_entry({proto}) __asm__("{symbol}");',
             f"int64_t pmp_loop({', '.join(f'{t} {n}' for t, n in params)}) "
             f"{{ return pmp_entry({', '.join(n for _, n in params)}); }}"]
    for i, sym in enumerate(missing):  # the cfunc's error path only (see the module's text)
        lines.append(f'void pmp_never_{i}(void) __asm__("{sym}");')
        lines.append(f'void pmp_never_{i}(void) {{ fputs("engine/native.py: {sym} called '
                     f'(the entry catches every exception)\\n", stderr); abort(); }}')
    return "\n".join(lines) + "\n"


def build(dispatcher, kinds_, path):
    """Compile the entry over `dispatcher` (numba's, of the generated loop), emit it and link it
    into `path` (written in one step). Raises RuntimeError with the reason."""
    import llvmlite.binding as ll  # why here: only a build needs LLVM (and numba)
    import numba  # (as above)
    from numba import cfunc, types  # (as above)
    namespace = {"__name__": "engine_native_entry", "numba": numba, "cfunc": cfunc,
                 "types": types, "loop": dispatcher}
    exec(compile(entry_source(kinds_), "<engine/native.py entry>", "exec"), namespace)
    entry = namespace["entry"]
    module = entry._library._final_module  # numba's optimised, linked module (as its own AOT)
    process = ctypes.CDLL(None)
    missing = [f.name for f in module.functions if f.is_declaration
               and not f.name.startswith("llvm.") and not hasattr(process, f.name)]
    for g in module.global_variables:
        if g.is_declaration and not hasattr(process, g.name):
            raise RuntimeError(f"the compiled loop refers to {g.name}, not in this process")
    target = ll.Target.from_default_triple()
    tm = target.create_target_machine(cpu=ll.get_host_cpu_name(),
                                      features=ll.get_host_cpu_features().flatten(),
                                      opt=3, reloc="pic", codemodel="default")
    with tempfile.TemporaryDirectory(dir=path.parent, prefix=".native-") as tmp:
        obj, c, so = Path(tmp) / "loop.o", Path(tmp) / "entry.c", Path(tmp) / "loop.so"
        obj.write_bytes(tm.emit_object(module))
        c.write_text(_wrapper_c(entry.native_name, kinds_, missing))
        done = subprocess.run([compiler(), "-shared", "-fPIC", "-O2", "-o", str(so), str(obj),
                               str(c), "-lm"], capture_output=True, text=True)
        if done.returncode != 0:
            raise RuntimeError(f"{compiler()} failed: {done.stderr.strip()[:300]}")
        os.replace(so, path)


class Library:
    """`pmp_loop` of a built library as loop(buf, k0, k1, *args) -> k1, or -1 if it raised."""

    def __init__(self, path, kinds_):
        self.kinds = kinds_
        lib = ctypes.CDLL(str(path))
        fn = lib.pmp_loop
        ctype = {"double *": ctypes.c_void_p, "int64_t": ctypes.c_int64, "double": ctypes.c_double}
        fn.argtypes = [ctype[t] for t, _ in _params(kinds_)]
        fn.restype = ctypes.c_int64
        self._lib, self._fn = lib, fn

    def __call__(self, buf, k0, k1, *args):
        c, keep = [buf.ctypes.data, buf.shape[0], buf.shape[1], k0, k1], []
        for a, k in zip(args, self.kinds[1:]):
            if k == "a":
                c += [a.ctypes.data, a.shape[0]]
            elif isinstance(k, int):
                t = np.array(a, dtype=np.float64)
                keep.append(t)  # alive through the call
                c.append(t.ctypes.data)
            else:
                c.append(a)
        return self._fn(*c)
