"""engine/table.py's writer as it was before issue 19.3 (main aff1576), kept as the reference that
the column-wise writer's files must match byte for byte (tests/engine/test_table.py) and as the
"before" of benchmarks/bench_table.py: row by row, every cell through Python."""
import csv
import hashlib
import io
import json
import math

import numpy as np

QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)
FIXED = ("index", "controller", "engine", "passed", "shortfalls", "error", "wall_s")


def columns(rows, metric_cols):
    values = []
    for r in rows:
        for k in r:
            if k not in FIXED and k not in metric_cols and k not in values:
                values.append(k)
    return ["index", *values, "controller", "engine", *metric_cols, "passed", "shortfalls",
            "error", "wall_s"]


def summary(rows, metric_cols):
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
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    blank = [""] * len(cols)
    w.writerows([repr(float(v)) if isinstance(v, float) else v for v in map(r.get, cols, blank)]
                for r in rows)
    return buf.getvalue()


def parquet(f, rows, cols, meta):
    import pyarrow as pa  # why: as engine/table.py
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


def files(rows, metric_cols, meta):
    """{file name: bytes} of what the old write() put in its folder (no figures)."""
    cols = columns(rows, metric_cols)
    summ = summary(rows, metric_cols)
    out = {"runs.csv": csv_text(rows, cols).encode("utf-8")}
    buf = io.BytesIO()
    parquet(buf, rows, cols, meta)
    out["runs.parquet"] = buf.getvalue()
    out["summary.csv"] = csv_text(summ, list(summ[0]) if summ else ["metric"]).encode("utf-8")
    digests = {k: {"name": n, "bytes": len(out[n]), "sha256": hashlib.sha256(out[n]).hexdigest()}
               for k, n in (("csv", "runs.csv"), ("parquet", "runs.parquet"),
                            ("summary_csv", "summary.csv"))}
    doc = {**meta, "files": digests,
           "summary": [{k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                        for k, v in s.items()} for s in summ]}
    out["summary.json"] = (json.dumps(doc, indent=1) + "\n").encode("utf-8")
    return out
