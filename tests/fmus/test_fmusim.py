"""The FMUs in a C host (issue 9.2, 9.4): fmusim runs PmpPlant, PmpController in every mode and
PmpDaq; every run exits 0 (no crash at unload) and the results equal fmpy's to 1e-9, every row."""
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fmpy import simulate_fmu

from fmus.pmp_model import DT, MODES
from tests.fmus import fmusim as host

T = 0.05  # s: 500 samples
RUNS = 20


def grid(n=int(round(T / DT))):
    return np.arange(n + 1) * DT


def plant_input(tmp_path):
    t = grid()
    return host.write_csv(tmp_path / "u.csv", {"time": t, "u": 60 + 50 * np.sin(2 * np.pi * 100 * t)})


def controller_input(tmp_path):
    t = grid()
    r = 10 + 8 * np.sin(2 * np.pi * 100 * t)
    return host.write_csv(tmp_path / "ry.csv", {"time": t, "r": r, "y": 0.95 * r - 0.2,
                                                "r_next": 10 + 8 * np.sin(2 * np.pi * 100 * (t + DT))})


def recording(tmp_path):
    t = grid(2 * int(round(T / DT)))
    return host.write_csv(tmp_path / "rec.csv", {"t": t, "u": 50 + 40 * np.sin(2 * np.pi * 5 * t),
                                                 "y": 20 + 15 * np.sin(2 * np.pi * 5 * t - 0.3)})


def fmpy_run(fmu, outputs, input_csv=None, start_values=None):
    signals = None if input_csv is None else np.genfromtxt(input_csv, delimiter=",", names=True)
    res = simulate_fmu(str(fmu), stop_time=T, output_interval=DT, input=signals,
                       start_values=start_values or {}, output=outputs)
    return {n: res[n] for n in ["time"] + outputs}


def assert_equal_runs(c_host, py_host, outputs):
    assert len(c_host["time"]) == len(py_host["time"]) == int(round(T / DT)) + 1
    assert np.max(np.abs(c_host["time"] - py_host["time"])) < 1e-12
    for name in outputs:
        diff = np.max(np.abs(c_host[name] - py_host[name]))
        assert diff <= 1e-9, f"{name}: fmusim - fmpy = {diff:.3g}"


def test_plant_in_fmusim_equals_fmpy(fmusim, fmu_dir, tmp_path):
    u = plant_input(tmp_path)
    rc, rows, log = host.run(fmusim, fmu_dir / "PmpPlant.fmu", tmp_path / "out.csv", T, u)
    assert rc == 0, log
    assert_equal_runs(rows, fmpy_run(fmu_dir / "PmpPlant.fmu", ["y", "w"], u), ["y", "w"])
    assert np.ptp(rows["y"]) > 10  # the platform moved


@pytest.mark.parametrize("mode", sorted(MODES.values()))
def test_controller_in_every_mode_in_fmusim_equals_fmpy(fmusim, fmu_dir, tmp_path, mode):
    ry = controller_input(tmp_path)
    outputs = ["u", "ym", "kc", "e"]
    rc, rows, log = host.run(fmusim, fmu_dir / "PmpController.fmu", tmp_path / "out.csv", T, ry,
                             start_values={"mode": mode})
    assert rc == 0, log
    assert_equal_runs(rows, fmpy_run(fmu_dir / "PmpController.fmu", outputs, ry, {"mode": mode}),
                      outputs)
    assert np.ptp(rows["u"]) > 1  # it ran every step (the controller used to stop after two)


def test_daq_in_fmusim_equals_fmpy(fmusim, fmu_dir, tmp_path):
    rec = recording(tmp_path)
    params = {"file": str(rec)}
    rc, rows, log = host.run(fmusim, fmu_dir / "PmpDaq.fmu", tmp_path / "out.csv", T,
                             start_values=params)
    assert rc == 0, log
    outputs = ["u", "y", "t_data"]
    assert_equal_runs(rows, fmpy_run(fmu_dir / "PmpDaq.fmu", outputs, None, params), outputs)
    assert rows["t_data"][-1] == pytest.approx(T, abs=1e-12)


@pytest.mark.parametrize("name", ["PmpPlant", "PmpController", "PmpDaq"])
def test_every_run_in_fmusim_exits_0(fmusim, fmu_dir, tmp_path, name):
    """pythonfmu 0.7.0 crashed its C host at unload in about one run in four (docs/fmi-hosts.md)."""
    start = {"file": str(recording(tmp_path))} if name == "PmpDaq" else {}
    codes = host.exit_codes(fmusim, fmu_dir / f"{name}.fmu", tmp_path, 10 * DT, RUNS, start)
    assert codes == [0] * RUNS


def readme_recipe():
    text = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    block = text.split("<!-- recipe: fmusim -->", 1)[1].split("```sh\n", 1)[1]
    return block.split("```", 1)[0]


def test_readme_recipe_runs_as_written_in_fmusim(fmusim, tmp_path):
    """README, "Using the FMUs in another FMI tool": the shell lines, verbatim, with the venv's
    bin and fmusim's folder on PATH as the text says."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "LD_PRELOAD", "PMP_"))}
    env["PATH"] = os.pathsep.join([str(Path(sys.executable).parent), str(fmusim.parent), env["PATH"]])
    proc = subprocess.run(["bash", "-e", "-c", readme_recipe()], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    plant = host.read_csv(tmp_path / "plant.csv")
    assert len(plant["time"]) == 10001 and plant["y"].max() > 50  # 120 V at 0.5 s
    ctl = host.read_csv(tmp_path / "controller.csv")
    assert len(ctl["time"]) == 1001
    assert ctl["u"][-1] - ctl["u"][1] > 0.1  # the baked PID gains act on the 1 um error
