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
"""
from __future__ import annotations

import csv
import hashlib
import io
import json
import math
from pathlib import Path

import numpy as np

from fmus.pmp_model.files import StagedFiles, WriteError, atomic_open

QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)
FIXED = ("index", "controller", "engine", "passed", "shortfalls", "error", "wall_s")


def columns(rows, metric_cols):
    """index, the swept values, controller, engine, the metrics, passed, shortfalls, error, wall_s."""
    values = []
    for r in rows:
        for k in r:
            if k not in FIXED and k not in metric_cols and k not in values:
                values.append(k)
    return ["index", *values, "controller", "engine", *metric_cols, "passed", "shortfalls",
            "error", "wall_s"]


def summary(rows, metric_cols):
    """[{metric, controller, runs, failed, passed, mean, sd, min, q05, ..., max}] over the runs
    without an error (a failed run has no metrics); controller "all" pools them."""
    out = []
    labels = sorted({r["controller"] for r in rows})
    groups = [("all", rows)] + ([(c, [r for r in rows if r["controller"] == c]) for c in labels]
                                if len(labels) > 1 else [])
    for metric in metric_cols:
        for label, group in groups:
            x = np.array([r[metric] for r in group if not r["error"]], dtype=float)
            x = x[np.isfinite(x)]
            entry = {"metric": metric, "controller": label, "runs": len(group),
                     "failed": sum(1 for r in group if r["error"]),
                     "passed": sum(1 for r in group if r["passed"])}
            stats = {"mean": x.mean(), "sd": x.std(ddof=1) if len(x) > 1 else math.nan,
                     "min": x.min()} if len(x) else {"mean": math.nan, "sd": math.nan,
                                                     "min": math.nan}
            for q in QUANTILES:
                stats[f"q{round(100 * q):02d}"] = float(np.quantile(x, q)) if len(x) else math.nan
            stats["max"] = x.max() if len(x) else math.nan
            entry.update({k: float(v) for k, v in stats.items()})
            out.append(entry)
    return out


def csv_text(rows, cols):
    """CSV text of rows (dicts) in the columns `cols` (others left out); floats as repr, so that
    every figure reads back to the bit (runs.csv, summary.csv, the Monte Carlo study's table)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    blank = [""] * len(cols)
    # csv.DictWriter's rows (a missing column empty), without its per-row dict and list: a
    # 100,000-run table 0.94 -> 0.77 s, the same text; float(): a numpy float is a float too,
    # and its repr is np.float64(...) (numpy 2)
    w.writerows([repr(float(v)) if isinstance(v, float) else v for v in map(r.get, cols, blank)]
                for r in rows)
    return buf.getvalue()


def _parquet(f, rows, cols, meta):
    import pyarrow as pa  # why: pyarrow loads only when a sweep writes its table
    import pyarrow.parquet as pq  # why: the same
    data = {}
    for c in cols:
        vals = [r.get(c) for r in rows]
        if all(isinstance(v, bool) for v in vals if v is not None) and any(
                isinstance(v, bool) for v in vals):
            data[c] = pa.array(vals, pa.bool_())
        elif all(isinstance(v, int) and not isinstance(v, bool) for v in vals if v is not None) \
                and any(v is not None for v in vals):
            data[c] = pa.array(vals, pa.int64())
        elif all(isinstance(v, (int, float)) and not isinstance(v, bool)
                 for v in vals if v is not None):
            data[c] = pa.array([math.nan if v is None else float(v) for v in vals], pa.float64())
        else:
            data[c] = pa.array(["" if v is None else str(v) for v in vals], pa.string())
    table = pa.table(data) if cols else pa.table({})
    table = table.replace_schema_metadata({"pmp.sweep": json.dumps(meta)})
    pq.write_table(table, f)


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
    cols = columns(rows, metric_cols)
    names = {k: v.format(tag) for k, v in NAMES.items()}
    summ = summary(rows, metric_cols)
    earlier = _listed(out / names["summary_json"])
    with StagedFiles(out) as st:
        try:
            with st.open(names["csv"], "w", encoding="utf-8", newline="") as fh:
                fh.write(csv_text(rows, cols))
            with st.open(names["parquet"]) as fh:
                _parquet(fh, rows, cols, meta)
            with st.open(names["summary_csv"], "w", encoding="utf-8", newline="") as fh:
                fh.write(csv_text(summ, list(summ[0]) if summ else ["metric"]))
            names.update(extra(st, tag) if extra else {})
            files = {k: _digest(st.path(n), n) for k, n in names.items() if k != "summary_json"}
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


def _listed(summary_json):
    """The files an earlier sweep's summary.json names (none if it is missing or unreadable)."""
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


def _digest(path, name=None):
    data = Path(path).read_bytes()
    return {"name": name or Path(path).name, "bytes": len(data),
            "sha256": hashlib.sha256(data).hexdigest()}
