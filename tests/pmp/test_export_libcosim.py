"""The exported loop in DNV's libcosim (libcosimpy): loop.ssp, OspSystemStructure.xml and Loop.fmu
of each topology (tracking in all six controller modes, the DAQ identification form, a robustness
scenario with parameters set), each against `pmp run` of the same scenario in Jacobi order on
every row: plant.y (a state output) on the same row and exactly, every other output on its
documented row (docs/export.md, "libcosim"). 0.02 s of each scenario: 200 steps."""
import numpy as np
import pytest

from cosim import Scenario, run
from fmus.pmp_model.recording import write_csv
from pmp.export import jacobi, loop_of, write

from . import libcosim_host as lc

DURATION = 0.02
MODES = ("icc", "ibw_pid", "ipi_pid", "ibw_mrac", "rdi_pid", "rdi_mrac")
FORMATS = ("loop.ssp", "OspSystemStructure.xml", "Loop.fmu")
# Loop.fmu: fmpy's container copies its connections at fmi2ExitInitializationMode BEFORE the
# components leave initialisation; the FMUs publish their outputs in initialisation mode already
# (pmp_fmi_glue.publish_initial), so its controller's first step sees y[0] as every host does.
DAQ = '''name = "daq_libcosim"
duration = {duration}
[[fmu]]
name = "daq"
path = "{fmu}"
[fmu.parameters]
file = "{data}"
'''


def _export(sc, folder):
    """The loop of `sc` in each format into `folder` (one reference FMU for all three)."""
    loop = loop_of(sc, folder)
    paths = {}
    for name in FORMATS:
        out = folder / ("osp" if name.endswith(".xml") else "") / name
        out.parent.mkdir(exist_ok=True)
        paths[name] = write(loop, out)
    return paths


def _case(sc, tmp):
    """(scenario, pmp run, exported paths, {format: libcosim's rows}): the three formats run in
    one libcosim process of their own (libcosim_host.run_apart)."""
    paths = _export(sc, tmp)
    rows = lc.run_apart([paths[f] for f in FORMATS], sc.n_steps, sc.step_size)
    return sc, run(jacobi(sc)), paths, dict(zip(FORMATS, rows))


@pytest.fixture(scope="module", params=MODES)
def tracking(request, fmu_dir, tmp_path_factory):
    sc = Scenario.load(f"scenarios/tracking/sine_100hz_{request.param}.toml",
                       build_dir=fmu_dir).with_duration(DURATION)
    return _case(sc, tmp_path_factory.mktemp(request.param))


@pytest.fixture(scope="module")
def robustness(fmu_dir, tmp_path_factory):
    """Gain drift with its parameters set: d rises 10 % over 20 ms, a 0.3 um step disturbance."""
    sc = Scenario.load("scenarios/robustness/drift_ibw_pid.toml", build_dir=fmu_dir)
    sc = sc.with_duration(DURATION).with_parameters(
        {"plant.gain_drift_time": DURATION, "plant.disturbance": 0.3,
         "plant.disturbance_time": 0.01})
    return _case(sc, tmp_path_factory.mktemp("robustness"))


@pytest.fixture(scope="module")
def daq(fmu_dir, tmp_path_factory):
    """PmpDaq streaming a recording: its `file` is a String parameter in every format."""
    tmp = tmp_path_factory.mktemp("daq")
    t = np.arange(400) * 1e-4
    write_csv(tmp / "rec.csv", t, 18 + 18 * np.sin(2 * np.pi * 50 * t), 20 * np.cos(t * 300))
    path = tmp / "daq.toml"
    path.write_text(DAQ.format(duration=DURATION, fmu=fmu_dir / "PmpDaq.fmu",
                               data=tmp / "rec.csv"))
    return _case(Scenario.load(path), tmp)


def _host(case, fmt):
    sc, res, _, rows = case
    return lc.differences(rows[fmt], res, sc)


@pytest.mark.parametrize("fmt", FORMATS[:2])
def test_tracking_ssp_and_osp_equal_pmp_run_on_every_row(tracking, fmt):
    diff = _host(tracking, fmt)
    assert {"plant.y", "plant.w", "controller.u", "controller.e", "reference_source.r"} <= set(diff)
    assert diff == {k: 0.0 for k in diff}


def _loop_fmu(case):
    """Loop.fmu against pmp run: {signal: difference}. The container copies its connections
    before its components leave initialisation; the FMUs publish their outputs there already
    (fmus/wrappers/pmp_fmi_glue.publish_initial), so its first step sees y[0] as the master does."""
    sc, res, _, rows = case
    host = rows["Loop.fmu"]
    assert res.signals["controller.e"][0] == res.signals["r"][0] - res.signals["plant.y"][0] != 0
    return sc, lc.differences(host, res, sc)


def _pid(sc):
    return sc.fmu("controller").parameters["mode"] in (1, 2, 4)


def test_tracking_loop_fmu_equals_pmp_run_on_every_row(tracking):
    sc, diff = _loop_fmu(tracking)
    # (the inverse PI's modes: 4e-14 um, rounding where the container's copy of the start values
    # meets the operators' first step; every other mode: 0)
    assert "plant.y" in diff and max(diff.values()) <= 1e-12, diff


@pytest.mark.parametrize("fmt", FORMATS[:2])
def test_robustness_with_parameters_set_equals_pmp_run(robustness, fmt):
    sc, res, _, _ = robustness
    assert np.ptp(res.signals["plant.y"]) > 1.0
    diff = _host(robustness, fmt)
    assert diff == {k: 0.0 for k in diff}


def test_robustness_loop_fmu_equals_pmp_run_on_every_row(robustness):
    sc, diff = _loop_fmu(robustness)
    assert _pid(sc) and "plant.y" in diff and max(diff.values()) <= 1e-12, diff


@pytest.mark.parametrize("fmt", FORMATS)
def test_the_daq_form_streams_its_file_in_every_format(daq, fmt):
    sc, res, _, _ = daq
    diff = _host(daq, fmt)
    assert {"daq.u", "daq.y", "daq.t_data"} <= set(diff)
    assert diff == {k: 0.0 for k in diff}
    assert np.ptp(res.signals["daq.u"]) > 30  # the recording, not the FMU's zeros
