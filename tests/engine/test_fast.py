"""The fast engine gives the FMU path's samples: every scenario in scenarios/, every rig effect,
every controller mode, Jacobi order, output timing overrides, a DAQ recording as the source; and it
falls back to the master for FMUs that are not the project's."""
import copy
import os
import signal
from pathlib import Path

import numpy as np
import pytest

from tests.cosim.fixtures.cosim_fixtures import LOOP_WIRING

from cosim import Interrupted, Scenario, run
from cosim.check import files_to_check
from engine import fast
from engine.engines import run_with
from fmus.pmp_model.recording import write_csv

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"
TOL = 1e-12
# The FMU side of the all-scenarios check costs about 0.2 s of wall time per simulated second:
# runs are cut to this length (it still covers the disturbance step at 0.25 s, the drift ramp,
# the first period of every 10-100 Hz reference and all of Table 1's 100 Hz run). The full
# durations agree as well: PMP_FULL_DURATIONS=1 runs them whole (docs/scale.md gives the figure).
CUT = float("inf") if os.environ.get("PMP_FULL_DURATIONS") == "1" else 0.3


def _same(a, b):
    assert a.names == b.names
    assert a.data.shape == b.data.shape
    return float(np.max(np.abs(a.data - b.data))) if a.data.size else 0.0


def test_every_scenario_gives_the_fmu_samples(fmu_dir):
    checked, skipped, worst = [], [], 0.0
    for path, kind in files_to_check(SCENARIOS):
        if kind != "scenario":
            continue
        sc = Scenario.load(path, build_dir=fmu_dir)
        why = fast.unsupported(sc)
        if why is not None:  # the rig bridge, or a DAQ recording that is not here to play
            skipped.append((path, why))
            continue
        sc = sc.with_duration(min(sc.duration, CUT))
        d = _same(fast.run(sc), run(sc, progress=False))
        worst = max(worst, d)
        assert d <= TOL, f"{path}: max |fast - fmu| = {d:g}"
        checked.append(path)
    print(f"{len(checked)} scenarios (runs cut to {CUT:g} s): max |fast - fmu| = {worst:.3g}")
    assert len(checked) >= 82 and worst <= TOL
    assert all("PmpBridge" in why or "recording" in why for _, why in skipped), skipped


RIG = {"noise_std": 0.02, "noise_seed": 7, "adc_lsb": 0.005, "y_min": -1.0, "y_max": 30.0,
       "u_min": 0.0, "u_max": 40.0, "gain_drift": 0.1, "gain_drift_time": 0.02,
       "disturbance": 0.5, "disturbance_time": 0.01, "creep_gain": 0.05, "creep_tau": 0.01,
       # the extended plant's parts too (docs/model.md)
       "d2": 0.003, "fp1": 4000.0, "delay": 1, "creep_gain2": 0.02, "creep_tau2": 0.004}


# the controller's inverse creep (docs/model.md, "Creep compensation") on the plant's modes
CREEP = {k: v for k, v in RIG.items() if k.startswith("creep_")}


def _closed_loop(mode, algorithm="gauss-seidel", timing=""):
    plant = "\n".join(f"{k} = {v!r}" for k, v in RIG.items())
    creep = "\n".join(f"{k} = {v!r}" for k, v in CREEP.items())
    return f"""duration = 0.04
algorithm = "{algorithm}"
[[fmu]]
name = "controller"
path = "PmpController.fmu"
[fmu.parameters]
mode = {mode}
kp = 0.3
ki = 3000.0
kd = 1e-6
mu = 5.0
{creep}
[[fmu]]
name = "plant"
path = "PmpPlant.fmu"
{timing}
[fmu.parameters]
{plant}
{LOOP_WIRING}[reference]
kind = "triangle"
amplitude = 18.0
frequency = 50.0
to = "controller.r"
"""


@pytest.mark.parametrize("mode", range(6))
def test_every_mode_with_every_rig_effect(fmu_dir, mode):
    sc = Scenario.from_text(_closed_loop(mode), build_dir=fmu_dir)
    a, b = fast.run(sc), run(sc, progress=False)
    assert _same(a, b) <= TOL
    y = a.signals["plant.y"]
    assert np.ptp(y) > 1.0 and y.max() <= 30.0 + 0.02 * 6  # it moved, within the travel limit + noise
    assert a.metadata["engine"] == "fast" and a.metadata["alignment"] == b.metadata["alignment"]


def test_jacobi_order_and_output_timing_follow_the_plan(fmu_dir):
    for text in (_closed_loop(3, "jacobi"),
                 _closed_loop(1, timing='output_timing = { w = "state" }')):
        sc = Scenario.from_text(text, build_dir=fmu_dir)
        assert _same(fast.run(sc), run(sc, progress=False)) <= TOL


def test_a_daq_recording_drives_the_plant(fmu_dir, tmp_path):
    t = np.arange(300) * 1e-4
    write_csv(tmp_path / "rec.csv", t, 10 + 8 * np.sin(2 * np.pi * 40 * t), np.cos(t))
    sc = Scenario.from_text(f"""duration = 0.035
[[fmu]]
name = "daq"
path = "PmpDaq.fmu"
[fmu.parameters]
file = "{tmp_path / 'rec.csv'}"
[[fmu]]
name = "plant"
path = "PmpPlant.fmu"
[[connection]]
from = "daq.u"
to = "plant.u"
""", build_dir=fmu_dir)  # longer than the data: the last sample is held
    a, b = fast.run(sc), run(sc, progress=False)
    assert _same(a, b) <= TOL and a.signals["daq.end_of_data"][-1] == 1.0


def test_metrics_only_records_what_the_bounds_need_with_the_same_figures(fmu_dir):
    sc = Scenario.load(SCENARIOS / "tracking" / "sine_100hz_ibw_mrac.toml", build_dir=fmu_dir)
    full, lean = fast.run(sc), fast.run(sc, record="metrics")
    assert set(lean.names) == {"r", "plant.y"} and len(full.names) > 5
    assert lean.metrics() == full.metrics() and lean.check() == full.check()


def test_bad_parameter_names_the_fmu_and_value(fmu_dir):
    sc = Scenario.load(SCENARIOS / "tracking" / "sine_100hz_icc.toml", build_dir=fmu_dir)
    with pytest.raises(ValueError, match=r"plant \(PmpPlant\): parameter beta = 0\.1"):
        fast.run(sc.with_parameters({"plant.beta": 0.1}))


def test_other_fmus_fall_back_to_the_master_with_one_notice(fmu_dir, fmus, capsys):
    sc = Scenario.from_text(f"""duration = 0.01
[[fmu]]
name = "controller"
path = "PmpController.fmu"
[[fmu]]
name = "plant"
path = "{fmus['cosim_fx_plant']}"
[[connection]]
from = "controller.u"
to = "plant.u"
[[connection]]
from = "plant.y"
to = "controller.y"
[reference]
kind = "sine"
amplitude = 1.0
frequency = 100.0
to = "controller.r"
""", build_dir=fmu_dir)
    assert "CosimFxPlant" in fast.unsupported(sc)
    res, used = run_with(sc, "fast")
    res2, used2 = run_with(sc, "fast")
    assert used == used2 == "fmu" and res.n == 100
    err = capsys.readouterr().err
    assert err.count("running it with --engine fmu") == 1 and err.count("\n") == 1


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_stops_the_run_between_chunks_with_the_samples_so_far(fmu_dir, monkeypatch, signum):
    sc = Scenario.load(SCENARIOS / "tracking" / "sine_100hz_icc.toml", build_dir=fmu_dir)
    sc = sc.with_duration(0.1)
    whole = fast.run(sc)
    real = fast._prepare

    def prepare(sc, record, feed=None):  # the layout's loop, signalling this process after 3 chunks
        lay, args, buf, rec_sc, fmus = real(sc, record, feed)
        lay, inner, calls = copy.copy(lay), lay.loop, []

        def loop(buf, k0, k1, *a):
            out = inner(buf, k0, k1, *a)
            calls.append(k1)
            if len(calls) == 3:
                os.kill(os.getpid(), signum)
            return out
        lay.loop = loop
        return lay, args, buf, rec_sc, fmus

    monkeypatch.setattr(fast, "_prepare", prepare)
    monkeypatch.setattr(fast.loopgen, "CHUNK", 100)
    before = signal.getsignal(signum)
    with pytest.raises(Interrupted) as got:
        fast.run(sc)
    e, res = got.value, got.value.result
    assert e.exit_code == 128 + signum and "300 of 1000 samples recorded" in str(e)
    assert not res.complete and res.n == 300 and res.metadata["stopped"] == e.signame
    assert np.array_equal(res.data, whole.data[:300])
    assert signal.getsignal(signum) == before  # the trap is lifted
