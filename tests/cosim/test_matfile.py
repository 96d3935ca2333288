"""cosim/matfile.py writes savemat's bytes (its own for the double arrays and structs of them,
scipy's for the rest), in one pass, so the result set's digest is taken as it is written."""
import io
from pathlib import Path

import numpy as np
import pytest
from scipy.io import loadmat, savemat

from cosim import Scenario, matfile, setfiles
from engine import fast

ROOT = Path(__file__).resolve().parents[2]


def _savemat(mdict):
    plain = {k: v.array() if isinstance(v, matfile.Columns) else v for k, v in mdict.items()}
    buf = io.BytesIO()
    savemat(buf, plain, long_field_names=True, do_compression=False)
    return buf.getvalue()


@pytest.mark.parametrize("scenario", ["tracking/sine_100hz_ibw_mrac.toml",
                                      "tracking/sine_10hz_ipi_pid.toml"])
def test_a_runs_mat_is_savemats_bytes(fmu_dir, scenario):
    sc = Scenario.load(ROOT / "scenarios" / scenario, build_dir=fmu_dir).with_duration(0.05)
    res = fast.run(sc)
    mdict = setfiles._mat_dict(res)
    assert isinstance(mdict["data"], matfile.Columns)
    got = io.BytesIO()
    matfile.write(mdict, got)
    want = _savemat(mdict)
    # the header's text holds the time of writing; everything after it must be the same bytes
    assert len(got.getvalue()) == len(want) and got.getvalue()[116:] == want[116:]
    back = loadmat(io.BytesIO(got.getvalue()))
    assert np.array_equal(back["data"], res.data) and back["t"].shape == (res.n, 1)


def test_other_values_and_an_empty_recording_go_through_scipy():
    cols = [np.arange(3.0), np.arange(3.0) * 2]
    mdict = {"a": matfile.Columns(cols, 3), "b": {"x": cols[0], "y": {"z": cols[1]}},
             "c": np.arange(6.0).reshape(2, 3), "d": np.arange(4), "e": "text",
             "f": {"x": cols[0], "_hidden": cols[1]}, "g": matfile.Columns([np.empty(0)], 0),
             "h": np.arange(4.0)[::2]}
    got = io.BytesIO()
    matfile.write(mdict, got)
    want = _savemat(mdict)
    assert got.getvalue()[116:] == want[116:]


def test_the_digest_is_of_the_bytes_written(tmp_path):
    f = io.BytesIO()
    d = setfiles.Digesting(f)
    col = np.arange(5.0)
    d.write(b"abc")
    d.write(memoryview(col))
    import hashlib
    assert d.digest() == {"bytes": 43, "sha256": hashlib.sha256(f.getvalue()).hexdigest()}
