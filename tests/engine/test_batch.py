"""engine/batch.py: a sweep's runs in one compiled call give each run's row of engine.sweep.run_one,
to the bit, whatever the batching; what cannot be batched (a mode, a discretised fn, a refused
value) is run one by one with the same rows."""
import math

import numpy as np
import pytest

from cosim import Scenario
from engine import batch
from engine import sweep as sw

from .test_fast import SCENARIOS


def _table(rows):
    return [{k: None if isinstance(v, float) and math.isnan(v) else v for k, v in r.items()
             if k != "wall_s"} for r in rows]


def _one_by_one(sc, runs):
    return [sw.run_one(sc, r, "fast", sw.METRICS) for r in runs]


@pytest.fixture(scope="module")
def tracking(fmu_dir):
    return Scenario.load(SCENARIOS / "tracking" / "sine_100hz_ibw_mrac.toml", build_dir=fmu_dir)


def test_the_batched_rows_are_the_rows_one_by_one(tracking, monkeypatch):
    runs = sw.plan(tracking, [sw.parse_grid("controller.mu=4:12:2")], 9,
                   [sw.parse_vary("plant.d=normal(1.0988,0.02)"),
                    sw.parse_vary("plant.noise_std=uniform(0,0.05)"),
                    sw.parse_vary("plant.creep_gain=uniform(0,0.02)")], seed=5)
    want = _table(_one_by_one(tracking, runs))
    assert len({r["rms_um"] for r in want}) == len(runs)  # every run its own numbers
    for size in (1 << 30, 8 * 602 * 8 * 3):  # one call, and calls of 3 runs
        monkeypatch.setattr(batch, "SUB_BYTES", size)
        assert _table(sw.run_batch(tracking, runs, "fast", sw.METRICS)) == want
    # any cut into tasks, any order of them
    got = sw.run_batch(tracking, runs[7:], "fast", sw.METRICS) + \
        sw.run_batch(tracking, runs[:7], "fast", sw.METRICS)
    assert sorted(_table(got), key=lambda r: r["index"]) == want


def test_a_shortfall_and_a_failed_bound_read_as_one_by_one(tracking):
    sc = tracking.with_parameters({"controller.mu": 0.001})
    runs = sw.plan(sc, [sw.parse_grid("plant.d=0.5:1.5:3")], 0, seed=1)
    want = _table(_one_by_one(sc, runs))
    assert any(r["shortfalls"] for r in want)
    assert _table(sw.run_batch(sc, runs, "fast", sw.METRICS)) == want


@pytest.mark.parametrize("grid", ["plant.fn=1400:1600:3", "controller.mode=2:3:2"])
def test_what_does_not_enter_as_itself_is_run_one_by_one(tracking, grid):
    runs = sw.plan(tracking, [sw.parse_grid(grid)], 0, seed=1)
    with pytest.raises(batch.Unbatched):
        batch.Batch(tracking, runs)
    assert _table(sw.run_batch(tracking, runs, "fast", sw.METRICS)) == \
        _table(_one_by_one(tracking, runs))


def test_a_refused_value_is_its_row_with_the_constructor_message(tracking):
    runs = sw.plan(tracking, [sw.parse_grid("plant.noise_std=-0.02:0.02:3")], 0, seed=1)
    rows = sw.run_batch(tracking, runs, "fast", sw.METRICS)
    assert "noise_std" in rows[0]["error"] and not rows[1]["error"] and not rows[2]["error"]
    assert _table(rows) == _table(_one_by_one(tracking, runs))


def test_the_probe_finds_each_value_where_the_constructor_puts_it(tracking):
    runs = sw.plan(tracking, [sw.parse_grid("plant.d=1.0:1.2:2"),
                              sw.parse_grid("controller.mu=5:10:2")], 0, seed=1)
    b = batch.Batch(tracking, runs)
    places = {vr.spec.name: vr.where for vr in b.varied}
    assert places["plant"]["d"] == [(1, 0)]  # bw_p = (d, alpha, beta, gamma, ...)
    assert len(places["controller"]["mu"]) >= 1


def test_row_means_are_numpys_one_run_means():
    """The premise of the batched metrics: numpy's mean over each row of a matrix is its mean
    of that row alone (pairwise, to the bit), for the lengths a run's metrics take."""
    rng = np.random.default_rng(3)
    for m in (1, 7, 8, 9, 127, 128, 129, 500, 1000, 4097, 19901):
        x = rng.standard_normal((5, m)) * 10.0 ** rng.integers(-6, 6, (5, 1))
        assert np.mean(x * x, axis=1).tolist() == [np.mean(r * r) for r in x]
