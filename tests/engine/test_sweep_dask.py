"""A sweep's tasks on Dask: the batches cover every run once and in order, and a LocalCluster of
two workers (no stack profiler in them) gives the table of the runs done in this process."""
import pytest

from cosim import Scenario
from engine import sweep as sw

from .test_fast import SCENARIOS


@pytest.mark.parametrize("n,workers,engine", [
    (1000, 1, "fast"), (1000, 2, "fast"), (7, 2, "fast"), (100000, 2, "fast"), (1000, 2, "fmu"),
    (0, 1, "fast")])
def test_batches_cover_every_run_once_in_order(n, workers, engine):
    runs = list(range(n))
    got = sw.batches(runs, workers, engine)
    assert [r for b in got for r in b] == runs
    assert all(0 < len(b) <= sw.MAX_BATCH[engine] for b in got)
    if n >= 4 * workers * sw.MAX_BATCH[engine]:
        assert len(got) == -(-n // sw.MAX_BATCH[engine])
    elif n >= 4 * workers:
        assert 4 * workers <= len(got) < 5 * workers  # about 4 tasks a worker


def _table(rows):
    """The rows without wall_s, NaN as None (a NaN that crossed a pickle is another object, and
    NaN != NaN)."""
    return [{k: None if v != v else v for k, v in r.items() if k != "wall_s"} for r in rows]


def _listening():
    """(ip, port) of every TCP socket this process and its children listen on."""
    import psutil
    me = psutil.Process()
    return {(c.laddr.ip, c.laddr.port) for p in [me, *me.children(recursive=True)]
            for c in p.net_connections("tcp") if c.status == psutil.CONN_LISTEN}


def test_two_workers_give_the_table_of_this_process(fmu_dir):
    import dask  # why: as in engine.sweep
    sc = Scenario.load(SCENARIOS / "tracking" / "sine_100hz_ibw_mrac.toml", build_dir=fmu_dir)
    runs = sw.plan(sc, [sw.parse_grid("plant.beta=0.1:1.0185:2")], 20,
                   [sw.parse_vary("plant.d=normal(1.0988,0.02)")], seed=3)
    here = sw.run_batch(sc, runs, "fast", sw.METRICS)
    with sw.client(2) as c:
        assert set(c.run(dask.config.get, "distributed.worker.profile.enabled").values()) == {False}
        # nothing listens beyond loopback (issue 20.4): the scheduler, the workers, the
        # scheduler's HTTP server (/health, /status) are all on 127.0.0.1
        assert _listening() and all(ip == "127.0.0.1" for ip, _ in _listening()), _listening()
        assert c.dashboard_link.startswith("http://127.0.0.1:")
        rows, complete, reason = sw.execute(c, sc, runs, "fast", sw.METRICS)
    assert complete and reason is None and len(rows) == 40
    assert _table(rows) == _table(here)
    failed = [r for r in rows if r["error"]]
    assert len(failed) == 20 and all("beta" in r["error"] for r in failed)  # beta < |gamma|


def test_a_scenario_the_fast_engine_does_not_run_is_batched_as_fmu_runs(fmu_dir):
    from engine import fast
    sc = Scenario.load(SCENARIOS / "tracking" / "sine_100hz_ibw_mrac.toml", build_dir=fmu_dir)
    rig = Scenario.load(SCENARIOS / "rig" / "sine_100hz_icc.toml", build_dir=fmu_dir)
    assert fast.unsupported(rig) is not None  # the rig bridge
    assert (sw.engine_used(sc, "fast"), sw.engine_used(sc, "fmu")) == ("fast", "fmu")
    assert sw.engine_used(rig, "fast") == "fmu"
    assert max(map(len, sw.batches(list(range(1000)), 1, sw.engine_used(rig, "fast")))) == 25


def test_a_task_lost_as_a_whole_gives_its_runs_as_rows_with_the_error(fmu_dir, monkeypatch):
    from dask.distributed import Client
    sc = Scenario.load(SCENARIOS / "tracking" / "sine_100hz_ibw_mrac.toml", build_dir=fmu_dir)
    runs = sw.plan(sc, [sw.parse_grid("controller.mu=1:20:8")])
    real = sw.run_batch

    def dies_on_run_0(sc, runs, engine, metrics):  # as a task whose worker was killed
        if runs[0].index == 0:
            raise RuntimeError("worker lost\nsecond line")
        return real(sc, runs, engine, metrics)

    monkeypatch.setattr(sw, "run_batch", dies_on_run_0)
    with Client(processes=False, n_workers=1, threads_per_worker=1, dashboard_address=None) as c:
        rows, complete, reason = sw.execute(c, sc, runs, "fast", sw.METRICS)
    assert complete and [r["index"] for r in rows] == list(range(8))
    lost = [r for r in rows if r["error"]]
    assert [r["index"] for r in lost] == [0, 1]  # the first task: 8 runs, 4 tasks
    assert all(r["error"] == "task lost: RuntimeError: worker lost" and not r["passed"]
               and r["rms_um"] != r["rms_um"] and r["engine"] == "fast" for r in lost)
    assert all(1.0 < r["rms_um"] < 2.5 for r in rows[2:])
