"""The files of a result set (cosim/resultset.py holds how they stay one unit): what would refuse
a write before its first byte (a .mat field name, the file-size limit, the free space), the CSV
and .mat writers, the digest taken as a file is written, and the values' conversions for JSON
and MATLAB (docs/master.md, "Results")."""
from __future__ import annotations

import collections
import hashlib
import io
import itertools
import math
import os
import re
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from . import matfile


MAT_NAME_MAX = 63  # scipy.io.savemat's longest field name (long_field_names=True), MATLAB's limit


def write_problems(result, out_dir, names):
    """{format: why} for each file that would be refused, found before its first byte: a .mat
    field name beyond 63 characters, a file that cannot fit the file-size limit (`ulimit -f`),
    a set that cannot fit the free space (each size a lower bound, so nothing that would fit is
    refused)."""
    import resource  # why here: POSIX only, and only for this check
    out = {}
    if "mat" in names:
        why = mat_name_problem(result, out_dir / names["mat"])
        if why:
            out["mat"] = why
    cols = len(result.names) + 1
    least = {"csv": 2 * result.n * cols, "mat": 8 * result.n * (2 * cols - 1)}
    limit = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    for fmt, name in names.items():
        if fmt not in out and limit != resource.RLIM_INFINITY and least[fmt] > limit:
            out[fmt] = (f"{out_dir / name}: needs at least {least[fmt]} bytes, more than the "
                        f"file-size limit of {limit} bytes (ulimit -f)")
    try:
        vfs = os.statvfs(out_dir)
        free = vfs.f_bavail * vfs.f_frsize
    except OSError:
        free = None
    need = sum(least[f] for f in names)
    if free is not None and need > free:
        for fmt, name in names.items():
            out.setdefault(fmt, f"{out_dir / name}: the set needs at least {need >> 20} MiB, "
                           f"{free >> 20} MiB are free there")
    return out


def mat_name_problem(result, path):
    """Why the .mat of `result` would be refused for a field name, naming where that name comes
    from (run_into_set asks it of a run with no samples before the run); None if none would."""
    key = next((k for k in _field_names(_mat_dict(result)) if len(k) > MAT_NAME_MAX), None)
    if key is None:
        return None
    return (f"{path}: .mat field name {key!r} ({_origin(result, key)}) has {len(key)} "
            f"characters; MATLAB takes names of at most {MAT_NAME_MAX} letters, digits and "
            "underscores starting with a letter (the writer makes any other character '_' and "
            "puts 'x' before a leading non-letter): shorten it, or write --format csv")


def _origin(result, key):
    for name in result.names:
        fmu, _, var = name.partition(".")
        if var and _mat_name(fmu) == key:
            return f"FMU instance {fmu!r}"
        if var and _mat_name(var) == key:
            return f"variable {name!r}"
        if _mat_name(name) == key:
            return f"signal {name!r}"
    for fmu, entry in (result.metadata.get("fmus") or {}).items():
        if _mat_name(fmu) == key:
            return f"FMU instance {fmu!r}"
        for p in entry.get("parameters") or {}:
            if _mat_name(p) == key:
                return f"parameter {fmu}.{p}"
    return "a metadata key"


def _field_names(x):
    if isinstance(x, dict):
        for k, v in x.items():
            yield k
            yield from _field_names(v)


def _write_file(fmt, result, st, name):
    """One data file of the set, staged; returns its manifest entry (name, bytes, sha256)."""
    with st.open(name) as f:  # read_set checks every file's digest: hashed as it is written
        out = Digesting(f)
        (_write_csv if fmt == "csv" else _write_mat)(result, out)
    return {"name": name, **out.digest()}


class Digesting:
    """A write-only file that hashes what passes through it: the manifest's digest without
    reading the file back (for writers that never seek: the CSV's, cosim/matfile.py's). Takes
    bytes or any contiguous buffer (a recording's column as it is in memory). A large block is
    hashed in a thread while it is written (hashlib and the write both leave the GIL): a 200 s
    .mat's 368 MB cost the hash's time plus the write's, now about the longer of the two."""

    def __init__(self, f):
        self._f, self._h, self._n = f, hashlib.sha256(), 0
        self._hashing = None  # the thread hashing the last large block (blocks in order)

    def write(self, data):
        self._wait()
        n = memoryview(data).nbytes
        self._n += n
        if n >= THREADED_HASH and CORES > 1:
            self._hashing = threading.Thread(target=self._h.update, args=(data,))
            self._hashing.start()
        else:
            self._h.update(data)
        return self._f.write(data)

    def _wait(self):
        if self._hashing is not None:
            self._hashing.join()
            self._hashing = None

    def tell(self):
        return self._n

    def flush(self):
        return self._f.flush()

    def digest(self):
        self._wait()
        return {"bytes": self._n, "sha256": self._h.hexdigest()}


THREADED_HASH = 1 << 20  # bytes from which a block is hashed beside its write ...
# ... where there is a core for it: the cores this process may run on (a container's or taskset's
# limit), not the host's
CORES = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def file_digest(path):
    """{bytes, sha256} of a file as a manifest lists it (read in blocks)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return {"bytes": path.stat().st_size, "sha256": h.hexdigest()}


CSV_CHUNK = 20000  # rows formatted per task (pyarrow formats with the GIL released); measured best


def _write_csv(result, f):
    """The CSV by pyarrow's C writer. Formatting the doubles is nearly all its cost, so row
    chunks are formatted on two threads (at most the cores there are) a few chunks ahead of the
    writer, which hashes and writes them in order: the same bytes as one write_csv call."""
    import pyarrow as pa  # why here: pyarrow takes ~0.1 s to import; only CSV output needs it
    import pyarrow.csv as pa_csv  # (as above)
    columns = {"t": result.t, **result.signals}
    table = pa.table({k: pa.array(np.ascontiguousarray(v, dtype=float)) for k, v in
                      columns.items()})

    def chunk(start):
        buf = io.BytesIO()
        pa_csv.write_csv(table.slice(start, CSV_CHUNK), buf, pa_csv.WriteOptions(
            quoting_style="none", quoting_header="none", include_header=start == 0))
        return buf.getvalue()

    starts = iter(range(0, max(table.num_rows, 1), CSV_CHUNK))
    workers = min(2, CORES)
    with ThreadPoolExecutor(workers) as pool:
        ahead = collections.deque(pool.submit(chunk, s) for s in itertools.islice(starts, workers))
        while ahead:  # bounded look-ahead: memory stays a few chunks
            text = ahead.popleft().result()
            following = next(starts, None)
            if following is not None:
                ahead.append(pool.submit(chunk, following))
            f.write(text)


def _write_mat(result, f):
    # savemat's bytes in one pass, each array from the recording's memory (cosim/matfile.py);
    # uncompressed: the buffer as it is (compression cost more than the simulation)
    matfile.write(_mat_dict(result), f)


def _mat_dict(result):
    """What the .mat holds (the arrays are views, not copies; `data` as its columns)."""
    signals = {}
    for name, col in result.signals.items():
        parts = [_mat_name(p) for p in name.split(".", 1)]
        if len(parts) == 1:
            signals[parts[0]] = col
        else:
            signals.setdefault(parts[0], {})[parts[1]] = col
    meta = _mat_value(jsonable({k: v for k, v in result.metadata.items()
                                if k != "scenario_text"}))
    return {"t": result.t.reshape(-1, 1),
            "data": matfile.Columns([result.signals[k] for k in result.names], result.n),
            "names": np.array(result.names, dtype=object).reshape(-1, 1),
            "signals": signals, "metadata": meta,
            "scenario": result.metadata.get("scenario_text", ""),
            "complete": bool(result.complete)}


# --- value conversions ----------------------------------------------------------------------------

def _mat_name(name):
    s = re.sub(r"[^A-Za-z0-9_]", "_", name)
    return s if re.match(r"^[A-Za-z]", s) else "x" + s


def jsonable(x):
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return None if not math.isfinite(float(x)) else float(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, Path):
        return str(x)
    return x


def _mat_value(x):
    """MATLAB has no null and no dotted field names: '' for None, mangled keys."""
    if isinstance(x, dict):
        return {_mat_name(k): _mat_value(v) for k, v in x.items()} or {"empty": ""}
    if isinstance(x, list):
        if all(isinstance(v, str) for v in x):
            return np.array(x, dtype=object)
        return np.array([_mat_value(v) for v in x], dtype=object)
    if x is None:
        return ""
    return x
