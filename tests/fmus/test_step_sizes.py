"""Communication steps as hosts compute them (issue 9.1): h = t_next - t, a whole number of
samples within 1e-9 relative; the controller takes exactly one sample per step."""
import csv

import numpy as np
import pytest
from fmpy import simulate_fmu
from fmpy.fmi1 import FMICallException

from fmus.pmp_model import DT, Controller, RBWPlant

N = 500  # 50 ms at 10 kHz


def host_steps(n, dt=DT, t0=0.0):
    """(t, h) as fmpy's simulate_fmu and fmusim step: t_k = t0 + k*dt, h = t_{k+1} - t_k."""
    t = t0 + np.arange(n + 1) * dt
    return list(zip(t[:-1], np.diff(t)))


def test_host_steps_are_not_exactly_dt():
    # the regression this file guards: most h = t_next - t differ from DT in the last bits
    assert sum(h != DT for _, h in host_steps(N)) > N // 2


def test_controller_takes_every_host_step_and_equals_the_core(fmu_dir, open_fmu):
    f = open_fmu(fmu_dir / "PmpController.fmu").init(mode=1, kp=0.3, ki=200.0, kd=0.0)
    core = Controller.from_parameters(mode=1, kp=0.3, ki=200.0, kd=0.0)
    for k, (t, h) in enumerate(host_steps(N, t0=1000.0)):
        r = 10.0 + 5.0 * np.sin(2 * np.pi * 100 * k * DT)
        f.set(r=r, y=0.9 * r, r_next=r)
        f.s.doStep(t, h)
        assert f.get("u")[0] == core.step(r, 0.9 * r, r)


def test_controller_refuses_two_samples_per_step_and_says_why(fmu_dir, open_fmu):
    f = open_fmu(fmu_dir / "PmpController.fmu").init()
    with pytest.raises(FMICallException):
        f.s.doStep(0.0, 2 * DT)
    text = " ".join(m for _, m in f.messages)
    assert "2 samples" in text and "exactly one sample" in text


@pytest.mark.parametrize("h", [DT * (1 + 2e-9), DT * 0.5, DT * 1.5, 0.0, -DT, float("nan"),
                               float("inf"), 1e308])
def test_steps_off_a_whole_number_of_samples_are_refused(fmu_dir, open_fmu, h):
    f = open_fmu(fmu_dir / "PmpPlant.fmu").init()
    with pytest.raises(FMICallException):
        f.s.doStep(0.0, h)
    assert "whole number" in " ".join(m for _, m in f.messages)


def test_plant_takes_host_multiples_within_1e9(fmu_dir, open_fmu):
    f = open_fmu(fmu_dir / "PmpPlant.fmu").init()
    core = RBWPlant()
    t = 0.0
    for n in (1, 3, 7, 2):
        h = n * DT * (1 - 5e-10)  # within the tolerance, and not exactly n*DT
        f.set(u=40.0)
        f.s.doStep(t, h)
        t += h
        for _ in range(n):
            core.step(40.0)
        assert f.get("y")[0] == core.output()


def test_daq_takes_host_steps(fmu_dir, open_fmu, tmp_path):
    rec = tmp_path / "rec.csv"
    with open(rec, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", "u", "y"])
        for k in range(N + 1):
            w.writerow([k * DT, k * 0.1, k * 0.2])
    f = open_fmu(fmu_dir / "PmpDaq.fmu")
    f.s.setupExperiment(startTime=0.0)
    f.s.enterInitializationMode()
    f.s.setString([f.vr["file"]], [str(rec)])
    f.s.exitInitializationMode()
    for t, h in host_steps(N):
        f.s.doStep(t, h)
    assert f.get("u", "y") == pytest.approx([N * 0.1, N * 0.2], rel=1e-12)


def test_simulate_fmu_runs_the_controller_to_the_end(fmu_dir):
    res = simulate_fmu(str(fmu_dir / "PmpController.fmu"), stop_time=N * DT, output_interval=DT,
                       start_values={"mode": 1, "kp": 0.3})
    assert len(res) == N + 1 and res["time"][-1] == pytest.approx(N * DT, rel=1e-12)
