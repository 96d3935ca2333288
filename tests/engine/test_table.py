"""A sweep's table and summary are written as one unit: summary.json, written last, names every
other file with its digest, and is gone while they change (engine/table.py)."""
import hashlib
import json
import math

import pytest

from engine import table

ROWS = [{"index": i, "plant.d": 1.0 + i, "controller": "ibw_mrac", "engine": "fast",
         "rms_um": 1.5 * i if i else math.nan, "passed": bool(i), "shortfalls": "",
         "error": "" if i else "ValueError: bad", "wall_s": 0.001} for i in range(3)]
META = {"scenario": "s.toml", "complete": True}


def test_summary_json_names_each_file_with_its_digest(tmp_path):
    paths = table.write(tmp_path, ROWS, ["rms_um"], META)
    files = json.loads(paths["summary_json"].read_text())["files"]
    assert set(files) == {"csv", "parquet", "summary_csv"}
    for key, entry in files.items():
        data = paths[key].read_bytes()
        assert entry == {"name": paths[key].name, "bytes": len(data),
                         "sha256": hashlib.sha256(data).hexdigest()}


def test_a_write_that_fails_midway_leaves_no_summary_json(tmp_path, monkeypatch):
    table.write(tmp_path, ROWS, ["rms_um"], META)  # an earlier sweep's complete set

    def full_disk(*_):
        raise OSError("No space left on device")

    monkeypatch.setattr(table, "_parquet", full_disk)
    with pytest.raises(OSError):
        table.write(tmp_path, ROWS[:1], ["rms_um"], META)
    # the new runs.csv beside the old runs.parquet is no set: no summary.json vouches for it
    assert (tmp_path / "runs.csv").exists() and not (tmp_path / "summary.json").exists()
