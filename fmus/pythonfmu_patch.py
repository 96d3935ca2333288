"""A build-time patch of pythonfmu 0.7.0's Linux library: no heap corruption at process exit.

Why (docs/fmi-hosts.md, "Unload", has the measurements): pythonfmu owns the interpreter through a
global `std::shared_ptr<PyState> pyState`; its worker thread runs Py_Initialize and, when the
PyState is destroyed, Py_Finalize. The library holds STB_GNU_UNIQUE symbols (std::regex), so
glibc never unloads it at dlclose and both of its clean-ups run inside the host's exit():

1. `__cxa_atexit` handlers: the static destructor of `pyState` destroys the PyState, whose worker
   finalizes the interpreter, now that the C++ static objects of every library loaded after
   pythonfmu's (scipy's and numpy's extension modules) are already destroyed. Py_Finalize then
   frees module state that points into them: heap corruption, `free` inside Py_FinalizeEx.
2. `_dl_fini`: the library's `__attribute__((destructor))` `onLibraryUnload` calls
   `finalizePythonInterpreter()`, `pyState = nullptr` on the shared_ptr destroyed in 1: it
   decrements a use count inside the freed control block, i.e. malloc's free-list links.

Both corrupt the heap, and the host dies after its last row (SIGSEGV or SIGABRT) in a fraction
of the runs that depends on the heap's layout. The patch:

- `finalizePythonInterpreter` returns at once (`push %rbp` -> `ret`): on Linux nothing else calls
  it, and the static destructor releases the PyState exactly once;
- the worker does not call Py_Finalize (`call Py_Finalize@plt` -> a 5-byte nop): at exit, the
  operating system reclaims the interpreter's memory. What is given up: Python-level atexit
  handlers of FMU code (these FMUs register none) and the flush of Python's own stdio buffers.

The third native fault, a `Py_DECREF` of the borrowed script-module dict per fmi2Instantiate, is
made good in Python (fmus/wrappers/pmp_fmi_glue.py, hold_script_globals). Windows is not patched:
DllMain's DLL_PROCESS_DETACH clears pyState before the DLL's static destructors run.
"""
import hashlib

# sha256 of pythonfmu 0.7.0's binaries/linux64 library -> edits (file offset, old bytes, new bytes)
KNOWN = {
    "4be156a552c16f30eb4395805c59855d8d4086056d0f165442565f6c5fbac0c9": [
        # finalizePythonInterpreter: endbr64; push %rbp  ->  endbr64; ret
        (0x2F7E0, bytes.fromhex("f30f1efa55"), bytes.fromhex("f30f1efac3")),
        # PyState::Worker: call PyEval_RestoreThread; call Py_Finalize  ->  ...; nopl 0(%rax,%rax)
        (0x31DCC, bytes.fromhex("e83f25feffe81a27feff"), bytes.fromhex("e83f25feff0f1f440000")),
    ],
}


class UnknownBinary(ValueError):
    """The library is not one this patch was made for (another pythonfmu build)."""


def _digest(data):
    return hashlib.sha256(data).hexdigest()


def _apply(data, edits, pick):
    out = bytearray(data)
    for offset, old, new in edits:
        src, dst = (old, new) if pick == "patch" else (new, old)
        if bytes(out[offset:offset + len(src)]) != src:
            raise UnknownBinary(f"bytes at {offset:#x} are not pythonfmu 0.7.0's")
        out[offset:offset + len(dst)] = dst
    return bytes(out)


def state(data):
    """'original' (a known library, unpatched), 'patched', or raises UnknownBinary."""
    sha = _digest(data)
    if sha in KNOWN:
        return "original"
    for edits in KNOWN.values():
        try:
            original = _apply(data, edits, "unpatch")
        except UnknownBinary:
            continue
        if _digest(original) in KNOWN:
            return "patched"
    raise UnknownBinary(f"unknown pythonfmu Linux library (sha256 {sha[:16]}...)")


def patch(data):
    """The library's bytes with both exit-time faults removed (idempotent)."""
    if state(data) == "patched":
        return bytes(data)
    return _apply(data, KNOWN[_digest(data)], "patch")
