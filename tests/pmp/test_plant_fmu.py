"""A plant of its own in the virtual platform's place: other variable names (--signals), the
rig through PmpBridge.fmu (--bridge), and every refusal in one line before any run."""
import numpy as np
import pytest

from cosim import Scenario
from cosim.references import Chirp, Sine
from fmus.pmp_model import Controller
from fmus.pmp_model.recording import load_recording
from pmp import stage_pipeline
from pmp.cli import main
from pmp.paper import SCENARIOS
from pmp.plant_fmu import PlantFMU
from pmp.stage_pipeline import record_on
from tests.rig.conftest import RigProcess, free_port

SHORT = {"sine_1hz": (Sine(amplitude=18.0, frequency=1.0), 0.2),
         "sweep_1_100hz": (Chirp(amplitude=18.0, frequency=1.0, frequency_end=100.0,
                                 duration=5.0), 0.2)}


def recorded(path):
    rec = load_recording(path)
    return rec.u, rec.y


def test_other_names_are_wired_where_u_and_y_were(fmu_dir, tmp_path, monkeypatch):
    # PmpController as a "plant": input r, output ym = km Gm{r} (eq. 14), a linear stage
    ctrl = PlantFMU.open(fmu_dir / "PmpController.fmu", {"u": "r", "y": "ym"})
    sc = ctrl.swap(Scenario.load(SCENARIOS / "tracking" / "sine_100hz_ibw_pid.toml",
                                 build_dir=fmu_dir))
    wires = {(c.source, c.target) for c in sc.connections}
    assert wires == {("plant.ym", "controller.y"), ("controller.u", "plant.r")}
    assert sc.fmu("plant").parameters == {}  # the experiments' 10 nm noise is not the plant's
    assert sc.expect[0].actual == "plant.ym"
    monkeypatch.setattr(stage_pipeline, "STAGE_EXCITATIONS", SHORT)
    u, y = recorded(record_on(ctrl, tmp_path)[0])
    core = Controller.from_parameters()
    want = [(core.step(r, 0.0, 0.0), core.ym)[1] for r in u]  # y, r_next unconnected: 0
    assert np.max(np.abs(y - want)) < 1e-12 and np.ptp(y) > 1.0


def test_a_perturbation_the_plant_lacks_is_named(fmu_dir):
    bridge = PlantFMU.bridge("127.0.0.1:9", fmu_dir)
    drift = Scenario.load(SCENARIOS / "robustness" / "drift_icc.toml", build_dir=fmu_dir)
    assert bridge.lacks(drift) == ["gain_drift", "gain_drift_time"]
    # the comparison skips such a run without starting it, and says so once per cause
    from pmp.paper import Comparison
    cmp = Comparison(fmu_dir, platform=bridge)
    for c in ("icc", "rdi_pid"):
        assert cmp._run(f"robustness/drift_{c}.toml")[1] is None
    assert cmp.table_text(paper={}).splitlines()[-1] == (
        "skipped robustness_drift_icc, robustness_drift_rdi_pid: the rig at 127.0.0.1:9 has no "
        "parameter gain_drift, gain_drift_time")
    plant = PlantFMU.open(fmu_dir / "PmpPlant.fmu")
    assert plant.lacks(drift) == []
    assert plant.swap(drift).fmu("plant").parameters == {"gain_drift": 0.1, "gain_drift_time": 0.5}
    noise = Scenario.load(SCENARIOS / "robustness" / "noise_icc.toml", build_dir=fmu_dir)
    assert plant.swap(noise).fmu("plant").parameters == {"noise_std": 0.05, "noise_seed": 2}
    # --set: the plant's own values, in every run; a perturbation goes over them
    given = PlantFMU.open(fmu_dir / "PmpPlant.fmu", parameters={"d": 1.15, "noise_seed": 7})
    assert given.swap(noise).fmu("plant").parameters == {"d": 1.15, "noise_std": 0.05, "noise_seed": 2}
    assert given.recording_scenario("sine_1hz", *SHORT["sine_1hz"]).fmu("plant").parameters == {
        "d": 1.15, "noise_seed": 7}


def test_the_bridge_records_what_the_plant_fmu_records(fmu_dir, tmp_path, monkeypatch):
    stage = {"d": 1.15, "fn": 1300.0, "noise_std": 0.006, "noise_seed": 3}
    monkeypatch.setattr(stage_pipeline, "STAGE_EXCITATIONS", SHORT)
    rig = RigProcess(tmp_path, "--backend", "sim", *[a for k, v in stage.items()
                                                     for a in ("--set", f"{k}={v}")])
    try:
        over_bridge = record_on(PlantFMU.bridge(f"127.0.0.1:{rig.port}", fmu_dir), tmp_path / "b")
    finally:
        rig.stop()
    (tmp_path / "s.toml").write_text("[plant]\n" + "".join(f"{k} = {v!r}\n" for k, v in stage.items()))
    from fmus.build import build_all
    fmu = build_all(tmp_path / "fmu", ["PmpPlant"], parameters=tmp_path / "s.toml")["PmpPlant"]
    in_process = record_on(PlantFMU.open(fmu), tmp_path / "p")
    for a, b in zip(over_bridge, in_process):
        (ua, ya), (ub, yb) = recorded(a), recorded(b)
        assert np.array_equal(ua, ub) and np.max(np.abs(ya - yb)) < 1e-9 and np.ptp(ya) > 1.0


def one_line(capsys, argv, code=2):
    got = main(["pipeline", *argv])
    err = [line for line in capsys.readouterr().err.strip().splitlines()
           if not line.startswith(("building ", "1/"))]
    assert got == code and len(err) == 1 and "Traceback" not in err[0], (got, err)
    assert err[0].startswith("pmp pipeline: error: "), err
    return err[0]


def test_refusals_are_one_line_exit_2_before_any_run(fmu_dir, tmp_path, capsys):
    plant, out = str(fmu_dir / "PmpPlant.fmu"), tmp_path / "out"
    (tmp_path / "empty").mkdir()
    (tmp_path / "half").mkdir()
    (tmp_path / "half" / "sine_1hz.csv").write_text("t,u,y\n")
    for argv, said in (
            (["--plant", str(tmp_path / "none.fmu")], "none.fmu: no such file; an FMI 2.0"),
            (["--plant", str(fmu_dir / "PmpDaq.fmu")], "'u' is Real output, not a Real input"),
            (["--plant", plant, "--signals", "y=disp"], "no Real output 'disp' for y"),
            (["--plant", plant, "--signals", "y"], "expected u=NAME,y=NAME"),
            (["--signals", "u=r"], "--signals: names the variables of a --plant FMU"),
            (["--set", "d=1"], "--set: sets a parameter of a --plant FMU; give --plant"),
            (["--plant", plant, "--set", "dd=1"], "unknown variable 'dd' (did you mean 'd'?"),
            (["--plant", plant, "--set", "noise_seed=1.5"], "noise_seed is Integer"),
            (["--plant", plant, "--set", "d"], "--set 'd': expected NAME=VALUE"),
            (["--plant", plant, "--bridge", "h:1"], "--plant and --bridge: give one source"),
            (["--plant", plant, "--rig", "d=1"], "--rig: sets the virtual rig"),
            (["--bridge", "localhost"], "--bridge 'localhost': expected HOST:PORT"),
            (["--recordings", str(tmp_path / "empty")], "no sine_1hz.csv or sweep_1_100hz.csv"),
            (["--recordings", str(tmp_path / "half")], "no sweep_1_100hz.csv (.csv or .mat)"),
            (["--recordings", str(tmp_path / "none")], "none: no such folder")):
        err = one_line(capsys, [*argv, "-o", str(out), "--build-dir", str(fmu_dir)])
        assert said in err, (argv, err)
    assert not (out / "params.toml").exists() and not (out / "recordings").exists()


def test_no_rig_listening_is_one_line_within_the_timeout(fmu_dir, tmp_path, capsys):
    port = free_port()
    err = one_line(capsys, ["--bridge", f"127.0.0.1:{port}", "--timeout-ms", "300", "-o",
                            str(tmp_path / "out"), "--build-dir", str(fmu_dir)], code=1)
    assert f"127.0.0.1:{port}" in err and "PmpBridge" in err, err
    assert not (tmp_path / "out" / "params.toml").exists()
