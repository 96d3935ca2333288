"""A sweep's run table and its summary, as files.

    runs.csv, runs.parquet      one row per run (pyarrow; the sweep's metadata in the schema)
    summary.csv, summary.json   per metric and controller: count, failures, pass rate, mean, sd,
                                min, the 5/25/50/75/95 % quantiles, max
An interrupted sweep writes runs.incomplete.* and summary.incomplete.* (complete = false).

The files, and the figures the caller adds (`extra`), are one unit, as cosim's result sets
(cosim/resultset.py): each is staged under a temp name (files.StagedFiles) and only when all are
complete are they renamed into place, summary.json last, naming each of them with its size and
sha256. A write that fails (a full disk, `ulimit -f`) leaves the earlier sweep's files as they
were (WriteError names the file; the rows go to runs.unsaved.csv if they can). Files of the
earlier sweep that the new one does not have (a heat map of another grid) are removed.

The rows are turned into columns once (`Column`: the values in row order, their types, a float64
array for a column of numbers), and the CSV text, the parquet table and the summary are made
column by column from those: a 100,000-run table in a fraction of the time of a row-by-row
writer, the same bytes (tests/engine/test_table.py holds the row-by-row writer as the reference).
"""
from __future__ import annotations

import csv
import io
import itertools
import json
import math
from operator import itemgetter
from pathlib import Path

import numpy as np

from cosim.setfiles import Digesting, file_digest
from fmus.pmp_model.files import StagedFiles, WriteError, atomic_open

QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)
FIXED = ("index", "controller", "engine", "passed", "shortfalls", "error", "wall_s")
FLOATS = {float, np.float64}  # types whose values np.array(..., float64) takes as float(v) does
NONE = type(None)


def columns(rows, metric_cols):
    """index, the swept values, controller, engine, the metrics, passed, shortfalls, error, wall_s."""
    return _order(dict.fromkeys(itertools.chain.from_iterable(rows)), metric_cols)


def _order(keys, metric_cols):
    """The columns of rows with these keys (in order of first appearance)."""
    values = [k for k in keys if k not in FIXED and k not in metric_cols]
    return ["index", *values, "controller", "engine", *metric_cols, "passed", "shortfalls",
            "error", "wall_s"]


class Column:
    """One column of the rows: `values` in row order (None where a row lacks it), the set of
    their `types`, `kind` (what runs.parquet stores: bool, int, float, str) and, for a float
    column, `floats` (float64, each float(v), None as NaN)."""

    def __init__(self, values):
        self.values = values
        self.types = set(map(type, values))
        self.kind = _kind(self.types)
        self.floats = _floats(values, self.types) if self.kind == "float" else None

    def select(self, mask):
        """float64 array of the values where mask is true: np.array(those values, dtype=float)."""
        if self.types <= FLOATS:  # floats is that array for all rows
            return self.floats[mask]
        return np.array([v for v, keep in zip(self.values, mask) if keep], dtype=float)

    @classmethod
    def of(cls, rows, name):
        return cls(values(rows, name))


def values(rows, name):
    """`name`'s value in each row, None where a row lacks it."""
    try:  # every row has it: one C-level pass
        return list(map(itemgetter(name), rows))
    except KeyError:
        return [r.get(name) for r in rows]


def _kind(types):
    """bool (bools and None, one bool at least), int (ints and None, one int at least), float
    (ints and floats, None as NaN), else str: what the column is stored as in runs.parquet."""
    some = types - {NONE}
    if some and some <= {bool}:
        return "bool"
    if all(issubclass(t, (int, float)) and t is not bool for t in some):
        return "int" if some and all(issubclass(t, int) for t in some) else "float"
    return "str"


def _floats(values, types):
    if types <= FLOATS:
        return np.array(values, dtype=np.float64)
    return np.fromiter((math.nan if v is None else float(v) for v in values), np.float64,
                       len(values))


def frame(rows, metric_cols):
    """(columns(rows, metric_cols), {name: Column}): when every row has the first row's keys (as
    many, each found in every row) those are the keys, without a walk over every row's."""
    first = list(rows[0]) if rows else []
    typed = {}
    if rows and set(map(len, rows)) == {len(first)}:
        try:
            typed = {k: Column(list(map(itemgetter(k), rows))) for k in first}
        except KeyError:  # a row has other keys: walk them all
            typed = {}
    keys = first if len(typed) == len(first) else dict.fromkeys(
        itertools.chain.from_iterable(rows))
    cols = _order(keys, metric_cols)
    for c in cols:
        if c not in typed:
            typed[c] = Column.of(rows, c)
    return cols, typed


def _specials():
    """The characters that make this Python's csv.writer (excel dialect) quote a field: ',', '"'
    and the line end, and '\\r' too from CPython 3.11.9 and 3.12.3 on (gh-67044): asked of it."""
    found = ""
    for c in map(chr, range(128)):
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerow([f"a{c}b", ""])
        found += c if buf.getvalue() != f"a{c}b,\n" else ""
    return found


SPECIALS = _specials()


def csv_text(rows, cols):
    """CSV text of rows (dicts) in the columns `cols` (others left out, a missing one empty);
    floats as repr, so that every figure reads back to the bit (runs.csv, summary.csv, the Monte
    Carlo study's table). The text csv.writer gives, made column by column."""
    return "".join(_csv(cols, [Column.of(rows, c) for c in cols], len(rows)))


def _csv(cols, typed, n, chunk=50_000):
    """The CSV text of n rows in these columns (Column, in the order of `cols`), in pieces of
    `chunk` rows (a million rows' fields are never all held at once)."""
    if len(cols) < 2:  # csv.writer writes a lone empty field as "" (no column: empty lines)
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(cols)
        w.writerows([[_field(v)] for v in typed[0].values] if typed else [[]] * n)
        yield buf.getvalue()
        return
    yield ",".join(_quoted([_field(c) for c in cols])) + "\n"
    for lo in range(0, n, chunk):
        hi = min(n, lo + chunk)
        yield "\n".join(map(",".join, zip(*(_fields(c, lo, hi) for c in typed)))) + "\n"


def _fields(col, lo, hi):
    """A column's CSV fields (rows lo to hi) as csv.writer writes its values: a float as
    repr(float(v)) (a numpy float is a float too, and its repr is np.float64(...)), None empty,
    a str as it is, anything else str(v); quoted where it must be."""
    if col.types <= FLOATS:  # repr: digits, '.', 'e', a sign, nan, inf: never quoted
        return _reprs(col.floats[lo:hi])
    values = col.values[lo:hi]
    if col.types <= {int} or col.types <= {bool}:
        return list(map(str, values))
    return _quoted(values if col.types <= {str} else list(map(_field, values)))


def _reprs(x):
    """repr of each float of x; each distinct one (by its bits: -0.0 is not 0.0) once, when they
    repeat (a batch's runs share their wall_s: 100,000 reprs 0.11 -> 0.01 s)."""
    bits, inverse = np.unique(x.view(np.int64), return_inverse=True)
    if len(bits) > len(x) // 2:
        return list(map(repr, x.tolist()))
    return np.array(list(map(repr, bits.view(np.float64).tolist())), dtype=object)[inverse].tolist()


def _field(v):
    if isinstance(v, float):
        return repr(float(v))
    if isinstance(v, str):
        return str.__str__(v)  # csv.writer writes a str's own text, not its __str__
    return "" if v is None else str(v)


def _quoted(fields):
    if not any(c in "".join(fields) for c in SPECIALS):
        return fields
    return [f'"{f.replace(chr(34), chr(34) * 2)}"' if any(c in f for c in SPECIALS) else f
            for f in fields]


def summary(rows, metric_cols):
    """[{metric, controller, runs, failed, passed, mean, sd, min, q05, ..., max}] over the runs
    without an error (a failed run has no metrics); controller "all" pools them."""
    names = ("controller", "error", "passed", *metric_cols)
    return _summary({c: Column.of(rows, c) for c in names}, len(rows), metric_cols)


def _summary(typed, n, metric_cols):
    """summary() of n rows given as columns."""
    failed = np.fromiter(map(bool, typed["error"].values), bool, n)
    passed = np.fromiter(map(bool, typed["passed"].values), bool, n)
    controller = np.fromiter(typed["controller"].values, object, n)
    labels = sorted(set(typed["controller"].values))
    groups = [("all", np.ones(n, bool))] + ([(c, controller == c) for c in labels]
                                            if len(labels) > 1 else [])
    out = []
    for metric in metric_cols:
        col = typed[metric]
        for label, group in groups:
            ok = group & ~failed
            x = col.select(ok)
            x = x[np.isfinite(x)]
            entry = {"metric": metric, "controller": label, "runs": int(group.sum()),
                     "failed": int((group & failed).sum()),
                     "passed": int((group & passed).sum())}
            entry.update(_stats(x))
            out.append(entry)
    return out


def _stats(x):
    """mean, sd, min, the quantiles, max of x (finite), NaN where there is none."""
    if not len(x):
        return dict.fromkeys(("mean", "sd", "min", *(f"q{round(100 * q):02d}" for q in QUANTILES),
                              "max"), math.nan)
    stats = {"mean": x.mean(), "sd": x.std(ddof=1) if len(x) > 1 else math.nan, "min": x.min()}
    for q in QUANTILES:
        stats[f"q{round(100 * q):02d}"] = np.quantile(x, q)
    stats["max"] = x.max()
    return {k: float(v) for k, v in stats.items()}


def _parquet(f, typed, cols, meta):
    """runs.parquet of these columns (Column), the sweep's metadata in its schema."""
    import pyarrow as pa  # why: pyarrow loads only when a sweep writes its table
    import pyarrow.parquet as pq  # why: the same
    data = {}
    for c in cols:
        col = typed[c]
        if col.kind == "bool":
            data[c] = pa.array(col.values, pa.bool_())
        elif col.kind == "int":
            data[c] = pa.array(col.values, pa.int64())
        elif col.kind == "float":
            data[c] = pa.array(col.floats, pa.float64())
        else:
            data[c] = pa.array(col.values if col.types <= {str} else
                               ["" if v is None else str(v) for v in col.values], pa.string())
    table = pa.table(data) if cols else pa.table({})
    table = table.replace_schema_metadata({"pmp.sweep": json.dumps(meta)})
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    f.write(sink.getvalue())


def _write_text(f, pieces):
    for piece in pieces:
        f.write(piece.encode())


def _put(staged, name, write):
    """Stage the file `name`, written by write(handle); returns its digest (summary.json's)."""
    with staged.open(name) as fh:
        hashed = Digesting(fh)
        write(hashed)
    return {"name": name, **hashed.digest()}


NAMES = {"csv": "runs{}.csv", "parquet": "runs{}.parquet", "summary_csv": "summary{}.csv",
         "summary_json": "summary{}.json"}
FIGURES = ("hist_*.png", "heatmap_*.png")  # what a sweep's figures are called (pmp/sweep.py)


def write(out_dir, rows, metric_cols, meta, extra=None):
    """Write the table, the summary and `extra` into out_dir as one unit; returns {name: path}.
    `extra(staged, tag)` writes more files (figures) through staged.open(name) and returns
    {key: name}; summary.json lists them with their digests too."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tag = "" if meta.get("complete", True) else ".incomplete"
    cols, typed = frame(rows, metric_cols)
    names = {k: v.format(tag) for k, v in NAMES.items()}
    summ = _summary(typed, len(rows), metric_cols)
    earlier = listed(out / names["summary_json"])
    with StagedFiles(out) as st:
        try:
            summ_cols = list(summ[0]) if summ else ["metric"]
            files = {"csv": _put(st, names["csv"], lambda f: _write_text(
                         f, _csv(cols, [typed[c] for c in cols], len(rows)))),
                     "parquet": _put(st, names["parquet"],
                                     lambda f: _parquet(f, typed, cols, meta)),
                     "summary_csv": _put(st, names["summary_csv"], lambda f: f.write(
                         csv_text(summ, summ_cols).encode()))}
            names.update(extra(st, tag) if extra else {})
            files.update({k: digest(st.path(n), n) for k, n in names.items() if k not in files
                          and k != "summary_json"})
            doc = {**meta, "files": files,
                   "summary": [{k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                                for k, v in s.items()} for s in summ]}
            with st.open(names["summary_json"], "w", encoding="utf-8") as fh:
                fh.write(json.dumps(doc, indent=1) + "\n")
        except (OSError, ValueError) as e:
            raise WriteError(_failed(out, e, rows, cols, earlier, names["summary_json"])) from None
        st.commit([n for k, n in names.items() if k != "summary_json"] + [names["summary_json"]])
    paths = {k: out / n for k, n in names.items()}
    _remove_stale(out, tag, earlier, set(names.values()))
    return paths


def remove_temps(out):
    """Temp files that a killed sweep's writer left (StagedFiles' `.<name>.<random>.tmp`); the
    caller holds the folder's lock."""
    for p in Path(out).glob(".*.tmp"):
        if p.name.startswith((".runs", ".summary", ".hist_", ".heatmap_")):
            p.unlink(missing_ok=True)


def listed(summary_json):
    """The files an earlier manifest names (a sweep's summary.json, pmp compare's comparison.json;
    none if it is missing or unreadable)."""
    try:
        doc = json.loads(summary_json.read_text(encoding="utf-8"))
        return {e["name"] for e in doc["files"].values() if "/" not in e["name"]}
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return set()


def _remove_stale(out, tag, earlier, now):
    """Files of the earlier sweep (and figures of that kind) that the new one does not have; a
    finished sweep also supersedes an interrupted one (its .incomplete files)."""
    stale = set(earlier)
    for pattern in FIGURES:
        stale |= {p.name for p in out.glob(pattern) if (".incomplete." in p.name) == bool(tag)}
    if not tag:
        stale |= {v.format(".incomplete") for v in NAMES.values()}
        stale |= {p.name for pattern in FIGURES for p in out.glob(pattern)
                  if ".incomplete." in p.name}
    for name in stale - now:
        (out / name).unlink(missing_ok=True)


def _failed(out, e, rows, cols, earlier, summary_name):
    """The error's text after a failed write: the file, what was kept, where the rows went."""
    if isinstance(e, OSError):
        what = f"{e.filename or out}: {e.strerror or (e.args[0] if e.args else e)}"
    else:
        what = f"{out}: {e}"
    text = f"{what} (writing the sweep's table); "
    if earlier:
        text += f"the earlier sweep's {out / summary_name} is kept as it was; "
    unsaved = out / "runs.unsaved.csv"
    try:
        with atomic_open(unsaved, "w", encoding="utf-8", newline="") as fh:
            fh.write(csv_text(rows, cols))
    except OSError as e2:
        return text + f"the {len(rows)} rows could not be kept either ({e2.strerror or e2})"
    return text + f"the {len(rows)} rows are in {unsaved}"


def digest(path, name=None):
    """{name, bytes, sha256} of a file as a manifest lists it (summary.json, pmp compare's)."""
    return {"name": name or Path(path).name, **file_digest(path)}
