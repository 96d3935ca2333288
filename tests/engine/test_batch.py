"""engine/batch.py: a sweep's runs in one compiled call give each run's row of engine.sweep.run_one,
to the bit, whatever the batching; what cannot be batched (a mode, a discretised fn, a refused
value) is run one by one with the same rows."""
import dataclasses
import math

import numpy as np
import pytest

from cosim import Scenario
from cosim.spec import Expectation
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


def test_noise_seeds_and_stds_skips_and_several_expects_read_as_one_by_one(tracking):
    """The vectorised pieces (the typed columns, each run's noise and y[0], the compiled
    figures, the rows built a column at a time): every run's row is run_one's, for noise off
    (std 0) and on, any seed, an error signal with its own skip beside desired - actual."""
    sc = dataclasses.replace(tracking, expect=(
        dataclasses.replace(tracking.expect[0], index=0, max_abs_um=2.275),
        Expectation(index=1, error="controller.e", span="controller.r", skip=0.023,
                    rms_um=0.0795),
        Expectation(index=2, desired="controller.r", actual="plant.y", span="plant.y",
                    skip=0.0, max_percent=7.0)))  # a span the loop writes: each run's own
    runs = sw.plan(sc, [sw.parse_grid("plant.noise_std=0:0.04:3"),
                        sw.parse_grid("plant.noise_seed=1:2147483647:3")], 4,
                   [sw.parse_vary("plant.d=normal(1.0988,0.02)")], seed=2)
    want = _table(_one_by_one(sc, runs))
    assert len(want) == 36 and 0 < sum(r["passed"] for r in want) < 36
    assert {r["plant.noise_seed"] for r in want} == {1, 1073741824, 2147483647}
    assert len({r["expect[1].rms_um"] for r in want}) == 36  # every run its own numbers
    assert len({r["expect[2].max_percent"] for r in want}) == 36
    assert _table(sw.run_batch(sc, runs, "fast", sw.METRICS)) == want
    b = batch.Batch(sc, runs)
    assert b.columns(runs)[1]["plant.noise_seed"] == [r.values["plant.noise_seed"] for r in runs]


def test_values_to_convert_or_refuse_are_typed_run_by_run(tracking):
    """An Integer given for a Real goes as its float, a fraction for an Integer is that run's
    error (ScenarioError, as run_one says it); the other rows are batched."""
    runs = [sw.Run(0, {"plant.d": 1, "plant.noise_seed": 3}),
            sw.Run(1, {"plant.d": 1.05, "plant.noise_seed": 2.5}),
            sw.Run(2, {"plant.d": 1.1, "plant.noise_seed": 4})]
    b = batch.Batch(tracking, runs)
    kept, columns, refused = b.columns(runs)
    assert [r.index for r in kept] == [0, 2] and [r.index for r in refused] == [1]
    assert columns == {"plant.d": [1.0, 1.1], "plant.noise_seed": [3, 4]}
    assert type(columns["plant.d"][0]) is float
    rows = sw.run_batch(tracking, runs, "fast", sw.METRICS)
    assert rows[1]["error"] and not rows[0]["error"] and not rows[2]["error"]
    assert _table(rows) == _table(_one_by_one(tracking, runs))
    one = _one_by_one(tracking, runs[:1])[0]
    assert [(k, type(v)) for k, v in rows[0].items()] == [(k, type(v)) for k, v in one.items()]


def test_a_run_reads_nothing_the_last_one_left(tracking, monkeypatch):
    """The sub-batches reuse their buffers unfilled when the loop rereads none of its own cells
    (loopgen.Cells.rereadable): a sub-batch after one of other values gives its own rows."""
    assert batch.fast._prepare(tracking, "metrics")[0].rereadable
    runs = sw.plan(tracking, [sw.parse_grid("plant.d=0.9:1.3:6")], 0, seed=1)
    monkeypatch.setattr(batch, "SUB_BYTES", 8 * 602 * 8 * 3)
    got = sw.run_batch(tracking, runs[::-1], "fast", sw.METRICS)[::-1]
    assert _table(got) == _table(_one_by_one(tracking, runs))


def test_two_batches_in_turns_in_one_thread_each_fill_their_buffers(tracking, monkeypatch):
    """The run buffers are the thread's (engine/scratch.py): a batch whose buffers another one
    had since (here another reference) fills them again."""
    other = tracking.with_parameters({})
    other = dataclasses.replace(other, reference=dataclasses.replace(
        other.reference, signal=dataclasses.replace(other.reference.signal, amplitude=9.0)))
    runs = sw.plan(tracking, [sw.parse_grid("plant.d=0.9:1.3:4")], 0, seed=1)
    monkeypatch.setattr(batch, "SUB_BYTES", 8 * 602 * 8 * 2)
    a, b = batch.Batch(tracking, runs), batch.Batch(other, runs)
    a.label = b.label = sw.controller_label(tracking)
    columns = a.columns(runs)[1]
    got = {id(a): [], id(b): []}
    for part in batch.sub_batches(a, len(runs)):
        for x in (a, b):
            got[id(x)] += batch.step(x, runs[part], {k: c[part] for k, c in columns.items()},
                                     sw.METRICS)
    assert _table(got[id(a)]) == _table(_one_by_one(tracking, runs))
    assert _table(got[id(b)]) == _table(_one_by_one(other, runs))
    assert got[id(a)][0]["rms_um"] != got[id(b)][0]["rms_um"]


def test_a_row_is_made_with_its_names_as_given():
    names = ("index", "plant.d", "it's", 'a "b" \\ c', "ü\n", "index2")
    make = batch.batch_rows._row_maker(names)
    row = make(1, 2.5, True, "x", None, 3)
    assert row == dict(zip(names, (1, 2.5, True, "x", None, 3))) and tuple(row) == names
    odd = batch.batch_rows._row_maker(("a", 1))  # a name not a string: dict(zip) as it is
    assert odd(5, 6) == {"a": 5, 1: 6}
