"""`pmp sweep`: planning (grid, Monte Carlo, seeds), the run table, failures, interruption, and a
sweep on a scheduler with two workers started as separate processes on 127.0.0.1."""
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from cosim import Scenario
from engine import sweep as sw
from pmp.paper import SCENARIOS
from pmp.sweep import sweep

SCENARIO = SCENARIOS / "tracking" / "sine_100hz_ibw_mrac.toml"
DASK = Path(sys.executable).with_name("dask")


@pytest.fixture(scope="module")
def sc(fmu_dir):
    return Scenario.load(SCENARIO, build_dir=fmu_dir)


def test_grid_and_vary_parse_and_reject_with_the_option_named():
    assert sw.parse_grid("plant.d=1:1.2:3").values == (1.0, 1.1, 1.2)
    v = sw.parse_vary("plant.alpha=normal(-0.5,0.01)")
    assert (v.dist, v.a, v.b) == ("normal", -0.5, 0.01)
    assert sw.parse_vary("plant.d = uniform(1, 1.2)").dist == "uniform"
    for bad, fn in (("plant.d=1:2", sw.parse_grid), ("plant.d=1:2:0", sw.parse_grid),
                    ("plant.d=gauss(1,2)", sw.parse_vary), ("plant.d=uniform(2,1)", sw.parse_vary)):
        with pytest.raises(ValueError, match="^--(grid|vary) "):
            fn(bad)


def test_plan_is_a_product_seeded_by_run_index(sc):
    grids = [sw.parse_grid("controller.mode=0:5:6"), sw.parse_grid("plant.d=1:1.2:2")]
    vary = [sw.parse_vary("plant.alpha=uniform(-0.55,-0.5)")]
    runs = sw.plan(sc, grids, 3, vary, seed=11)
    assert len(runs) == 36 and [r.index for r in runs] == list(range(36))
    assert runs[0].values["controller.mode"] == 0 and isinstance(runs[0].values["controller.mode"], int)
    assert [r.values["plant.d"] for r in runs[:6]] == [1.0] * 3 + [1.2] * 3  # first grid slowest
    again = sw.plan(sc, grids, 3, vary, seed=11)
    assert [r.values for r in again] == [r.values for r in runs]
    assert len({r.values["plant.noise_seed"] for r in runs}) == 36
    assert all(-0.55 <= r.values["plant.alpha"] <= -0.5 for r in runs)
    other = sw.plan(sc, grids, 3, vary, seed=12)
    assert other[0].values["plant.alpha"] != runs[0].values["plant.alpha"]
    with pytest.raises(ValueError, match="--monte-carlo"):
        sw.plan(sc, (), 0, vary)
    with pytest.raises(Exception, match="unknown variable 'dd'"):
        sw.plan(sc, [sw.parse_grid("plant.dd=1:2:2")])
    with pytest.raises(Exception, match="whole numbers"):
        sw.plan(sc, [sw.parse_grid("controller.mode=0:1:3")])


def _table(path):
    t = pq.read_table(path).to_pylist()
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in t]


def test_sweep_writes_table_summary_figures_and_failed_rows(fmu_dir, tmp_path):
    # plant.beta = 0.1 < |gamma|: the plant refuses it; that run is a row with its error
    rows, meta, paths = sweep(SCENARIO, ["plant.beta=0.1:1.0185:2"], 2, ["plant.d=normal(1.0988,0.02)"],
                              seed=5, engine="fmu", out_dir=tmp_path, workers=1,
                              build_dir=fmu_dir, progress=False)
    assert meta["complete"] and meta["runs"] == 4 and meta["failed"] == 2
    bad, good = rows[:2], rows[2:]
    assert all(r["error"] and not r["passed"] and r["rms_um"] != r["rms_um"] for r in bad)
    assert all(not r["error"] and 1.0 < r["rms_um"] < 2.5 and r["controller"] == "ibw_mrac"
               for r in good)
    table = pq.read_table(paths["parquet"])
    assert table.num_rows == 4 and json.loads(table.schema.metadata[b"pmp.sweep"])["seed"] == 5
    csv_lines = Path(paths["csv"]).read_text().splitlines()
    assert csv_lines[0].startswith("index,plant.beta,plant.d,plant.noise_seed,controller")
    summ = json.loads(Path(paths["summary_json"]).read_text())["summary"]
    rms = next(s for s in summ if s["metric"] == "rms_um")
    assert rms["failed"] == 2 and rms["q05"] <= rms["q50"] <= rms["q95"]
    assert Path(paths["hist_rms_um"]).stat().st_size > 1000


def test_interrupted_sweep_keeps_the_rows_so_far_marked_incomplete(fmu_dir, tmp_path):
    def stop_after_first(done, total, failed):
        if done >= 1:
            raise KeyboardInterrupt

    rows, meta, paths = sweep(SCENARIO, ["controller.mu=1:8:8"], engine="fmu", out_dir=tmp_path,
                              workers=1, build_dir=fmu_dir, progress=stop_after_first)
    assert not meta["complete"] and "interrupted" in meta["stopped"]
    assert 1 <= len(rows) < 8
    assert paths["csv"].name == "runs.incomplete.csv" and not (tmp_path / "runs.csv").exists()
    assert json.loads(paths["summary_json"].read_text())["complete"] is False


def _start(args, log):
    return subprocess.Popen([str(DASK), *args], stdout=log, stderr=subprocess.STDOUT,
                            cwd=Path(__file__).resolve().parents[2], start_new_session=True)


@pytest.fixture
def cluster(tmp_path):
    """`dask scheduler` and two `dask worker` processes on 127.0.0.1; stopped afterwards."""
    from dask.distributed import Client
    sfile = tmp_path / "scheduler.json"
    log = open(tmp_path / "dask.log", "wb")
    procs = [_start(["scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                     "--scheduler-file", str(sfile)], log)]
    try:
        deadline = time.monotonic() + 60
        while not sfile.exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        assert sfile.exists(), (tmp_path / "dask.log").read_text()
        address = json.loads(sfile.read_text())["address"]
        for _ in range(2):
            procs.append(_start(["worker", address, "--nthreads", "1", "--no-nanny",
                                 "--no-dashboard", "--host", "127.0.0.1"], log))
        with Client(address, timeout="20s") as c:
            c.wait_for_workers(2, timeout=60)
        yield address
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
        log.close()


def test_sweep_on_a_scheduler_with_two_worker_processes_gives_the_local_table(
        fmu_dir, tmp_path, cluster):
    args = (SCENARIO, ["controller.mu=1:20:3"], 2, ["plant.alpha=normal(-0.5257,0.02)"])
    rows, meta, paths = sweep(*args, seed=9, engine="fmu", out_dir=tmp_path / "remote",
                              scheduler=cluster, build_dir=fmu_dir, progress=False)
    assert meta["complete"] and meta["workers"] == 2 and meta["failed"] == 0
    local = sweep(*args, seed=9, engine="fmu", out_dir=tmp_path / "local", workers=1,
                  build_dir=fmu_dir, progress=False)[2]
    assert _table(paths["parquet"]) == _table(local["parquet"])
    assert len(_table(paths["parquet"])) == 6


def test_cli_errors_are_one_line_and_exit_2(fmu_dir, tmp_path, capsys):
    import argparse
    from pmp.sweep import add_sweep_parser
    parser = argparse.ArgumentParser(prog="pmp")
    add_sweep_parser(parser.add_subparsers())
    for argv, said in (([str(SCENARIO), "--grid", "plant.d=1:2"], "--grid 'plant.d=1:2'"),
                       ([str(SCENARIO), "--vary", "plant.d=uniform(1,2)"], "--monte-carlo"),
                       ([str(SCENARIO), "--monte-carlo", "-3"], "--monte-carlo -3: the number"),
                       ([str(tmp_path / "none.toml")], "none.toml")):
        args = parser.parse_args(["sweep", *argv, "-o", str(tmp_path / "out"), "-q",
                                  "--build-dir", str(fmu_dir)])
        assert args.func(args) == 2
        err = capsys.readouterr().err
        assert err.startswith("pmp sweep: ") and err.count("\n") == 1 and said in err, err


def test_monte_carlo_study_same_plants_for_every_controller(fmu_dir, tmp_path):
    from engine import montecarlo
    from pmp.sweep import MC_STUDY, MonteCarlo
    study = tmp_path / "mc.toml"
    study.write_text(MC_STUDY.read_text().replace("plants = 1000", "plants = 4").replace(
        '["icc", "ibw_pid", "ipi_pid", "ibw_mrac", "rdi_pid", "rdi_mrac"]', '["icc", "rdi_pid"]')
        .replace('"../tracking/', f'"{SCENARIOS / "tracking"}/'))
    mc = MonteCarlo(fmu_dir, study, workers=1)
    assert len(mc.rows) == 4 * 2 * 2 and not any(r["error"] for r in mc.rows)
    s = {(r["controller"], r["frequency_hz"]): r for r in mc.summary}
    assert s[("rdi_pid", 100)]["median"] < s[("icc", 100)]["median"]  # feedback helps off-nominal
    assert s[("icc", 10)]["q05"] <= s[("icc", 10)]["median"] <= s[("icc", 10)]["q95"]
    # plant i is the same plant under every controller: its draws come from run index i only
    sc = Scenario.load(SCENARIO, build_dir=fmu_dir)
    runs = sw.plan(sc, (), 4, sw.spread(sc, montecarlo.load_study(study)["vary"], 0.1), 2021)
    assert len({r.values["plant.noise_seed"] for r in runs}) == 4
    assert all(0.9 * 1.0988 <= r.values["plant.d"] <= 1.1 * 1.0988 for r in runs)
    paths = mc.write(tmp_path / "out")
    assert paths[0].read_text().count("\n") == 17 and paths[1].stat().st_size > 1000
    assert "Monte Carlo over 4 plants" in mc.table_text()
    with pytest.raises(ValueError, match="monte_carlo.plants"):
        bad = tmp_path / "bad.toml"
        bad.write_text(study.read_text().replace("plants = 4", "plants = 0"))
        montecarlo.load_study(bad)
    for name in ("plant.dd", "plnt.d", "plant"):  # one line naming the study and the name
        bad.write_text(study.read_text().replace('"plant.d",', f'"{name}",'))
        with pytest.raises(ValueError, match=rf"^{bad}: monte_carlo.vary: '{name}': not a variable"):
            montecarlo.run_study(bad, fmu_dir)


def test_sigterm_keeps_the_rows_so_far_marked_incomplete(fmu_dir, tmp_path):
    import signal
    code = ("import sys; from pmp.sweep import sweep\n"
            "if __name__ == '__main__':\n"
            f"    sweep({str(SCENARIO)!r}, ['controller.mu=1:40:400'], engine='fmu', "
            f"out_dir={str(tmp_path)!r}, workers=1, build_dir={str(fmu_dir)!r}, progress=True)\n")
    script = tmp_path / "run_sweep.py"
    script.write_text(code)
    p = subprocess.Popen([sys.executable, str(script)], stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 180
        seen = ""
        while "[sweep]" not in seen and time.monotonic() < deadline:
            seen += p.stderr.read(1) or ""  # the progress line: a run has finished
        assert "[sweep]" in seen
        p.send_signal(signal.SIGTERM)
        p.wait(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    table = tmp_path / "runs.incomplete.csv"
    assert table.exists() and not (tmp_path / "runs.csv").exists()
    rows = table.read_text().splitlines()
    assert 2 <= len(rows) < 401  # the header and at least one run, not all 400
    doc = json.loads((tmp_path / "summary.incomplete.json").read_text())
    assert doc["complete"] is False and doc["stopped"].startswith("SIGTERM: ")
    # its figures are marked incomplete and listed with their digests (issue 20.2)
    assert doc["files"]["hist_rms_um"]["name"] == "hist_rms_um.incomplete.png"
    assert not (tmp_path / "hist_rms_um.png").exists()


def test_a_second_sweep_into_a_folder_fails_at_once(fmu_dir, tmp_path):
    from cosim.resultset import OutputError, SetLock
    with SetLock(tmp_path, "sweep"):  # a sweep in progress there
        with pytest.raises(OutputError, match=rf"^{tmp_path}/sweep: another run \(pid {os.getpid()}\)"):
            sweep(SCENARIO, ["controller.mu=1:8:2"], engine="fmu", out_dir=tmp_path, workers=1,
                  build_dir=fmu_dir, progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # nothing written


@pytest.mark.parametrize("says", [None, b"SSH-2.0-OpenSSH_9.6\r\n"])
def test_a_scheduler_address_that_is_no_dask_scheduler_fails_within_the_deadline(says):
    """An HTTP server (says nothing until asked) or an SSH server (a banner) at --scheduler: one
    line within the deadline, not a client waiting for ever (issue 20.7)."""
    import socket
    import threading
    srv = socket.create_server(("127.0.0.1", 0))
    conns = []

    def serve():
        c, _ = srv.accept()
        conns.append(c)
        if says:
            c.sendall(says)
    threading.Thread(target=serve, daemon=True).start()
    address = f"tcp://127.0.0.1:{srv.getsockname()[1]}"
    t0 = time.monotonic()
    with pytest.raises(OSError) as e:
        sw.probe_scheduler(address, timeout=1.0)
    assert time.monotonic() - t0 < 5
    said = str(e.value)
    assert said.startswith(f"--scheduler {address}: ")
    assert ("not a Dask scheduler (it answered b'SSH-2.0" in said if says else
            "no Dask scheduler answered within 1 s" in said)
    srv.close()
    for c in conns:
        c.close()


def test_a_scheduler_without_workers_says_so_and_gives_up_after_the_deadline(fmu_dir, tmp_path,
                                                                             capsys):
    sfile = tmp_path / "scheduler.json"
    with open(tmp_path / "dask.log", "wb") as log:
        p = _start(["scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                    "--scheduler-file", str(sfile)], log)
        try:
            deadline = time.monotonic() + 60
            while not sfile.exists() and time.monotonic() < deadline:
                time.sleep(0.2)
            address = json.loads(sfile.read_text())["address"]
            sw.probe_scheduler(address)  # a real one passes the probe
            t0 = time.monotonic()
            with pytest.raises(TimeoutError, match=r"no worker joined the scheduler at .* within "
                                                   r"1\.5 s"):
                sweep(SCENARIO, ["controller.mu=1:8:2"], engine="fmu", out_dir=tmp_path / "o",
                      scheduler=address, build_dir=fmu_dir, progress=False, worker_wait=1.5)
            assert time.monotonic() - t0 < 20
            assert "has no worker yet; waiting up to 1.5 s for one (--worker-wait)" in \
                capsys.readouterr().err
        finally:
            p.terminate()
            p.wait(timeout=20)
