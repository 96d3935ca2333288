"""Recordings of the platform: loading and validating CSV and MATLAB .mat files (numpy/scipy only).

A recording is time t [s], drive voltage u [V] and measured displacement y [um], sampled at the
platform's 10 kHz. Identification and the DAQ FMU (PmpDaq) both load their data here, so both
accept the same files and reject bad ones with the same message:

- CSV: a header row, then one sample per row; default columns t, u, y, found by exact name, then
  case-insensitively, then with a unit suffix ignored ("t [s]", "y (um)"); other names by
  `columns={"t": "time", ...}`.
- .mat (scipy.io.loadmat, MATLAB v4 to v7.2): variables t, u, y (or as mapped), vectors of equal
  length.

Each check raises ValueError naming the file, the problem and the column and row: missing
column, value not a number, NaN or infinite value, time not increasing, sample interval not
dt (10 kHz) within a relative tolerance, too few samples, constant input.
"""
import csv
import math
import os
import re

import numpy as np

from .linear import DT  # s: the platform's 10 kHz sample interval

DEFAULT_COLUMNS = {"t": "t", "u": "u", "y": "y"}
UNITS = {"t": "s", "u": "V", "y": "um"}


class Recording:
    """One validated recording: arrays t, u, y (equal length) and where they came from."""

    def __init__(self, t, u, y, source="<memory>", dt=DT):
        self.t = np.asarray(t, dtype=float)
        self.u = np.asarray(u, dtype=float)
        self.y = None if y is None else np.asarray(y, dtype=float)
        self.source = str(source)
        self.dt = float(dt)

    def __len__(self):
        return len(self.t)

    @property
    def duration(self):
        return len(self.t) * self.dt

    def __repr__(self):
        return (f"Recording({self.source!r}, {len(self)} samples, {self.duration:g} s, "
                f"u {self.u.min():g}..{self.u.max():g} V)")


def _unit_stripped(name):
    """'t [s]' -> 't', 'y (um)' -> 'y': a header cell's name without a trailing unit."""
    return re.sub(r"\s*[\[(].*[\])]\s*$", "", name).strip()


def _find_column(header, wanted):
    for match in (lambda h: h == wanted,
                  lambda h: h.lower() == wanted.lower(),
                  lambda h: _unit_stripped(h).lower() == wanted.lower()):
        hits = [i for i, h in enumerate(header) if match(h.strip())]
        if hits:
            return hits[0]
    return None


def _columns(columns, require):
    mapping = dict(DEFAULT_COLUMNS)
    if columns:
        unknown = set(columns) - set(DEFAULT_COLUMNS)
        if unknown:
            raise ValueError(f"column mapping: unknown signal(s) {sorted(unknown)}; "
                             f"accepted are {sorted(DEFAULT_COLUMNS)}")
        mapping.update({k: v for k, v in columns.items() if v})
    return {k: mapping[k] for k in require}


def read_csv(path, columns=None, require=("t", "u", "y")):
    """Raw columns of a CSV file as float arrays (no checks beyond parsing), and the file line
    number of every sample (the header is line 1) for the messages of `validate`."""
    names = _columns(columns, require)
    with open(path, newline="", encoding="utf-8-sig") as fh:
        sample = fh.read(4096)
        fh.seek(0)
        try:
            dialect = csv.Sniffer().sniff(sample, delimiters=",;\t")
        except csv.Error:
            dialect = csv.excel
        reader = csv.reader(fh, dialect)
        try:
            header = next(reader)
        except StopIteration:
            raise ValueError(f"{path}: empty file (expected a header row with columns "
                             f"{', '.join(names.values())})") from None
        index = {}
        for sig, name in names.items():
            i = _find_column(header, name)
            if i is None:
                raise ValueError(f"{path}: missing column {name!r} for {sig} [{UNITS[sig]}] "
                                 f"(header has {', '.join(repr(h) for h in header)})")
            index[sig] = i
        data = {sig: [] for sig in names}
        lines = []
        for line, row in enumerate(reader, start=2):
            if not row or all(not c.strip() for c in row):
                continue  # blank line (often the last one)
            for sig, i in index.items():
                cell = row[i].strip() if i < len(row) else ""
                try:
                    data[sig].append(float(cell))
                except ValueError:
                    raise ValueError(f"{path}: row {line}, column {names[sig]!r}: {cell!r} is not "
                                     "a number") from None
            lines.append(line)
    return {sig: np.asarray(v, dtype=float) for sig, v in data.items()}, names, np.asarray(lines)


def read_mat(path, columns=None, require=("t", "u", "y")):
    """Raw variables of a MATLAB .mat file as 1-D float arrays (rows: None, reported as index)."""
    from scipy.io import loadmat  # only .mat users pay for the import
    names = _columns(columns, require)
    try:
        mat = loadmat(path, squeeze_me=True)
    except NotImplementedError:
        raise ValueError(f"{path}: MATLAB v7.3 (HDF5) files are not supported; save with "
                         "save(..., '-v7') or export CSV") from None
    except Exception as exc:
        raise ValueError(f"{path}: not a readable .mat file ({exc})") from None
    found = sorted(k for k in mat if not k.startswith("__"))
    data = {}
    for sig, name in names.items():
        if name not in mat:
            raise ValueError(f"{path}: missing variable {name!r} for {sig} [{UNITS[sig]}] "
                             f"(file has {', '.join(found) or 'no variables'})")
        try:
            x = np.asarray(mat[name], dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"{path}: variable {name!r} is not numeric") from None
        if x.ndim > 1 and sum(s > 1 for s in x.shape) > 1:
            raise ValueError(f"{path}: variable {name!r} has shape {x.shape}: expected a vector")
        data[sig] = np.atleast_1d(x.ravel())
    lengths = {names[s]: len(v) for s, v in data.items()}
    if len(set(lengths.values())) > 1:
        raise ValueError(f"{path}: variables differ in length ({lengths})")
    return data, names, None


def validate(data, names, path, rows=None, dt=DT, dt_rtol=1e-3, min_samples=2, check_input=True):
    """Check raw columns; raises ValueError naming file, problem, column and row.

    rows: file line of every sample (CSV); without it the message gives the 0-based index.
    """
    t = data["t"]

    def at(k):
        return f"row {int(rows[k])}" if rows is not None else f"index {k}"

    for sig, x in data.items():
        bad = np.flatnonzero(~np.isfinite(x))
        if bad.size:
            k = int(bad[0])
            what = "NaN" if math.isnan(x[k]) else "infinite"
            raise ValueError(f"{path}: {at(k)}, column {names[sig]!r}: value is {what} "
                             f"({bad.size} non-finite value(s) in that column)")
    n = len(t)
    if n < min_samples:
        raise ValueError(f"{path}: too short: {n} sample(s), need at least {min_samples} "
                         f"({min_samples * dt:g} s at {1 / dt:g} Hz)")
    step = np.diff(t)
    bad = np.flatnonzero(~(step > 0.0))
    if bad.size:
        k = int(bad[0]) + 1
        raise ValueError(f"{path}: {at(k)}, column {names['t']!r}: time not increasing "
                         f"({t[k - 1]!r} then {t[k]!r})")
    bad = np.flatnonzero(np.abs(step - dt) > dt_rtol * dt)
    if bad.size:
        k = int(bad[0]) + 1
        raise ValueError(
            f"{path}: {at(k)}, column {names['t']!r}: sample interval {step[k - 1]:.6g} s, "
            f"expected {dt:g} s ({1 / dt:g} Hz) within {100 * dt_rtol:g} % "
            f"(median interval {np.median(step):.6g} s)")
    if check_input and "u" in data:
        u = data["u"]
        if np.ptp(u) <= 1e-9 * max(1.0, float(np.max(np.abs(u)))):
            raise ValueError(f"{path}: column {names['u']!r}: input is constant ({u[0]:g} V): the "
                             "recording does not excite the platform")


def load_recording(path, columns=None, dt=DT, dt_rtol=1e-3, min_samples=2, check_input=True,
                   require=("t", "u", "y")):
    """Load and validate a CSV (.csv, .txt) or MATLAB (.mat) recording; returns a Recording.

    columns: mapping of signal to column/variable name, e.g. {"u": "voltage", "y": "disp"}.
    dt, dt_rtol: the expected sample interval and its relative tolerance (uniform 10 kHz).
    min_samples: fewer samples are "too short". check_input: reject a constant input u.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ValueError(f"{path}: no such file")
    ext = os.path.splitext(path)[1].lower()
    if ext == ".mat":
        data, names, rows = read_mat(path, columns, require)
    elif ext in (".csv", ".txt", ".tsv"):
        data, names, rows = read_csv(path, columns, require)
    else:
        raise ValueError(f"{path}: unknown file type {ext!r}; accepted are .csv (header row) "
                         "and .mat")
    validate(data, names, path, rows, dt, dt_rtol, min_samples, check_input)
    return Recording(data["t"], data.get("u"), data.get("y"), source=path, dt=dt)


def write_csv(path, t, u, y, precision=17):
    """Write a recording as CSV with the default header t,u,y (the format load_recording reads)."""
    arr = np.column_stack([t, u, y])
    np.savetxt(path, arr, delimiter=",", header="t,u,y", comments="", fmt=f"%.{precision}g")
