"""`pmp export`: the closed loop as one container FMU and as an SSP 1.0 package, each run in fmpy and
in fmusim (FMU) or the master and fmpy's simulate_ssp (SSP), against `pmp run` with
algorithm = "jacobi" (docs/export.md)."""
import csv
import dataclasses
import json
import subprocess
import sys
import zipfile

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.ssp.simulation import simulate_ssp
from fmpy.ssp.ssd import read_ssd

from cosim import Result, Scenario, run
from pmp.cli import main
from pmp.export import REFERENCE_INSTANCE, jacobi

SCENARIO = "scenarios/tracking/sine_100hz_ibw_mrac.toml"  # 0.06 s, noise on: every bit counts
TOL = 1e-9


@pytest.fixture(scope="module")
def scenario(fmu_dir):
    return Scenario.load(SCENARIO, build_dir=fmu_dir)


@pytest.fixture(scope="module")
def master_jacobi(scenario):
    return run(jacobi(scenario))


@pytest.fixture(scope="module")
def exported(fmu_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("export")
    for name in ("Loop.fmu", "loop.ssp"):
        assert main(["export", SCENARIO, "-o", str(out / name), "--build-dir", str(fmu_dir)]) == 0
    return out


def _read_csv(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    return {name: np.array([float(r[i]) for r in rows[1:]]) for i, name in enumerate(rows[0])}


def _same_samples(host_y, host_u, res, n):
    """Host row j is the container's outputs after j steps (row 0: after initialisation):
    plant.y, a state output, is the master's sample j; controller.u, computed from the inputs of
    step j - 1 (feedthrough), is the master's sample j - 1."""
    y, u = res.signals["plant.y"], res.signals["controller.u"]
    assert len(host_y) == n + 1
    return (float(np.max(np.abs(host_y[:n] - y[:n]))),
            float(np.max(np.abs(host_u[1:n + 1] - u[:n]))))


def test_container_fmu_in_fmpy_equals_the_jacobi_run(exported, scenario, master_jacobi):
    n, h = scenario.n_steps, scenario.step_size
    r = simulate_fmu(str(exported / "Loop.fmu"), stop_time=scenario.duration, output_interval=h,
                     output=["plant.y", "controller.u", f"{REFERENCE_INSTANCE}.r"])
    dy, du = _same_samples(r["plant.y"], r["controller.u"], master_jacobi, n)
    assert dy <= TOL and du <= TOL
    assert np.ptp(r["plant.y"]) > 30  # the loop tracks the 36 um peak-to-peak sine
    assert np.array_equal(r[f"{REFERENCE_INSTANCE}.r"][:n], master_jacobi.signals[scenario.reference.name][:n])


def test_container_fmu_in_fmusim_equals_the_jacobi_run(exported, scenario, master_jacobi, fmusim,
                                                       host_env, tmp_path):
    out = tmp_path / "loop.csv"
    proc = subprocess.run([str(fmusim), "--interface-type", "cs", "--stop-time",
                           repr(scenario.duration), "--output-interval", repr(scenario.step_size),
                           "--output-file", str(out), str(exported / "Loop.fmu")],
                          env=host_env, capture_output=True, text=True, timeout=300)
    data = _read_csv(out)
    dy, du = _same_samples(data["plant.y"], data["controller.u"], master_jacobi,
                           scenario.n_steps)
    assert dy <= TOL and du <= TOL
    assert proc.returncode == 0, proc.stderr[-2000:]


def test_ssp_validates_and_runs_through_the_master(exported, master_jacobi, tmp_path):
    ssd = read_ssd(str(exported / "loop.ssp"), validate=True)  # SSP 1.0 schema shipped by fmpy
    names = [e.name for e in ssd.system.elements]
    assert names == [REFERENCE_INSTANCE, "controller", "plant"]
    params = {p.name: p.value for p in ssd.system.parameterBindings[0].parameterValues[0].parameters}
    assert params["controller.mode"] == "3" and float(params["plant.noise_std"]) == 0.01
    assert main(["run", str(exported / "loop.ssp"), "-o", str(tmp_path), "-q"]) == 0
    res = Result.load(next(tmp_path.glob("*.json")))
    n = len(master_jacobi.signals["plant.y"])
    assert len(res.signals["plant.y"]) == n
    assert np.max(np.abs(res.signals["plant.y"] - master_jacobi.signals["plant.y"])) <= TOL


def test_simulate_ssp_runs_to_the_end(exported, scenario, master_jacobi):
    """fmpy's SSP master: Jacobi, connectors start at 0, time accumulated by addition, row j
    labelled t_j holds the outputs after step j (the master's sample j + 1)."""
    path = str(exported / "loop.ssp")
    pset = read_ssd(path).system.parameterBindings[0].parameterValues[0]
    r = simulate_ssp(path, stop_time=scenario.duration, step_size=scenario.step_size,
                     parameter_set=pset)
    n = scenario.n_steps
    assert len(r) in (n, n + 1)  # t += h may fall short of the stop time: one more step
    assert r["time"][n - 1] == pytest.approx((n - 1) * scenario.step_size, abs=1e-12)
    y = master_jacobi.signals["plant.y"]
    assert np.max(np.abs(r["plant.y"][:n - 1] - y[1:n])) <= TOL


def test_jacobi_costs_tracking_at_100_hz(scenario, master_jacobi):
    """The one-sample delay of Jacobi (the plant gets u[k-1]) on the 100 Hz sine: docs/export.md."""
    gs = run(dataclasses.replace(scenario, algorithm="gauss-seidel")).metrics("plant.y")
    jac = master_jacobi.metrics("plant.y")
    assert jac.rms_um > 1.2 * gs.rms_um and jac.max_percent > 1.4 * gs.max_percent


def test_export_refuses_an_unknown_suffix_before_building(tmp_path, capsys):
    assert main(["export", SCENARIO, "-o", str(tmp_path / "loop.zip"),
                 "--build-dir", str(tmp_path / "fmus")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and ".fmu" in err and ".ssp" in err
    assert not (tmp_path / "loop.zip").exists() and not (tmp_path / "fmus").exists()


def test_a_fresh_process_exports_into_a_new_folder_with_the_fmus_built(fmu_dir, tmp_path):
    """The FMUs already built, nothing puts the glue on sys.path but the export itself (this
    process's fixtures did); the missing folders of -o are made; no part file is left."""
    out = tmp_path / "new" / "Loop.fmu"
    proc = subprocess.run([sys.executable, "-m", "pmp.cli", "export", SCENARIO, "-o", str(out),
                           "--duration", "0.002", "--build-dir", str(fmu_dir)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert [p.name for p in out.parent.iterdir()] == ["Loop.fmu"]
    assert float(read_model_description(str(out)).defaultExperiment.stopTime) == 0.002


def test_duration_sets_the_experiment_and_the_reference_samples(fmu_dir, tmp_path):
    out = tmp_path / "Short.fmu"
    assert main(["export", SCENARIO, "-o", str(out), "--duration", "0.01",
                 "--build-dir", str(fmu_dir)]) == 0
    md = read_model_description(str(out))
    assert float(md.defaultExperiment.stopTime) == 0.01
    with zipfile.ZipFile(out) as z:
        assert json.loads(z.read("resources/container.json"))["fixedStepSize"] == 1e-4
        name = "resources/PmpReference/resources/reference.txt"
        lines = z.read(name).decode().split()
    assert float(lines[0]) == 1e-4 and len(lines) == 1 + 101  # the step, then r[0..N]


def test_info_on_the_exported_loop(exported, scenario, capsys):
    """The container's variables are `<instance>.<variable>`, start values = the scenario's."""
    assert main(["info", str(exported / "Loop.fmu")]) == 0
    out = capsys.readouterr().out
    assert "controller.modes: 0 icc, 1 ibw_pid, 2 ipi_pid, 3 ibw_mrac (start)" in out
    mu = next(line.split() for line in out.splitlines() if line.startswith("controller.mu "))
    assert float(mu[4]) == pytest.approx(scenario.fmu("controller").parameters["mu"], rel=1e-9)
    assert "(ibw_mrac)" not in out  # mu is given: the scenario's mode has feedback


def test_osp_system_structure_with_the_fmus_beside_it(fmu_dir, tmp_path, capsys):
    """`-o DIR/OspSystemStructure.xml`: libcosim's own format; the FMUs are written into DIR
    (run in libcosim: tests/pmp/test_export_libcosim.py). Another .xml name is refused."""
    out = tmp_path / "osp" / "OspSystemStructure.xml"
    assert main(["export", SCENARIO, "-o", str(out), "--duration", "0.002",
                 "--build-dir", str(fmu_dir)]) == 0
    assert sorted(p.name for p in out.parent.iterdir()) == [
        "OspSystemStructure.xml", "PmpController.fmu", "PmpPlant.fmu", "PmpReference.fmu"]
    ns = {"o": "http://opensimulationplatform.com/MSMI/OSPSystemStructure"}
    from xml.etree import ElementTree as ET
    root = ET.parse(out).getroot()
    assert root.get("version") == "0.1" and root.find("o:BaseStepSize", ns).text == "0.0001"
    assert float(root.find("o:EndTime", ns).text) == 0.002
    sims = {s.get("name"): s.get("source") for s in root.iterfind("o:Simulators/o:Simulator", ns)}
    assert sims == {REFERENCE_INSTANCE: "PmpReference.fmu", "controller": "PmpController.fmu",
                    "plant": "PmpPlant.fmu"}
    mode = root.find("o:Simulators/o:Simulator[@name='controller']/o:InitialValues/"
                     "o:InitialValue[@variable='mode']/o:Integer", ns)
    assert mode.get("value") == "3"
    ends = [[(v.get("simulator"), v.get("name")) for v in c]
            for c in root.iterfind("o:Connections/o:VariableConnection", ns)]
    assert [("plant", "y"), ("controller", "y")] in ends and len(ends) == 4
    capsys.readouterr()
    assert main(["export", SCENARIO, "-o", str(tmp_path / "system.xml"),
                 "--build-dir", str(fmu_dir)]) == 2
    assert "OspSystemStructure.xml" in capsys.readouterr().err
