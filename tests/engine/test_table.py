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


# ---- the column-wise writer gives the row-by-row writer's bytes (issue 19.3) -------------------
def _mixed_rows():
    """Rows with every kind of value a sweep's table may meet: None, bools, ints, NaN, inf, -0.0,
    numpy scalars, text with commas, quotes, line ends; a swept value missing in some rows, a
    metric missing in a failed row; wall_s repeating (as a batch's runs share theirs)."""
    import numpy as np
    odd = ["plain", "a,b", 'say "hi"', "two\nlines", "cr\rhere", "", " lead", "tab\t", "ü€😀",
           '",\n"', "semi; colon"]
    floats = [0.1, -0.0, 0.0, math.nan, math.inf, -math.inf, 1e16, 1e-5, 5e-324, 1 / 3,
              np.float64(2.5), 123456789.123456789]
    rows = []
    for i in range(60):
        r = {"index": i, "plant.d": floats[i % len(floats)], "plant.noise_seed": 2**40 + i,
             "controller": ("pid", "ibw,mrac", 'q"x')[i % 3], "engine": "fast",
             "rms_um": floats[(i * 7) % len(floats)], "max_percent": float(i) if i % 4 else i,
             "passed": bool(i % 2), "shortfalls": odd[i % len(odd)], "error": "",
             "wall_s": (0.25, -0.0, 0.0, math.nan)[i % 4]}
        if i % 5 == 0:
            del r["plant.d"]  # missing: empty in the CSV, NaN in the parquet
        if i % 9 == 0:
            r["error"] = f"ValueError: run {i}, \"bad\""
            del r["rms_um"]
        r["flag"] = None if i % 6 == 0 else bool(i % 4)  # bools and None
        r["count"] = None if i % 7 == 0 else i - 30  # ints and None
        r["np_int"] = np.int64(i)  # not an int: text, as str() writes it
        r["np_bool"] = np.bool_(i % 2)  # not a bool: text too
        r["mixed"] = (None, 1, 2.5, "x", True, np.float64(0.1), np.str_("s,t"))[i % 7]
        r["nothing"] = None
        rows.append(r)
    return rows


@pytest.mark.parametrize("variant", ["mixed", "uniform", "one row", "no rows", "first lacks one"])
def test_the_files_are_the_row_by_row_writers_bytes(tmp_path, variant):
    from tests.engine import table_reference as ref
    rows = _mixed_rows()
    if variant == "uniform":  # every row has the first row's keys: the fast path
        rows = [{**r, "plant.d": r.get("plant.d", 1.5), "rms_um": r.get("rms_um", 0.5)}
                for r in rows]
    elif variant == "one row":
        rows = rows[1:2]
    elif variant == "no rows":
        rows = []
    elif variant == "first lacks one":  # as many keys in every row, but not the same ones
        rows = [{("other" if k == "mixed" and i == 3 else k): v for k, v in r.items()}
                for i, r in enumerate(rows)]
    meta = {"scenario": "s.toml", "complete": True, "grid": {"plant.d": [1.0, 1.5]}}
    metrics = ["rms_um", "max_percent"]
    paths = table.write(tmp_path, rows, metrics, meta)
    expected = ref.files(rows, metrics, meta)
    assert {p.name: p.read_bytes() for p in paths.values()} == expected
    assert table.columns(rows, metrics) == ref.columns(rows, metrics)
    # (json: NaN equals NaN, a float's repr is to the bit, an int stays an int)
    assert json.dumps(table.summary(rows, metrics)) == json.dumps(ref.summary(rows, metrics))
    cols, typed = table.frame(rows, metrics)  # in pieces of 7 rows, as of 50,000: the same text
    pieces = list(table._csv(cols, [typed[c] for c in cols], len(rows), chunk=7))
    assert len(pieces) == 1 + math.ceil(len(rows) / 7) and "".join(pieces) == ref.csv_text(
        rows, ref.columns(rows, metrics))
    if variant == "mixed":  # the figures that could go astray
        text = expected["runs.csv"].decode()
        assert text.count('"ibw,mrac"') == 20 and '"q""x"' in text and ",-0.0," in text
        assert ',"two\nlines",' in text and ",1e+16," in text and ",5e-324," in text


def test_csv_text_quotes_each_character_as_csv_writer_does():
    from tests.engine import table_reference as ref
    chars = [chr(i) for i in range(0x3000) if not 0xD800 <= i < 0xE000]
    rows = [{"a": f"x{c}y", "b": c, "c": 1.5} for c in chars] + [{"a": "", "b": None}]
    assert table.csv_text(rows, ["a", "b", "c"]) == ref.csv_text(rows, ["a", "b", "c"])
    for cols in (["a"], ["b"], [], ["c", "zz"]):  # one column: a lone empty field is ""
        assert table.csv_text(rows[:50] + rows[-1:], cols) == ref.csv_text(rows[:50] + rows[-1:],
                                                                           cols)
    assert table.csv_text([{"a": 1, "b": ""}], ["b"]) == 'b\n""\n'
