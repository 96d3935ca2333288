"""PmpDaq.fmu: a recording streamed through fmpy, sample for sample; bad files fail cleanly."""
import numpy as np
import pytest
import scipy.io

pytest.importorskip("fmpy")
from fmpy import simulate_fmu  # noqa: E402

from fmus.pmp_model.recording import write_csv  # noqa: E402

N = 3000


@pytest.fixture(scope="module")
def daq(fmu_dir, tmp_path_factory):
    """The session's PmpDaq.fmu (tests/conftest.py) and a folder for the recordings."""
    return str(fmu_dir / "PmpDaq.fmu"), tmp_path_factory.mktemp("daq")


def data():
    t = 2.5 + np.arange(N) * 1e-4  # the recording's clock need not start at 0
    u = 18 * np.sin(2 * np.pi * 10 * (t - 2.5) + 1.5 * np.pi) + 18
    y = 1.1 * u + 0.01 * np.random.default_rng(0).standard_normal(N)
    return t, u, y


def run(fmu, stop, **start_values):
    msgs = []
    res = simulate_fmu(fmu, start_time=0.0, stop_time=stop, output_interval=1e-4,
                       start_values=start_values, output=["u", "y", "t_data", "end_of_data"],
                       debug_logging=True, logger=lambda *a: msgs.append(a[-1].decode()))
    return res, msgs


def test_model_description_validates(daq):
    from fmpy.validation import validate_fmu
    assert validate_fmu(daq[0]) == []


def test_streams_csv_exactly_and_ends_cleanly(daq):
    fmu, out = daq
    t, u, y = data()
    path = out / "rec.csv"
    write_csv(path, t, u, y)
    res, msgs = run(fmu, 0.4, file=str(path))  # 4001 samples asked, 3000 recorded
    assert np.array_equal(res["u"][:N], u) and np.array_equal(res["y"][:N], y)
    assert np.allclose(res["t_data"][:N], t, rtol=0, atol=1e-12)
    assert not res["end_of_data"][N - 2] and res["end_of_data"][N - 1]
    assert np.all(res["u"][N:] == u[-1]) and np.all(res["end_of_data"][N:])  # held
    assert sum("end of data" in m for m in msgs) == 1


def test_mat_with_mapped_names(daq):
    fmu, out = daq
    t, u, y = data()
    path = out / "rec.mat"
    scipy.io.savemat(path, {"time": t, "volt": u, "disp": y})
    res, _ = run(fmu, 0.1, file=str(path), column_t="time", column_u="volt", column_y="disp")
    assert np.array_equal(res["y"], y[:1001])


def test_bad_recording_fails_with_its_reason(daq):
    fmu, out = daq
    t, u, y = data()
    path = out / "5khz.csv"
    write_csv(path, 2 * t, u, y)
    with pytest.raises(Exception) as err:
        run(fmu, 0.01, file=str(path))
    assert "ExitInitializationMode" in str(err.value)
    res = []
    try:
        simulate_fmu(fmu, stop_time=0.01, output_interval=1e-4, start_values={"file": str(path)},
                     debug_logging=True, logger=lambda *a: res.append(a[-1].decode()))
    except Exception:
        pass
    assert any("5khz.csv: row 3, column 't': sample interval 0.0002 s" in m for m in res)
