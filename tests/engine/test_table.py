"""A sweep's table, summary and figures are written as one unit: staged, then switched,
summary.json last naming every other file with its digest; a failed write keeps the earlier
sweep (engine/table.py, issue 20.1-2)."""
import errno
import hashlib
import json
import math

import pytest

from engine import table
from fmus.pmp_model.files import WriteError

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


def test_a_write_that_fails_midway_keeps_the_earlier_sweep(tmp_path, monkeypatch):
    earlier = table.write(tmp_path, ROWS, ["rms_um"], META)  # an earlier sweep's complete set
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}

    def full_disk(f, *_):
        f.write(b"PAR1 half")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(table, "_parquet", full_disk)
    with pytest.raises(WriteError) as e:
        table.write(tmp_path, ROWS[:1], ["rms_um"], META)
    assert str(e.value) == (
        f"{tmp_path}/runs.parquet: No space left on device (writing the sweep's table); the "
        f"earlier sweep's {tmp_path}/summary.json is kept as it was; the 1 rows are in "
        f"{tmp_path}/runs.unsaved.csv")
    after = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    assert after.pop("runs.unsaved.csv").count(b"\n") == 2  # header and the one row
    assert after == before  # every file of the earlier sweep as it was, no temp file left
    doc = json.loads(earlier["summary_json"].read_text())
    assert doc["files"]["csv"]["sha256"] == hashlib.sha256(before["runs.csv"]).hexdigest()


def test_figures_are_listed_and_stale_ones_removed(tmp_path):
    def figs(names):
        def extra(st, tag):
            for n in names:
                with st.open(f"{n}{tag}.png") as f:
                    f.write(n.encode())
            return {n: f"{n}{tag}.png" for n in names}
        return extra
    table.write(tmp_path, ROWS, ["rms_um"], META, extra=figs(["hist_rms_um", "heatmap_rms_um"]))
    # a stopped sweep: its figures are marked, the finished sweep's stay as they were
    table.write(tmp_path, ROWS[:1], ["rms_um"], {**META, "complete": False},
                extra=figs(["hist_rms_um"]))
    assert (tmp_path / "hist_rms_um.png").read_bytes() == b"hist_rms_um"
    assert (tmp_path / "hist_rms_um.incomplete.png").exists()
    # a new, different sweep (no heat map): the earlier heat map and the incomplete set go
    paths = table.write(tmp_path, ROWS, ["rms_um"], META, extra=figs(["hist_rms_um"]))
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "hist_rms_um.png", "runs.csv", "runs.parquet", "summary.csv", "summary.json"]
    entry = json.loads(paths["summary_json"].read_text())["files"]["hist_rms_um"]
    assert entry == {"name": "hist_rms_um.png", "bytes": 11,
                     "sha256": hashlib.sha256(b"hist_rms_um").hexdigest()}
