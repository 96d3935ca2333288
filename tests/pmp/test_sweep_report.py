"""`pmp sweep`'s report lines are the summary it wrote (summary.json, NaN as null), read back
rather than computed a second time over the rows (issue 19.3)."""
import io
import math

from engine import table
from pmp import sweep as ps


def test_the_report_prints_the_written_summary(tmp_path):
    rows = [{"index": i, "plant.d": 1.0 + i / 10, "controller": ("pid", "icc")[i % 2],
             "engine": "fast", "rms_um": 0.5 * i, "max_percent": math.nan, "passed": i != 2,
             "shortfalls": "", "error": "ValueError: bad" if i == 3 else "", "wall_s": 0.01}
            for i in range(6)]
    meta = {"complete": True, "runs_planned": 6, "runs": 6, "workers": 1, "wall_s": 1.25,
            "passed": 5, "failed": 1}
    paths = table.write(tmp_path, rows, ["rms_um", "max_percent"], meta)
    out = io.StringIO()
    ps._report(rows, meta, ["rms_um", "max_percent"], paths, out)
    lines = out.getvalue().splitlines()
    assert lines[0] == "6 of 6 runs (complete) on 1 worker(s) in 1.2 s: 5 passed, 1 failed"
    # rms_um of the runs without an error: 0, 0.5, 1, 2, 2.5; max_percent: none finite
    assert lines[1] == "                    rms_um: median 1  5-95 % 0.1 .. 2.4  max 2.5"
    assert lines[2] == "               max_percent: median nan  5-95 % nan .. nan  max nan"
    assert lines[3] == "  first error (run 3): ValueError: bad"
    assert lines[4].startswith(f"written: {tmp_path / 'runs.csv'}, ")
