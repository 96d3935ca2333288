"""Target mode (`pmp run SCENARIO --on-rig HOST:PORT`, rig/target.py, rig/onrig.py) against real
`pmp rig serve` processes: the run equals the FMU run, the timing report agrees with the rig's
log, the watchdog, a forced stall, no rig, refusals. No assertion on speed (shared machine): a
generous --late-burst keeps load from ending the runs that are not about it."""
import contextlib
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from cosim import Result, Scenario, run
from pmp.cli import main

from .conftest import ROOT, free_port, read_log

SCENARIOS = ROOT / "scenarios"
RIG_SCENARIO = SCENARIOS / "rig" / "sine_10hz_ibw_mrac.toml"
PATIENT = ("--late-burst", "1000000000")


def on_rig(fmu_dir, out, port, *extra, scenario=RIG_SCENARIO, duration=0.05):
    return main(["run", str(scenario), "--on-rig", f"127.0.0.1:{port}", "-o", str(out), "-q",
                 "--duration", str(duration), "--build-dir", str(fmu_dir), *extra])


def lateness_from_log(rows):
    """(k, lateness µs) of every sample row, from the log's target start event and wall_s."""
    start = next(r for r in rows if r["event"].startswith("target start"))
    t0 = float(start["event"].split("wall_s ")[1].split(" + ")[0])
    ks = np.array([int(r["k"]) for r in rows if not r["event"]])
    wall = np.array([float(r["wall_s"]) for r in rows if not r["event"]])
    return ks, (wall - t0 - ks * 1e-4) * 1e6


@contextlib.contextmanager
def running_master(fmu_dir, rig, tmp_path, duration=20):
    """`pmp run --on-rig` in a process of its own, from the rig's target start until killed."""
    cmd = [sys.executable, "-m", "pmp.cli", "run", str(RIG_SCENARIO), "--on-rig",
           f"127.0.0.1:{rig.port}", "-o", str(tmp_path / "o"), "-q", "--duration", str(duration),
           "--build-dir", str(fmu_dir)]
    master = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while not (rig.logs() and "target start" in rig.logs()[-1].read_text()):
            assert master.poll() is None and time.monotonic() < deadline, rig.stderr()
            time.sleep(0.05)
        yield master
    finally:
        master.kill()
        master.wait(10)


def test_target_run_equals_the_fmu_run_and_reports_its_timing(fmu_dir, rig_server, tmp_path, capsys):
    rig = rig_server("--set", "noise_std=0.01", "--set", "noise_seed=1", *PATIENT)
    assert on_rig(fmu_dir, tmp_path / "o", rig.port) == 0
    assert "real time:" in capsys.readouterr().out
    res = Result.load(tmp_path / "o" / "rig_sine_10hz_ibw_mrac.json")
    twin = Scenario.load(SCENARIOS / "tracking" / "sine_10hz_ibw_mrac.toml", build_dir=fmu_dir)
    fmu = run(twin.with_duration(0.05), progress=False)
    assert res.n == fmu.n == 500
    assert [n for n in fmu.names if n != "plant.w"] == res.names   # the FMU run's signal names
    for name in res.names:  # plant.y to 1e-9; the controller's own signals to 1e-12
        tol = 1e-9 if name.startswith("plant.") else 1e-12
        assert np.max(np.abs(res.signals[name] - fmu.signals[name])) <= tol, name
    assert np.ptp(res.signals["plant.y"]) > 2.0
    meta = json.loads((tmp_path / "o" / "rig_sine_10hz_ibw_mrac.json").read_text())
    rt = meta["real_time"]
    assert meta["complete"] and meta["engine"] == "rig"
    assert rt["samples"] == 500 and rt["period_us"] == 100.0
    lat = rt["lateness_us"]
    assert 0 <= lat["p50"] <= lat["p99"] <= lat["p999"] <= lat["max"]
    # the rig's log has every sample's start time (to 1 µs): the same late samples and maximum
    rows = read_log(rig.logs()[-1])
    ks, late_us = lateness_from_log(rows)
    assert list(ks) == list(range(500))
    assert np.sum(late_us > 101) <= rt["late_samples"] <= np.sum(late_us > 99)
    assert abs(late_us.max() - lat["max"]) <= 1.5
    assert [r["event"] for r in rows if r["event"]][-1] == "STC_deregister"
    assert any(r["event"] == "target end: 500 samples: 0 V" and float(r["u"]) == 0.0 for r in rows)


def test_watchdog_fires_when_the_master_dies(fmu_dir, rig_server, tmp_path):
    rig = rig_server("--watchdog-ms", "300", *PATIENT)  # a heartbeat every 20 ms: slack for load
    with running_master(fmu_dir, rig, tmp_path):
        time.sleep(0.2)
    deadline = time.monotonic() + 10
    while "watchdog (master silent" not in rig.stderr():
        assert time.monotonic() < deadline, rig.stderr()
        time.sleep(0.05)
    rows = read_log(rig.logs()[-1])
    ev = [r for r in rows if r["event"].startswith("watchdog")]
    assert len(ev) == 1 and float(ev[0]["u"]) == 0.0
    silent = int(ev[0]["event"].split("master silent ")[1].split(" samples")[0])
    assert 3000 < silent <= 3000 + 10 + 1        # counted in samples, checked every block
    assert int(ev[0]["k"]) < 200_000              # the run of 20 s did not go on
    assert not [r for r in rows[rows.index(ev[0]) + 1:] if not r["event"]]


def test_a_killed_server_s_samples_are_all_in_its_log(fmu_dir, rig_server, tmp_path):
    """The streamer process (rig/streamer.py) sends and logs the rows the loop counted: a SIGKILLed
    server's log holds every sample it ran, from 0 without a gap, not only the flushed ones."""
    rig = rig_server(*PATIENT)
    with running_master(fmu_dir, rig, tmp_path):
        time.sleep(0.35)   # 3,500 samples: more than one flush of 1,000 rows, not a multiple
        rig.kill()
    deadline = time.monotonic() + 10
    while True:   # the streamer sees its parent gone, logs what was counted, and exits
        ks = [int(r["k"]) for r in read_log(rig.logs()[-1]) if not r["event"]]
        if (ks and ks[-1] % 1000) or time.monotonic() > deadline:
            break
        time.sleep(0.1)
    assert ks == list(range(len(ks))) and len(ks) > 1000 and len(ks) % 1000, (len(ks), rig.stderr())
    deadline = time.monotonic() + 10
    while streamers() and time.monotonic() < deadline:  # it exits once it has logged them
        time.sleep(0.1)
    assert not streamers()


def streamers():
    """The pids of rig/streamer.py processes alive (the suite runs one test at a time)."""
    found = []
    for d in Path("/proc").iterdir():
        try:
            argv = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:   # not a process, or gone meanwhile
            continue
        if b"rig.streamer" in argv:
            found.append(int(d.name))
    return found


def test_forced_stall_ends_at_0_v_with_the_run_incomplete(fmu_dir, rig_server, tmp_path, capsys):
    rig = rig_server("--set", "stall_at=300", "--set", "stall_ms=30", "--late-burst", "20")
    assert on_rig(fmu_dir, tmp_path / "o", rig.port, duration=0.1) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert "ERROR_HANDLING" in err[-1] and "late burst" in err[-1]
    meta = json.loads((tmp_path / "o" / "rig_sine_10hz_ibw_mrac.incomplete.json").read_text())
    assert not meta["complete"] and meta["stopped"].startswith("rig:")
    rows = read_log(rig.logs()[-1])
    ev = [r for r in rows if r["event"].startswith("late burst")]
    assert len(ev) == 1 and float(ev[0]["u"]) == 0.0
    # the samples so far are written: every one the rig ran, up to the burst
    assert meta["samples"] == int(ev[0]["k"]) == meta["real_time"]["samples"] < 1000
    assert meta["real_time"]["late_burst_max"] >= 20
    assert not [r for r in rows[rows.index(ev[0]) + 1:] if not r["event"]]


def test_no_rig_listening_is_one_line_within_the_timeout(fmu_dir, tmp_path, capsys):
    t = time.monotonic()
    code = on_rig(fmu_dir, tmp_path / "o", free_port(), "--set", "plant.timeout_ms=300")
    took = time.monotonic() - t
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert "--on-rig plant: rig at 127.0.0.1:" in err[0] and "STC_register" in err[0]
    assert took < 0.3 + 5.0   # the bridge's timeout_ms bounds it (slack: loading the scenario)
    assert not (tmp_path / "o").exists() or not list((tmp_path / "o").iterdir())


def test_refusals_are_one_line(fmu_dir, tmp_path, capsys):
    tracking = SCENARIOS / "tracking" / "sine_10hz_ibw_mrac.toml"
    assert on_rig(fmu_dir, tmp_path / "o", 9, scenario=tracking) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "fmu plant: is PmpPlant, not the rig (PmpBridge.fmu)" in err[0]
    assert on_rig(fmu_dir, tmp_path / "o", 9, scenario=SCENARIOS / "rig" / "excite_sweep.toml") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--on-rig runs one PmpController on the rig" in err[0]
    assert main(["run", str(RIG_SCENARIO), "--on-rig", "nowhere", "--build-dir", str(fmu_dir)]) == 2
    assert "expected HOST:PORT" in capsys.readouterr().err
    assert main(["run", str(RIG_SCENARIO), "--on-rig", "127.0.0.1:9", "--real-time",
                 "--build-dir", str(fmu_dir)]) == 2
    assert "the rig paces its own loop" in capsys.readouterr().err
