"""cosim/realtime.py (the pacer and the timing report) and `run --real-time` of the master.
No assertion on speed: the machine is shared; only that the figures are consistent."""
import json

import numpy as np

from cosim.cli import main
from cosim.realtime import Pacer, longest_burst, realtime_process, timing_report

from tests.cosim.test_cli import scenarios  # noqa: F401  (the fixture)


def test_timing_report_counts_and_percentiles():
    period = 100_000
    lateness = np.array([0, 10, 100_001, 250_000, 5, 100_000, 300_000, 300_001, 2, 1_000])
    rep = timing_report(lateness, period, busy_ns=np.full(10, 20_000))
    assert rep["samples"] == 10 and rep["period_us"] == 100.0
    assert rep["late_samples"] == 4          # more than one period after the deadline (not ==)
    assert rep["late_burst_max"] == 2        # 100_001, 250_000 and 300_000, 300_001
    lat = rep["lateness_us"]
    assert lat["max"] == 300.001
    assert lat["p50"] == np.percentile(lateness, 50) / 1e3
    assert lat["p50"] <= lat["p99"] <= lat["p999"] <= lat["max"]
    assert rep["busy_us"] == {"p50": 20.0, "p99": 20.0, "max": 20.0}


def test_longest_burst():
    assert longest_burst([]) == 0
    assert longest_burst([False, True, True, False, True, True, True]) == 3
    assert longest_burst([True] * 5) == 5


def test_pacer_starts_no_sample_before_its_deadline():
    n, period = 200, 200_000
    p = Pacer(period, n)
    with realtime_process() as notes:
        t0 = p.start()
        starts = []
        for k in range(n):
            starts.append(p.wait(k))
            p.done(k, starts[-1])
    assert any("gc" in x for x in notes) and any("SCHED_FIFO" in x for x in notes)
    starts = np.array(starts)
    deadlines = t0 + np.arange(n) * period
    assert np.all(starts >= deadlines)                 # absolute deadlines, never early
    assert np.array_equal(p.lateness_ns, starts - deadlines)
    assert np.all(p.busy_ns >= 0)


def test_run_real_time_writes_the_timing_report(scenarios, tmp_path, capsys):  # noqa: F811
    out = tmp_path / "o"
    code = main(["run", str(scenarios / "good.toml"), "--out", str(out), "-q", "--real-time"])
    assert code == 0
    assert "real time:" in capsys.readouterr().out
    meta = json.loads((out / "loop.json").read_text())
    rt = meta["real_time"]
    assert rt["samples"] == meta["samples"] == 300
    assert rt["period_us"] == meta["step_size"] * 1e6
    assert 0 <= rt["late_samples"] <= rt["samples"]
    lat = rt["lateness_us"]
    assert 0 <= lat["p50"] <= lat["p99"] <= lat["p999"] <= lat["max"]
    assert (rt["late_samples"] == 0) == (lat["max"] <= rt["period_us"])
    assert rt["late_burst_max"] <= rt["late_samples"]


def test_real_time_refuses_the_fast_engine(scenarios, capsys):  # noqa: F811
    from cosim.cli import add_run_parser
    import argparse
    parser = argparse.ArgumentParser()
    add_run_parser(parser.add_subparsers(dest="c"), engines={"fmu": None, "fast": None})
    args = parser.parse_args(["run", str(scenarios / "good.toml"), "--real-time", "--engine", "fast",
                              "--no-write"])
    assert args.func(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--real-time paces the master's steps: use --engine fmu" in err[0]
