"""Recordings for identification: the core's loader and validator, plus what only the fit needs.

Loading and the checks live in the model core (`fmus/pmp_model/recording.py`) because the DAQ
FMU ships them; this module adds a stricter minimum length, arrays given in place of a file, and
telling a 1 Hz identification sine from a swept sine. The excitation signals themselves are the
master's reference generators (`cosim.references.Sine`, `Chirp`); which ones the experiments use
is `pmp/experiments.py`'s (docs/identification.md).
"""
import csv
import math
import os

import numpy as np
from scipy.io import loadmat

from fmus.pmp_model.recording import (DEFAULT_COLUMNS, DT, Recording, load_recording as _load,
                                      read_csv, read_mat, validate, write_csv)

__all__ = ["DEFAULT_COLUMNS", "DT", "Recording", "load_recording", "read_csv", "read_mat",
           "validate", "write_csv", "as_recording", "first_period_samples", "dominant_frequency",
           "classify"]

MIN_SAMPLES = 1000  # 0.1 s: less cannot hold a period of the slowest excitation worth fitting


def load_recording(path, columns=None, dt=DT, dt_rtol=1e-3, min_samples=MIN_SAMPLES,
                   check_input=True):
    """Load a recording (CSV or .mat) for identification; see fmus.pmp_model.recording.

    Also the files `pmp run` writes: a .mat whose u and y are signals.<fmu>.u, signals.<fmu>.y,
    and a CSV with columns <fmu>.u, <fmu>.y. The FMU is the one that has both (columns=
    {"u": "plant.u", "y": "plant.y"} names them when several do).
    """
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    columns = dict(columns or {})
    if os.path.isfile(path) and ext == ".mat":
        check_mat_memory(path)
        try:
            mat = loadmat(path, simplify_cells=True)
        except Exception:  # noqa: BLE001 - the core's loader below says what is wrong with it
            mat = {}
        if "signals" in mat and "u" not in mat:
            return _run_mat(path, mat, columns, dt, dt_rtol, min_samples, check_input)
    elif os.path.isfile(path) and ext in (".csv", ".txt", ".tsv"):
        check_memory(path)
        columns = _run_columns(_csv_header(path), columns, path)
    return _load(path, columns=columns, dt=dt, dt_rtol=dt_rtol, min_samples=min_samples,
                 check_input=check_input)


# bytes of memory per row a CSV recording costs identification: read row by row into Python
# floats (~165 B a row measured for t,u,y), then the fit's arrays; the trial measured
# 5.5 GB for 10 M rows (17x the file), ~550 B a row
ROW_BYTES = 550


def check_memory(path):
    """Refuse a CSV recording whose rows would not fit the memory limit (cosim/memory.py), its
    rows estimated from the file's size and its first 64 KiB: one line before it is read."""
    from cosim import memory  # why here: the memory limit only matters for files this large
    size = os.path.getsize(path)
    with open(path, "rb") as fh:
        head = fh.read(1 << 16)
    rows = int(size / max(len(head) / max(head.count(b"\n"), 1), 1.0))
    memory.check(rows * ROW_BYTES, f"a recording of about {rows} rows ({size / 2**20:.3g} MiB)",
                 path, advice="identify from a shorter part of it")


# a .mat recording: loadmat and the checks hold about 3x its stored arrays at their peak
# (measured: 73 B a row for t, u, y stored in 24 B), then the fit's arrays, as a CSV's: its
# 550 B a row less the ~165 B of reading a CSV row by row into Python floats
MAT_LOAD_FACTOR = 3
FIT_ROW_BYTES = ROW_BYTES - 165
_ITEMSIZE = {"double": 8, "single": 4, "int64": 8, "uint64": 8, "int32": 4, "uint32": 4,
             "int16": 2, "uint16": 2, "int8": 1, "uint8": 1, "logical": 1}


def check_mat_memory(path):
    """Refuse a .mat recording whose arrays would not fit the memory limit, from its header
    (scipy.io.whosmat: each variable's shape and class, nothing loaded): the stored bytes (at
    least the file's size: a struct's fields, as `pmp run` writes signals.<fmu>.<var>, are not
    listed) and the rows (the longest numeric variable). One line before it is read."""
    from cosim import memory  # why here: the memory limit only matters for files this large
    from scipy.io import whosmat  # why here: as loadmat, only .mat users pay for it
    try:
        listed = whosmat(path)
    except Exception:  # noqa: BLE001 - not a readable .mat: the loader says what is wrong
        return
    rows, stored = 0, 0
    for _, shape, cls in listed:
        if cls in _ITEMSIZE:
            stored += math.prod(shape) * _ITEMSIZE[cls]
            rows = max(rows, max(shape, default=0))
    size = os.path.getsize(path)
    need = MAT_LOAD_FACTOR * max(stored, size) + rows * FIT_ROW_BYTES
    memory.check(need, f"a recording of {rows} rows ({size / 2**20:.3g} MiB)", path,
                 advice="identify from a shorter part of it")


def _csv_header(path):
    with open(path, newline="", encoding="utf-8-sig") as fh:
        line = fh.readline()
    try:
        dialect = csv.Sniffer().sniff(line, delimiters=",;\t")
    except csv.Error:
        dialect = csv.excel
    return [h.strip() for h in next(csv.reader([line], dialect), [])]


def _run_columns(names, columns, path):
    """The u and y columns: as given, plain u and y, or the one FMU's <fmu>.u and <fmu>.y."""
    if {"u", "y"} <= set(columns) or {"u", "y"} <= {n.lower() for n in names}:
        return columns
    fmus = sorted({n[:-2] for n in names if n.endswith(".u")} &
                  {n[:-2] for n in names if n.endswith(".y")})
    if len(fmus) != 1:
        if not fmus:
            return columns  # the core's loader names the missing column
        raise ValueError(f"{path}: several FMUs have u and y ({', '.join(fmus)}); choose one with "
                         f"--column u={fmus[0]}.u --column y={fmus[0]}.y")
    return {"u": f"{fmus[0]}.u", "y": f"{fmus[0]}.y", **columns}


def _run_mat(path, mat, columns, dt, dt_rtol, min_samples, check_input):
    """A .mat of `pmp run` (cosim/resultset.py): t, and signals.<fmu>.<var>."""
    flat = {}
    for fmu, table in mat["signals"].items():
        if isinstance(table, dict):
            flat.update({f"{fmu}.{var}": v for var, v in table.items()})
        else:
            flat[fmu] = table
    names = _run_columns(list(flat), columns, path)
    names = {"t": names.get("t", "t"), "u": names.get("u", "u"), "y": names.get("y", "y")}
    data = {}
    for sig, name in names.items():
        x = mat.get(name) if sig == "t" else flat.get(name)
        if x is None:
            raise ValueError(f"{path}: no signal {name!r} for {sig} (signals: "
                             f"{', '.join(sorted(flat)) or 'none'})")
        data[sig] = np.atleast_1d(np.asarray(x, dtype=float).ravel())
    validate(data, names, path, None, dt, dt_rtol, min_samples, check_input)
    return Recording(data["t"], data["u"], data["y"], source=path, dt=dt)


def as_recording(data, name):
    """A Recording from a Recording, a file path, or (u, y) / (t, u, y) arrays (t = k*DT if absent),
    arrays checked as a file is (fmus.pmp_model.recording.validate)."""
    if isinstance(data, Recording):
        return data
    if isinstance(data, (str, os.PathLike)):
        return load_recording(data)
    try:
        arrays = [np.asarray(a, float) for a in data]
    except TypeError:
        raise ValueError(f"{name}: expected a Recording, a file path or (u, y) arrays") from None
    if len(arrays) == 2:
        u, y = arrays
        t = np.arange(len(u)) * DT
    elif len(arrays) == 3:
        t, u, y = arrays
    else:
        raise ValueError(f"{name}: expected (u, y) or (t, u, y), got {len(arrays)} arrays")
    if u.shape != y.shape or u.ndim != 1 or t.shape != u.shape:
        raise ValueError(f"{name}: t, u and y must be 1-D of equal length ({t.shape}, "
                         f"{u.shape}, {y.shape})")
    # the checks a file gets (NaN, length, 10 kHz, constant input): a NaN would otherwise score
    # every parameter set +inf and fail as "no bounded parameter set found"
    validate({"t": t, "u": u, "y": y}, DEFAULT_COLUMNS, name, dt=DT, min_samples=MIN_SAMPLES)
    return Recording(t, u, y, source=name)


# ---- inspection ----------------------------------------------------------------------------
def _crossings(u):
    """Sample indices where u crosses its mid-range (either direction)."""
    s = np.signbit(u - 0.5 * (u.max() + u.min()))
    return np.flatnonzero(s[1:] != s[:-1]) + 1


def first_period_samples(u):
    """Samples in the first period of a periodic or swept input (the metrics skip them).

    One period is the distance between the first and the third mid-range crossing (for the
    identification sine 0.25 s to 1.25 s: 1 s). 0 if the input crosses fewer than three times.
    """
    c = _crossings(np.asarray(u, float))
    if len(c) < 3:
        return 0
    return int(min(c[2] - c[0], len(u) - 1))


def dominant_frequency(u, dt=DT):
    """Frequency [Hz] of the largest non-DC FFT bin (interpolated), for labelling validations."""
    u = np.asarray(u, float) - np.mean(u)
    n = len(u)
    spec = np.abs(np.fft.rfft(u * np.hanning(n)))
    k = int(np.argmax(spec[1:])) + 1
    if 1 <= k < len(spec) - 1:  # parabolic interpolation of the peak
        a, b, c = np.log(spec[k - 1:k + 2] + 1e-300)
        k = k + 0.5 * (a - c) / (a - 2 * b + c) if (a - 2 * b + c) != 0 else k
    return float(k / (n * dt))


def classify(rec):
    """'sine' for a constant-frequency recording, 'sweep' for one whose frequency rises, 'wide'
    for a sweep that ends above WIDE_HZ (the wide chirp of a stage of your own, pmp/experiments.py
    IDENT_WIDE, against the 1..100 Hz sweep).

    Compares the mid-range crossing rate of the first and last thirds of the input.
    """
    c = _crossings(rec.u)
    n = len(rec.u)
    first = np.count_nonzero(c < n / 3)
    last = np.count_nonzero(c >= 2 * n / 3)
    if len(c) >= 4 and last > 2 * max(first, 1):
        return "wide" if last / (2.0 * (n / 3) * rec.dt) > WIDE_HZ else "sweep"
    return "sine"


WIDE_HZ = 500.0  # Hz: the last third of a sweep above it is the wide chirp's
