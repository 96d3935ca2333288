"""A sweep's run table and its summary, as files (all written atomically, files.atomic_open).

    runs.csv, runs.parquet      one row per run (pyarrow; the sweep's metadata in the schema)
    summary.csv, summary.json   per metric and controller: count, failures, pass rate, mean, sd,
                                min, the 5/25/50/75/95 % quantiles, max
An interrupted sweep writes runs.incomplete.* and summary.incomplete.* (complete = false).

The four files are one unit, as cosim's result sets (cosim/resultset.py): summary.json is removed
before the others are replaced and written last, naming each of them with its size and sha256, so
a folder whose summary.json is missing or does not match its files holds no finished table.
"""
from __future__ import annotations

import csv
import hashlib
import io
import json
import math
from pathlib import Path

import numpy as np

from fmus.pmp_model.files import atomic_open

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


def _csv_text(rows, cols):
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in r.items()})
    return buf.getvalue()


def _parquet(path, rows, cols, meta):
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
    with atomic_open(path, "wb") as fh:
        pq.write_table(table, fh)


def write(out_dir, rows, metric_cols, meta):
    """Write the table and the summary into out_dir; returns {name: path}."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tag = "" if meta.get("complete", True) else ".incomplete"
    cols = columns(rows, metric_cols)
    paths = {"csv": out / f"runs{tag}.csv", "parquet": out / f"runs{tag}.parquet",
             "summary_csv": out / f"summary{tag}.csv", "summary_json": out / f"summary{tag}.json"}
    paths["summary_json"].unlink(missing_ok=True)  # while the other files change: no summary.json
    with atomic_open(paths["csv"], "w", encoding="utf-8", newline="") as fh:
        fh.write(_csv_text(rows, cols))
    _parquet(paths["parquet"], rows, cols, meta)
    summ = summary(rows, metric_cols)
    with atomic_open(paths["summary_csv"], "w", encoding="utf-8", newline="") as fh:
        fh.write(_csv_text(summ, list(summ[0]) if summ else ["metric"]))
    doc = {**meta, "files": {k: _digest(paths[k]) for k in ("csv", "parquet", "summary_csv")},
           "summary": [{k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                        for k, v in s.items()} for s in summ]}
    with atomic_open(paths["summary_json"], "w", encoding="utf-8") as fh:
        fh.write(json.dumps(doc, indent=1) + "\n")
    if not tag:  # a finished sweep supersedes an interrupted one in the same folder
        for p in paths.values():
            stale = p.with_name(p.name.replace(".", ".incomplete.", 1))
            if stale.exists():
                stale.unlink()
    return paths


def _digest(path):
    data = Path(path).read_bytes()
    return {"name": Path(path).name, "bytes": len(data), "sha256": hashlib.sha256(data).hexdigest()}
