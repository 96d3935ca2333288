"""Foreign FMUs: the Modelica Association's Reference FMUs (C, FMI 2.0 co-simulation) run by the
master equal to fmusim, their own host, row for row, the stop-time row included (scenario key
stop_time_row: 301 rows for 3 s at 0.01 s, as fmusim writes; docs/master.md)."""
import numpy as np
import pytest

from cosim import Scenario, run
from tests.fmus import fmusim as host

SCENARIO = """name = "{model}"
duration = 3.0
step_size = 0.01
stop_time_row = {stop}
[[fmu]]
name = "m"
path = "{fmu}"
"""
OUTPUTS = {"VanDerPol": ("x0", "x1"), "BouncingBall": ("h", "v"), "Dahlquist": ("x",),
           "Stair": ("counter",)}


@pytest.fixture(scope="module")
def fmusim_rows(fmusim, reference_fmus, tmp_path_factory):
    """{model: fmusim's columns} of each Reference FMU, 3 s at 0.01 s."""
    tmp = tmp_path_factory.mktemp("fmusim")
    out = {}
    for model, fmu in reference_fmus.items():
        code, cols, said = host.run(fmusim, fmu, tmp / f"{model}.csv", 3.0, interval=0.01)
        assert code == 0, said
        out[model] = cols
    return out


def _master(model, fmu, tmp_path, stop):
    path = tmp_path / f"{model}.toml"
    path.write_text(SCENARIO.format(model=model, fmu=fmu, stop=str(stop).lower()))
    return run(Scenario.load(path))


@pytest.mark.parametrize("model", list(OUTPUTS))
def test_the_master_runs_a_reference_fmu_equal_to_fmusim(model, reference_fmus, fmusim_rows,
                                                          tmp_path):
    ref = fmusim_rows[model]
    res = _master(model, reference_fmus[model], tmp_path, stop=True)
    assert len(ref["time"]) == res.n == 301
    np.testing.assert_allclose(res.t, ref["time"], rtol=0, atol=1e-12)
    for out in OUTPUTS[model]:
        y = res.signals[f"m.{out}"]
        assert np.ptp(y) > 0.5, out  # it moved: VanDerPol's cycle, the ball's bounces, the stair
        # fmusim's CSV holds 16 significant digits: half a unit of the 16th at most
        np.testing.assert_allclose(y, ref[out], rtol=1e-15, atol=1e-15, err_msg=out)


def test_without_the_key_the_master_writes_n_rows_the_same(reference_fmus, fmusim_rows,
                                                           tmp_path):
    """The default stays N rows (pinned figures, metrics): the first 300 of fmusim's 301."""
    res = _master("VanDerPol", reference_fmus["VanDerPol"], tmp_path, stop=False)
    assert res.n == 300
    np.testing.assert_allclose(res.signals["m.x0"], fmusim_rows["VanDerPol"]["x0"][:300],
                               rtol=1e-15, atol=1e-15)
