"""Loading and validating recordings (fmus/pmp_model/recording.py via identification.data)."""
import numpy as np
import pytest
import scipy.io

from fmus.pmp_model.recording import load_recording as core_load
from identification.data import (as_recording, classify, dominant_frequency,
                                 first_period_samples, load_recording, write_csv)

from .excitations import ident_wide, ident_sine, ident_sweep, sine

N = 2000


def good(n=N):
    t = np.arange(n) * 1e-4
    u = 18 * np.sin(2 * np.pi * 10 * t + 1.5 * np.pi) + 18
    return t, u, 1.1 * u


def csv_file(tmp_path, header="t,u,y", rows=None, name="rec.csv"):
    t, u, y = good()
    rows = rows if rows is not None else [f"{a},{b},{c}" for a, b, c in zip(t.tolist(), u.tolist(), y.tolist())]
    p = tmp_path / name
    p.write_text(header + "\n" + "\n".join(rows) + "\n")
    return p


def rows_with(change):
    """Good rows, then change(list of [t, u, y] lists) edits them in place."""
    t, u, y = good()
    data = [[repr(a), repr(b), repr(c)] for a, b, c in zip(t.tolist(), u.tolist(), y.tolist())]
    change(data)
    return [",".join(r) for r in data]


def test_csv_loads_and_maps_columns(tmp_path):
    rec = load_recording(csv_file(tmp_path))
    assert len(rec) == N and rec.dt == 1e-4
    assert np.allclose(rec.y, 1.1 * rec.u)
    # unit suffixes and other orders are found
    t, u, y = good()
    p = tmp_path / "units.csv"
    p.write_text("y [um],t [s],u [V]\n" + "\n".join(f"{c},{a},{b}" for a, b, c in zip(t, u, y)))
    rec = load_recording(p)
    assert np.allclose(rec.t, t) and np.allclose(rec.u, u)
    # other names by mapping
    p = tmp_path / "named.csv"
    p.write_text("time;volt;disp\n" + "\n".join(f"{a};{b};{c}" for a, b, c in zip(t, u, y)))
    rec = load_recording(p, columns={"t": "time", "u": "volt", "y": "disp"})
    assert np.allclose(rec.y, y)


def test_mat_loads_and_maps_variables(tmp_path):
    t, u, y = good()
    p = tmp_path / "rec.mat"
    scipy.io.savemat(p, {"t": t[:, None], "u": u, "y": y})  # column vector as MATLAB writes
    rec = load_recording(p)
    assert np.allclose(rec.u, u) and len(rec) == N
    p2 = tmp_path / "named.mat"
    scipy.io.savemat(p2, {"time": t, "V": u, "x": y})
    rec = load_recording(p2, columns={"t": "time", "u": "V", "y": "x"})
    assert np.allclose(rec.y, y)


@pytest.mark.parametrize("case, header, change, expect", [
    ("missing column", "t,u,disp", None, r"missing column 'y'"),
    ("NaN", "t,u,y", lambda d: d[10].__setitem__(2, "nan"), r"row 12, column 'y': value is NaN"),
    ("inf", "t,u,y", lambda d: d[20].__setitem__(1, "inf"), r"row 22, column 'u': value is infinite"),
    ("not a number", "t,u,y", lambda d: d[5].__setitem__(2, "abc"), r"row 7, column 'y': 'abc' is not a number"),
    ("empty cell", "t,u,y", lambda d: d[5].__setitem__(0, ""), r"row 7, column 't': '' is not a number"),
    ("time not increasing", "t,u,y", lambda d: d[100].__setitem__(0, d[99][0]), r"row 102, column 't': time not increasing"),
    ("time going back", "t,u,y", lambda d: d[50].__setitem__(0, "0.0"), r"row 52, column 't': time not increasing"),
    ("jitter", "t,u,y", lambda d: d[300].__setitem__(0, repr(float(d[300][0]) + 2e-6)), r"row 302, column 't': sample interval .* expected 0.0001 s \(10000 Hz\)"),
])
def test_bad_csv(tmp_path, case, header, change, expect):
    p = csv_file(tmp_path, header=header, rows=rows_with(change) if change else None)
    with pytest.raises(ValueError, match=expect) as err:
        load_recording(p)
    assert str(p) in str(err.value)  # every message names the file


def test_bad_rate_short_and_constant(tmp_path):
    t, u, y = good()
    p = tmp_path / "5khz.csv"
    write_csv(p, 2 * t, u, y)
    with pytest.raises(ValueError, match=r"5khz.csv: row 3, column 't': sample interval 0.0002 s, expected 0.0001 s"):
        load_recording(p)
    p = tmp_path / "short.csv"
    write_csv(p, t[:50], u[:50], y[:50])
    with pytest.raises(ValueError, match=r"short.csv: too short: 50 sample\(s\), need at least 1000"):
        load_recording(p)
    core_load(p)  # the core's default minimum (the DAQ's) is 2 samples
    p = tmp_path / "flat.csv"
    write_csv(p, t, np.full(N, 5.0), y)
    with pytest.raises(ValueError, match=r"flat.csv: column 'u': input is constant \(5 V\)"):
        load_recording(p)
    core_load(p, check_input=False)


def test_bad_mat_and_files(tmp_path):
    t, u, y = good()
    p = tmp_path / "noy.mat"
    scipy.io.savemat(p, {"t": t, "u": u})
    with pytest.raises(ValueError, match=r"noy.mat: missing variable 'y' .*file has t, u"):
        load_recording(p)
    p = tmp_path / "nan.mat"
    y2 = y.copy()
    y2[7] = np.nan
    scipy.io.savemat(p, {"t": t, "u": u, "y": y2})
    with pytest.raises(ValueError, match=r"nan.mat: index 7, column 'y': value is NaN"):
        load_recording(p)
    p = tmp_path / "len.mat"
    scipy.io.savemat(p, {"t": t, "u": u, "y": y[:-1]})
    with pytest.raises(ValueError, match=r"len.mat: variables differ in length"):
        load_recording(p)
    p = tmp_path / "slow.mat"
    scipy.io.savemat(p, {"t": t * 1.01, "u": u, "y": y})
    with pytest.raises(ValueError, match=r"slow.mat: index 1, column 't': sample interval"):
        load_recording(p)
    p = tmp_path / "rec.xlsx"
    p.write_text("x")
    with pytest.raises(ValueError, match=r"rec.xlsx: unknown file type"):
        load_recording(p)
    with pytest.raises(ValueError, match=r"nofile.csv: no such file"):
        load_recording(tmp_path / "nofile.csv")
    p = tmp_path / "empty.csv"
    p.write_text("")
    with pytest.raises(ValueError, match=r"empty.csv: empty file"):
        load_recording(p)
    with pytest.raises(ValueError, match=r"unknown signal"):
        load_recording(csv_file(tmp_path), columns={"x": "t"})


def test_inspection_of_the_excitations():
    t, u = ident_sine(3.0)
    assert len(u) == 30000 and u[0] == pytest.approx(0.0, abs=1e-12)
    assert u.max() == pytest.approx(36.0, abs=1e-6)
    assert first_period_samples(u) == pytest.approx(10000, abs=2)
    assert dominant_frequency(u) == pytest.approx(1.0, rel=0.01)
    assert dominant_frequency(sine(50.0, 0.5)[1]) == pytest.approx(50.0, rel=0.01)
    ts, us = ident_sweep()
    from fmus.pmp_model.recording import Recording
    assert classify(Recording(t, u, u)) == "sine"
    assert classify(Recording(ts, us, us)) == "sweep"
    tw, uw = ident_wide()  # 1 Hz -> 3 kHz, from rest at 0 V, 18 -> 2 V about 18 V
    assert len(uw) == 20000 and uw[0] == pytest.approx(0.0, abs=1e-12)
    assert 35.0 < uw.max() < 36.0 and 15.9 < uw[-200:].min() < uw[-200:].max() < 20.1
    assert classify(Recording(tw, uw, uw)) == "wide"


def test_arrays_are_checked_as_a_file_is():
    t, u, y = good()
    rec = as_recording((u, y), "arrays")
    assert np.array_equal(rec.t, t) and np.array_equal(rec.y, y) and rec.source == "arrays"
    y = y.copy()
    y[5] = np.nan  # not "no bounded parameter set found" after a whole search
    with pytest.raises(ValueError, match=r"^sine: index 5, column 'y': value is NaN"):
        as_recording((t, u, y), "sine")
    with pytest.raises(ValueError, match=r"^sweep: too short: 999 sample\(s\), need at least 1000"):
        as_recording((u[:999], u[:999]), "sweep")
    with pytest.raises(ValueError, match=r"^sine: t, u and y must be 1-D of equal length"):
        as_recording((t[:-1], u, u), "sine")


def test_a_recording_beyond_the_memory_limit_is_refused_before_it_is_read(tmp_path, monkeypatch):
    """A 10 M-row recording took 5.5 GB with no warning (issue 20.6): its rows are estimated
    from the file and checked against the memory limit before it is read."""
    from cosim import memory
    from identification.data import load_recording
    n = 20000
    t = np.arange(n) * 1e-4
    p = tmp_path / "long.csv"
    write_csv(p, t, 18 + 18 * np.sin(2 * np.pi * t), np.cos(t))
    monkeypatch.setenv(memory.ENV, "1M")
    with pytest.raises(memory.MemoryLimitError, match=rf"^{p}: a recording of about \d{{5}} "
                                                      r"rows \(.* MiB\) needs .*, more than the "
                                                      r"memory limit of 977 KiB .*; identify from a shorter part"):
        load_recording(p)
    monkeypatch.setenv(memory.ENV, "1G")
    assert len(load_recording(p).t) == n


@pytest.mark.parametrize("kind", ["recording", "pmp run"])
def test_a_mat_recording_beyond_the_memory_limit_is_refused_from_its_header(tmp_path, monkeypatch,
                                                                            kind):
    """.mat recordings are in the memory check too (issue 20.6): the rows and bytes come from the
    file's header (scipy.io.whosmat), the file is never loaded; under the limit it loads."""
    from scipy.io import savemat

    from cosim import memory
    import identification.data as data
    n = 20000
    t = np.arange(n) * 1e-4
    u, y = 18 + 18 * np.sin(2 * np.pi * t), np.cos(t)
    p = tmp_path / "long.mat"
    if kind == "recording":
        savemat(p, {"t": t, "u": u, "y": y})
    else:  # as cosim/resultset.py writes a run: t, data, signals.<fmu>.<var>
        savemat(p, {"t": t.reshape(-1, 1), "data": np.column_stack([u, y]),
                    "signals": {"rig": {"u": u, "y": y}}}, long_field_names=True)
    monkeypatch.setenv(memory.ENV, "5M")  # 3 x 0.5 MB stored + 20000 x 385 B: about 9 MB
    real = data.loadmat

    def never(*a, **k):
        raise AssertionError("the file was loaded before the check")
    monkeypatch.setattr(data, "loadmat", never)
    with pytest.raises(memory.MemoryLimitError, match=rf"^{p}: a recording of 20000 rows "
                       r"\(0\.\d+ MiB\) needs [89]\.\d+ MiB, more than the memory limit of 4\.77 MiB"
                       r" .*; identify from a shorter part"):
        data.load_recording(p)
    monkeypatch.setattr(data, "loadmat", real)
    monkeypatch.setenv(memory.ENV, "20M")
    assert len(data.load_recording(p).t) == n
